"""Light-transport-matrix methods ``ltm-count`` and ``ltm-width`` (thesis 4.5, 6.4).

A programmable display behind the part (driven through the generator protocol,
:class:`drivers.lfg.LfgClient`; in the simulator the ``display`` emitter) and
the telecentric camera in front of it. The transport matrix is acquired at a
reduced source resolution — the display divided into ``blocks`` [rows, cols]
of pixels, each block one source — either by single-source scanning or by
Hadamard S-matrix multiplexing (about half the blocks lit per image, the
single-source images recovered by :func:`pipeline.multiplex.demultiplex`).
Then ScatterCount (Eq. 6.42) or ScatterWidth (Eq. 6.43-6.45) with a threshold
from the measured noise of one entry.

Recipe ``acquisition`` keys (all optional): those of
:class:`station.inspection.methods.camera.CameraParams` plus ``blocks`` [rows, cols]
(default [15, 15]), ``mode`` ("hadamard" or "scan"), ``false_per_pixel``
(expected pure-noise entries above the threshold per camera pixel, default 1e-4: one
noise-touched pixel in a 100×100 image — a single false entry moves ScatterWidth far)
``width`` ("index": Eq. 6.43 literally, or "chebyshev": the spread in blocks) and
``display_pixel_mm`` (the display's pixel pitch, centred on the axis: with it the part is
found as everything the free field around it does not enclose — where a line of sight
reaches the block straight behind it, the light passed undeflected — so the recipe's
``edge_margin_mm`` keeps the part's outline from being judged).

Design choice: thresholds come from the data (the robust spread of the
demultiplexed entries, most of which are zero), so the recipe needs no
teaching; the number of images is printed with the result so the cost of a
finer source grid is visible (``n = 2^k - 1 >= rows · cols``).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from station.inspection.methods.base import (
    Acquisition,
    MethodContext,
    Processed,
    Untaught,
    register,
)
from station.inspection.methods.camera_io import (
    CameraParams,
    open_camera,
    open_lfg,
    pattern_acquisition,
)
from station.inspection.params import Bins, Pitch

__all__ = ["LtmCountMethod", "LtmParams", "LtmWidthMethod", "block_mask"]

#: Most images one coded series may take (pattern count n = 2^k - 1 or rows·cols).
MAX_IMAGES = 1023


class LtmParams(CameraParams):
    """Acquisition keys of ``ltm-count`` / ``ltm-width``: the camera's plus the source grid.

    An ``LtmParams`` is a :class:`CameraParams` too (the camera keys sit beside these).
    """

    blocks: tuple[Bins, Bins] = (15, 15)
    mode: Literal["hadamard", "scan"] = "hadamard"
    false_per_pixel: Annotated[float, Field(gt=0, lt=1)] = 1e-4
    width: Literal["index", "chebyshev"] = "chebyshev"
    display_pixel_mm: Pitch | None = None

    @model_validator(mode="after")
    def _bounded_series(self) -> LtmParams:
        n = self.blocks[0] * self.blocks[1]
        images = (1 << n.bit_length()) - 1 if self.mode == "hadamard" else n
        if images > MAX_IMAGES:
            raise ValueError(f"blocks {list(self.blocks)} need {images} images in "
                             f"{self.mode} mode, more than {MAX_IMAGES}; use fewer blocks")
        return self

    @classmethod
    def from_recipe(cls, acquisition: dict[str, Any]) -> tuple[LtmParams, LtmParams]:  # type: ignore[override]
        """``(ltm, camera)`` parameters of an ``acquisition`` mapping (one object twice)."""
        p = cls.model_validate(dict(acquisition))
        return p, p


def block_mask(on: np.ndarray, blocks: tuple[int, int], display: tuple[int, int]) -> np.ndarray:
    """Display mask (V, U) lighting the blocks where ``on`` (rows·cols,) is true.

    The display is split as evenly as possible (block edges at ``round(i · V / rows)``).
    """
    rows, cols = blocks
    v_n, u_n = display
    if rows > v_n or cols > u_n:
        raise ValueError(f"{rows}x{cols} blocks do not fit a {v_n}x{u_n} display")
    r_of = (np.arange(v_n) * rows) // v_n
    c_of = (np.arange(u_n) * cols) // u_n
    grid = np.asarray(on, bool).reshape(rows, cols)
    return grid[r_of[:, None], c_of[None, :]]


class _LtmMethod(Untaught):
    devices: ClassVar[tuple[str, ...]] = ("camera", "lfg")
    Params: ClassVar[type[LtmParams]] = LtmParams
    feature: ClassVar[str] = "count"

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        from pipeline import multiplex as mx

        lp = cp = LtmParams.of(recipe)
        cam = await open_camera(ctx, cp, "display")
        lfg = await open_lfg(ctx)
        display = tuple(lfg.info.display)
        n_src = lp.blocks[0] * lp.blocks[1]
        patterns = (mx.multiplex_patterns(n_src) if lp.mode == "hadamard"
                    else np.eye(n_src, dtype=bool))
        return await pattern_acquisition(
            cam, lfg, cp, (block_mask(row, lp.blocks, display) for row in patterns),
            {"mode": lp.mode, "blocks": list(lp.blocks), "images": None,
             "exposure_us": cp.exposure_us, "display": list(display)})

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline import ltm
        from pipeline import multiplex as mx

        lp = cp = LtmParams.of(recipe)
        images, dark = acq.data["images"], acq.data["dark"]
        n_src = lp.blocks[0] * lp.blocks[1]
        # Frame noise per camera pixel from the camera's noise model: in a multiplexed
        # image every pixel carries the shot noise of about half the sources' light;
        # in a scan the zero entries carry only the dark frame's noise.
        if lp.mode == "hadamard":
            frame_sigma = cp.sigma(images.mean(axis=0), dark)
            transport, sigma = mx.transport_from_multiplexed(images, n_src, dark=dark,
                                                             noise_sigma=frame_sigma)
        else:
            transport, sigma = mx.transport_from_scan(images, dark=dark,
                                                      noise_sigma=cp.sigma(dark, dark))
        h, w = images.shape[1:]
        # One threshold per camera pixel: shot noise makes bright pixels noisier.
        t = np.maximum(ltm.noise_threshold(sigma, n_src, false_per_pixel=lp.false_per_pixel),
                       1e-6)
        sc, sw = ltm.scatter_features(transport, t, image_shape=(h, w),
                                      emitter_shape=lp.blocks, width=lp.width)
        # Camera pixels that receive light at all: the part and the free field.
        mask = sc > 0
        if lp.display_pixel_mm is not None and "display" in acq.meta:
            mask &= _part(transport, acq.x_mm, acq.y_mm, lp.blocks,
                          tuple(acq.meta["display"]), lp.display_pixel_mm)
        score = sc if self.feature == "count" else sw
        reason = None if mask.any() else "no light reaches the camera"
        return Processed(score=score.astype(np.float32), x_mm=acq.x_mm, y_mm=acq.y_mm,
                         mask=mask, reason=reason,
                         images={"scatter_count": sc, "scatter_width": sw})


def _part(transport, x_mm, y_mm, blocks, display, pixel_mm) -> np.ndarray:
    """The part: all but the free field, where the line of sight reaches the block
    straight behind the camera pixel (within one block) and which touches the border."""
    from pipeline.part import part_mask

    rows, cols = blocks
    v_n, u_n = display
    h, w = y_mm.size, x_mm.size
    col = np.clip(np.floor(x_mm / pixel_mm + u_n / 2).astype(int), 0, u_n - 1)
    row = np.clip(np.floor(y_mm / pixel_mm + v_n / 2).astype(int), 0, v_n - 1)
    straight_c = (col * cols) // u_n
    straight_r = (row * rows) // v_n
    brightest = np.asarray(transport.argmax(axis=1)).ravel().reshape(h, w)
    seen_r, seen_c = brightest // cols, brightest % cols
    lit = np.diff(transport.indptr).reshape(h, w) > 0
    background = lit & (np.abs(seen_r - straight_r[:, None]) <= 1) & (
        np.abs(seen_c - straight_c[None, :]) <= 1)
    return part_mask(background)


@register
class LtmCountMethod(_LtmMethod):
    name: ClassVar[str] = "ltm-count"
    feature: ClassVar[str] = "count"


@register
class LtmWidthMethod(_LtmMethod):
    name: ClassVar[str] = "ltm-width"
    feature: ClassVar[str] = "width"
