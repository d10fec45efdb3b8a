"""Result artifacts on disk: the inspection image and a pseudo-colour PNG with outlines.

Per job, under ``var/artifacts/<job_id>/``: ``score.npy`` (the float32 score
image, exact), ``overlay.npz`` (the inspected mask, bit-packed, and the defect
labels as pixel lists, the decide step's threshold), ``score.png`` (score ÷
threshold on one fixed colour map for every part, y up, pixels not judged in grey,
each defect outlined), optionally ``raw.npz`` (the acquisition), and for a result with lens
metrology ``power.npz`` (the local power in dioptres and the fit's residual in mrad, float32,
and the judged mask) with ``power.png`` (the two side by side, y up, rendered with the
result: a 100×100 map costs a millisecond). Files are written to a
temporary name and renamed, so a crash never leaves a half-written artifact
behind a "Completed" result.

Design choice: the exact data (score, mask, labels) is written on the critical
path — a few milliseconds — and the PNG, which costs 0.1–0.2 s of zlib for a
headlamp-size image, is rendered from it on the first request and then kept
(``store.render_png: eager`` renders it with the result instead). Most parts of
a shift are never looked at; the ones that are get the same picture.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

__all__ = ["ARTIFACT_KINDS", "POWER_SPAN", "RATIO_MAX", "power_image", "pseudo_colour",
           "render_png", "threshold_lut", "write_artifacts", "write_power_map"]

ARTIFACT_KINDS = {"score.npy": "application/octet-stream", "score.png": "image/png",
                  "overlay.npz": "application/octet-stream", "raw.npz": "application/octet-stream",
                  "power.png": "image/png", "power.npz": "application/octet-stream"}


#: The colour scale's top: score ÷ threshold from 0 to this, the threshold in its middle.
RATIO_MAX = 2.0
#: Colour stops (RGB) of the fixed threshold-anchored map: below the threshold a calm
#: ramp of blues, from the threshold on a hot ramp of yellow → orange → red → magenta.
CALM_STOPS = ((0.0, (8, 12, 28)), (0.5, (24, 58, 102)), (1.0, (92, 150, 204)))
HOT_STOPS = ((1.0, (255, 214, 10)), (1.4, (255, 128, 0)), (1.8, (225, 20, 30)),
             (2.0, (255, 60, 220)))


def _ramp(stops: tuple, ratios: np.ndarray) -> np.ndarray:
    xs = [r for r, _ in stops]
    return np.stack([np.interp(ratios, xs, [c[k] for _, c in stops]) for k in range(3)], -1)


def threshold_lut() -> np.ndarray:
    """The fixed colour map, (256, 3) uint8 **RGB**: entry i shows score ÷ threshold
    ``i · RATIO_MAX / 256`` (entries 0–127 below the threshold, 128–255 at or above it)."""
    ratios = (np.arange(256) + 0.5) * RATIO_MAX / 256
    lut = np.where((ratios < 1.0)[:, None], _ramp(CALM_STOPS, ratios), _ramp(HOT_STOPS, ratios))
    return np.round(lut).astype(np.uint8)


_LUT_BGR = np.ascontiguousarray(threshold_lut()[:, ::-1])


def pseudo_colour(
    score: np.ndarray, mask: np.ndarray, labels: np.ndarray | None, *, min_side: int = 256,
    threshold: np.ndarray | float | None = None,
) -> np.ndarray:
    """BGR uint8 image of ``score`` (H, W), **y up** (row 0, the smallest y, at the bottom),
    with the defects of ``labels`` (H, W, 0 = none) outlined (white, no numbers: a viewer
    numbers them 1, 2, … in the order of the result's defect list).

    With ``threshold`` (a float or the per-pixel (H, W) threshold the decide step used)
    every part is drawn on one fixed map of score ÷ threshold, 0 … :data:`RATIO_MAX`
    (:func:`threshold_lut`): below the threshold calm blues, at and above it yellow → red,
    so an OK part looks calm and a defect stands out on the same scale. Pixels that were
    not judged are grey. Without a threshold (artifacts of older results) the score is
    scaled to its own 1st–99.9th percentiles on the same map's shape.
    """
    if threshold is not None:
        thr = np.asarray(threshold, np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(thr > 0, score / np.where(thr > 0, thr, 1), 0.0)
        idx = np.clip(np.floor(np.nan_to_num(ratio) * (256 / RATIO_MAX)), 0, 255)
    else:
        # Colour limits from a subsample: percentiles of a 1.4 M-pixel image cost more
        # than the rest of the rendering, and a quarter of the pixels give the same limits.
        step = max(1, int(np.sqrt(score.size / 250_000)))
        sub, sub_mask = score[::step, ::step], mask[::step, ::step]
        inside = sub[sub_mask] if sub_mask.any() else sub.ravel()
        lo, hi = (float(np.percentile(inside, 1)), float(np.percentile(inside, 99.9))) \
            if inside.size else (0.0, 1.0)
        if hi <= lo:
            hi = lo + 1.0
        idx = np.clip((score - lo) / (hi - lo), 0, 1) * 255
    idx = idx.astype(np.uint8)
    img = _LUT_BGR[idx]
    grey = (40 + idx.astype(np.float32) * (70 / 255)).astype(np.uint8)
    img[~mask] = grey[~mask][:, None]
    img = np.ascontiguousarray(img[::-1])  # y up
    scale = max(1, int(np.ceil(min_side / max(1, min(score.shape)))))
    if scale > 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if labels is not None and labels.max() > 0:
        big = cv2.resize(np.ascontiguousarray(labels[::-1]).astype(np.uint16),
                         (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
        for label in range(1, int(labels.max()) + 1):
            comp = (big == label).astype(np.uint8)
            if not comp.any():
                continue
            # Dilate so a one-pixel defect still gets a visible ring around it.
            ring = cv2.dilate(comp, np.ones((2 * scale + 1, 2 * scale + 1), np.uint8))
            contours, _ = cv2.findContours(ring, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, (255, 255, 255), 1)
    return img


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def write_artifacts(
    folder: Path,
    score: np.ndarray,
    mask: np.ndarray,
    labels: np.ndarray | None,
    *,
    raw: dict[str, np.ndarray] | None = None,
    png: bool = False,
    threshold: np.ndarray | float | None = None,
) -> dict[str, Any]:
    """Write the artifacts of one result; returns ``{name: size_bytes}``
    (``score.png``: ``"on_demand"`` until the first request renders it, unless ``png``).

    ``threshold``: the decide step's threshold (a float or the per-pixel (H, W) array),
    kept in ``overlay.npz`` so the PNG is drawn on the threshold-anchored scale.
    """
    folder.mkdir(parents=True, exist_ok=True)

    def npy(p: Path) -> None:
        with open(p, "wb") as f:
            np.save(f, score.astype(np.float32, copy=False))

    _atomic(folder / "score.npy", npy)
    lab = labels if labels is not None else np.zeros(score.shape, np.int32)
    rows, cols = np.nonzero(lab)

    arrays: dict[str, Any] = {  # Any: numpy's stub types savez's **kwds against allow_pickle
        "shape": np.asarray(score.shape), "mask": np.packbits(mask.astype(bool)),
        "rows": rows.astype(np.int32), "cols": cols.astype(np.int32),
        "ids": lab[rows, cols].astype(np.int32)}
    if threshold is not None:
        arrays["threshold"] = np.asarray(threshold, np.float32)

    def overlay(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, **arrays)

    _atomic(folder / "overlay.npz", overlay)
    if raw:
        def npz(p: Path) -> None:
            with open(p, "wb") as f:
                np.savez(f, **raw)  # type: ignore[arg-type]  # numpy's stub

        _atomic(folder / "raw.npz", npz)
    if png:
        render_png(folder)
    out: dict[str, Any] = {p.name: p.stat().st_size for p in sorted(folder.iterdir())
                           if p.suffix != ".tmp"}
    out.setdefault("score.png", "on_demand")
    return out


def render_png(folder: Path) -> Path:
    """Render ``score.png`` from ``score.npy`` and ``overlay.npz`` (once; later calls reuse it)."""
    path = folder / "score.png"
    if path.is_file():
        return path
    score = np.load(folder / "score.npy")
    with np.load(folder / "overlay.npz") as ov:
        shape = tuple(int(v) for v in ov["shape"])
        mask = np.unpackbits(ov["mask"], count=shape[0] * shape[1]).reshape(shape).astype(bool)
        labels = np.zeros(shape, np.int32)
        labels[ov["rows"], ov["cols"]] = ov["ids"]
        threshold = ov["threshold"] if "threshold" in ov.files else None
    img = pseudo_colour(score, mask, labels, threshold=threshold)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise OSError(f"OpenCV could not encode the PNG for {folder}")
    _atomic(path, lambda p: p.write_bytes(buf.tobytes()))
    return path


#: The power map's colour scale: the part's mean power P̄ ± this fraction of it.
POWER_SPAN = 0.1
#: Diverging stops (RGB) for the power map: below P̄ blue, at P̄ white, above red.
POWER_STOPS = ((-1.0, (33, 102, 172)), (-0.5, (146, 197, 222)), (0.0, (247, 247, 247)),
               (0.5, (244, 165, 130)), (1.0, (178, 24, 43)))


def _panel(rgb: np.ndarray, mask: np.ndarray, label: str, scale: int) -> np.ndarray:
    img = np.ascontiguousarray(rgb[..., ::-1]).astype(np.uint8)  # BGR
    img[~mask] = (60, 60, 60)
    img = np.ascontiguousarray(img[::-1])  # y up
    img = np.asarray(cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
                     np.uint8)
    band = np.full((22, img.shape[1], 3), 24, np.uint8)
    cv2.putText(band, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (235, 235, 235), 1,
                cv2.LINE_AA)
    return np.vstack([band, img])


def power_image(power_dpt: np.ndarray, residual_mrad: np.ndarray, mask: np.ndarray,
                mean_power_dpt: float, *, min_side: int = 256) -> np.ndarray:
    """BGR uint8: the local power (P̄ ± :data:`POWER_SPAN` · |P̄| on a diverging map, white
    at P̄) beside the fit's residual (0 to its 99th percentile over ``mask``, at least
    1 mrad), both y up, samples outside ``mask`` grey, each panel labelled with its scale."""
    mask = np.asarray(mask, bool) & np.isfinite(power_dpt)
    span = max(abs(mean_power_dpt) * POWER_SPAN, 0.1)
    rel = np.clip((np.nan_to_num(power_dpt) - mean_power_dpt) / span, -1, 1)
    p_rgb = _ramp(POWER_STOPS, rel)
    res = np.nan_to_num(residual_mrad)
    inside = res[mask & np.isfinite(residual_mrad)]
    top = max(float(np.percentile(inside, 99)) if inside.size else 1.0, 1.0)
    r_rgb = threshold_lut()[np.clip((res / top) * 255, 0, 255).astype(np.uint8)].astype(float)
    scale = max(1, int(np.ceil(min_side / max(1, min(power_dpt.shape)))))
    left = _panel(p_rgb, mask, f"power {mean_power_dpt - span:.2f} .. "
                  f"{mean_power_dpt + span:.2f} dpt", scale)
    right = _panel(r_rgb, mask, f"residual 0 .. {top:.2f} mrad", scale)
    gap = np.full((left.shape[0], 6, 3), 24, np.uint8)
    return np.hstack([left, gap, right])


def write_power_map(folder: Path, power_dpt: np.ndarray, residual_mrad: np.ndarray,
                    mask: np.ndarray, mean_power_dpt: float, *,
                    x_mm: np.ndarray | None = None,
                    y_mm: np.ndarray | None = None) -> dict[str, int]:
    """Write ``power.npz`` (with the sample coordinates ``x_mm``, ``y_mm`` where given) and
    ``power.png`` of one result; returns ``{name: size_bytes}``."""
    folder.mkdir(parents=True, exist_ok=True)
    coords = {k: np.asarray(v, np.float64) for k, v in (("x_mm", x_mm), ("y_mm", y_mm))
              if v is not None}
    arrays: dict[str, Any] = {**coords, "power_dpt": np.asarray(power_dpt, np.float32),
                              "residual_mrad": np.asarray(residual_mrad, np.float32),
                              "mask": np.asarray(mask, bool),
                              "mean_power_dpt": np.asarray(mean_power_dpt, np.float64)}

    def npz(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, **arrays)

    _atomic(folder / "power.npz", npz)
    ok, buf = cv2.imencode(".png", power_image(power_dpt, residual_mrad, mask, mean_power_dpt),
                           [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise OSError(f"OpenCV could not encode the power map for {folder}")
    _atomic(folder / "power.png", lambda p: p.write_bytes(buf.tobytes()))
    return {n: (folder / n).stat().st_size for n in ("power.npz", "power.png")}
