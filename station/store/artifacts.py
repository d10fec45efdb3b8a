"""Result artifacts on disk: the inspection image and a pseudo-colour PNG with outlines.

Per job, under ``var/artifacts/<job_id>/``: ``score.npy`` (the float32 score
image, exact), ``overlay.npz`` (the inspected mask, bit-packed, and the defect
labels as pixel lists), ``score.png`` (pseudo colours as the thesis shows its
inspection images, non-inspectable pixels dimmed, each defect outlined and
numbered), and optionally ``raw.npz`` (the acquisition). Files are written to a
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

__all__ = ["ARTIFACT_KINDS", "pseudo_colour", "render_png", "write_artifacts"]

ARTIFACT_KINDS = {"score.npy": "application/octet-stream", "score.png": "image/png",
                  "overlay.npz": "application/octet-stream", "raw.npz": "application/octet-stream"}


def pseudo_colour(
    score: np.ndarray, mask: np.ndarray, labels: np.ndarray | None, *, min_side: int = 256
) -> np.ndarray:
    """BGR uint8 image of ``score`` (H, W) with defects of ``labels`` (H, W, 0 = none) outlined."""
    # Colour limits from a subsample: percentiles of a 1.4 M-pixel image cost more than
    # the rest of the rendering, and a quarter of the pixels give the same limits.
    step = max(1, int(np.sqrt(score.size / 250_000)))
    sub, sub_mask = score[::step, ::step], mask[::step, ::step]
    inside = sub[sub_mask] if sub_mask.any() else sub.ravel()
    lo, hi = (float(np.percentile(inside, 1)), float(np.percentile(inside, 99.9))) if inside.size \
        else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1.0
    norm = np.clip((score - lo) / (hi - lo), 0, 1)
    img = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~mask] = (img[~mask] * 0.35).astype(np.uint8)
    scale = max(1, int(np.ceil(min_side / max(1, min(score.shape)))))
    if scale > 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if labels is not None and labels.max() > 0:
        big = cv2.resize(labels.astype(np.uint16), (img.shape[1], img.shape[0]),
                         interpolation=cv2.INTER_NEAREST)
        for label in range(1, int(labels.max()) + 1):
            comp = (big == label).astype(np.uint8)
            if not comp.any():
                continue
            # Dilate so a one-pixel defect still gets a visible ring around it.
            ring = cv2.dilate(comp, np.ones((2 * scale + 1, 2 * scale + 1), np.uint8))
            contours, _ = cv2.findContours(ring, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, (255, 255, 255), 1)
            x, y, _, _ = cv2.boundingRect(contours[0])
            cv2.putText(img, str(label - 1), (x, max(10, y - 2)), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (255, 255, 255), 1, cv2.LINE_AA)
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
) -> dict[str, Any]:
    """Write the artifacts of one result; returns ``{name: size_bytes}``
    (``score.png``: ``"on_demand"`` until the first request renders it, unless ``png``)."""
    folder.mkdir(parents=True, exist_ok=True)

    def npy(p: Path) -> None:
        with open(p, "wb") as f:
            np.save(f, score.astype(np.float32, copy=False))

    _atomic(folder / "score.npy", npy)
    lab = labels if labels is not None else np.zeros(score.shape, np.int32)
    rows, cols = np.nonzero(lab)

    def overlay(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, shape=np.asarray(score.shape), mask=np.packbits(mask.astype(bool)),
                     rows=rows.astype(np.int32), cols=cols.astype(np.int32),
                     ids=lab[rows, cols].astype(np.int32))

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
    img = pseudo_colour(score, mask, labels)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise OSError(f"OpenCV could not encode the PNG for {folder}")
    _atomic(path, lambda p: p.write_bytes(buf.tobytes()))
    return path
