"""Test helpers: camera frames from simulator transport matrices, and the coded series.

Frames follow a simple EMVA-1288-like model (signal in DN, shot noise with a
system gain, read noise, a dark offset) with a seeded generator, so the
pipeline tests see the noise a real camera adds without the device stack.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from drivers.lfg.patterns import n_bits, stripe_pattern
from pipeline import inverse_lf as ilf
from pipeline import multiplex as mx

SCENES = Path(__file__).resolve().parents[2] / "config" / "scenes"

FULL_DN = 3000.0  # signal of a pixel that receives the whole emitter pixel
DARK_DN = 100.0
READ_DN = 3.0
GAIN_DN_PER_E = 0.5


def scene(scene_name: str, **updates) -> dict:
    """A shipped scene as a dict, with top-level keys replaced by ``updates``."""
    data = yaml.safe_load((SCENES / f"{scene_name}.yaml").read_text())
    data.update(updates)
    return data


def sigma(img: np.ndarray) -> np.ndarray:
    """Frame noise (DN) of a frame with mean ``img``."""
    return np.sqrt(READ_DN**2 + GAIN_DN_PER_E * np.maximum(img - DARK_DN, 0.0))


class Frames:
    """Noisy frames ``FULL_DN · T · p + dark`` of one render."""

    def __init__(self, render, seed: int = 0) -> None:
        self.render = render
        self.rng = np.random.default_rng(seed)
        self.count = 0

    def snap(self, pattern) -> np.ndarray:
        mean = self.render.image(np.asarray(pattern, dtype=np.float32)) * FULL_DN + DARK_DN
        self.count += 1
        return (mean + self.rng.normal(0.0, 1.0, mean.shape) * sigma(mean)).astype(np.float32)


def coded_series(frames: Frames, *, code: str = "gray"):
    """Decode u and v per camera pixel; returns (u, v, valid, contrast)."""
    v_n, u_n = frames.render.emitter_shape
    out = {}
    valid = np.ones(frames.render.image_shape, dtype=bool)
    contrast = np.zeros(frames.render.image_shape)
    for axis, size in (("u", u_n), ("v", v_n)):
        bits = range(n_bits(size))
        pats = np.array([frames.snap(stripe_pattern((v_n, u_n), kind=code, axis=axis, bit=b))
                         for b in bits])
        coms = np.array([frames.snap(stripe_pattern((v_n, u_n), kind=code, axis=axis, bit=b,
                                                    inverted=True)) for b in bits])
        # The noise of the brighter of the two frames bounds the difference's noise.
        noise = sigma(np.maximum(pats, coms)).max(axis=0)
        coord, ok = mx.decode_coded_series(pats, coms, size=size, noise_sigma=noise, code=code)
        out[axis] = coord
        valid &= ok
        contrast += np.abs(pats - coms).mean(axis=0)
    return out["u"], out["v"], valid, contrast


def teach_inverse_lf(frames: Frames):
    """The inverse light-field teach: (field, reference, dark, mask, images used)."""
    v_n, u_n = frames.render.emitter_shape
    start = frames.count
    dark = frames.snap(np.zeros((v_n, u_n), dtype=bool))
    u, v, valid, _ = coded_series(frames)
    field = ilf.inverse_light_field(u, v, valid, display_shape=(v_n, u_n))
    reference = frames.snap(field)
    frames.snap(np.ones((v_n, u_n), dtype=bool))  # the pose image (methods.camera)
    mask = ilf.inspectable_mask(reference, dark=dark, noise_sigma=sigma(reference), valid=valid)
    return field, reference, dark, mask, frames.count - start

