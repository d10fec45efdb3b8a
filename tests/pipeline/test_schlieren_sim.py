"""Schlieren deflectometer against the laser scanner on the same lens (reciprocity, 4.3.2)."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from pipeline import multiplex as mx
from pipeline import schlieren as sch
from tests.pipeline._cam_sim import Frames, scene

J = K = 9
MAX_DEG = 8.0


@pytest.fixture(scope="module")
def renders():
    base = scene(
        "lens-biconvex-bubble",
        camera={"shape": [48, 48], "pixel_mm": 0.5, "acceptance_deg": 0.5,
                "samples_per_pixel": 16},
        emitters={"schlieren": {"distance_mm": 30.0, "focal_mm": 100.0, "aperture_mm": 60.0,
                                "pixels": [41, 41], "pixel_mm": 1.0}},
        scanner={"field_mm": [24, 24], "spatial": [48, 48], "angular": [J, K],
                 "max_angle_deg": MAX_DEG, "beam_diameter_mm": 0.3, "rays_per_beam": 16},
    )
    return sim.render_camera(base, "schlieren"), sim.render_scanner(base)


def _bins(render):
    em = render.emitter
    rows, cols = render.emitter_shape
    return sch.illumination_bins((J, K), MAX_DEG, sch.Collimator.centred(
        em["focal_mm"], em["pixel_mm"], (rows, cols)))


def _mean_tangents(a):
    t = sch.angle_bin_tangents(J, MAX_DEG)
    w = a.sum(axis=(2, 3)) + 1e-12
    return (a * t[None, None, None, :]).sum(axis=(2, 3)) / w, \
        (a * t[None, None, :, None]).sum(axis=(2, 3)) / w


def test_schlieren_map_agrees_with_the_scanner_map(renders):
    cam, scan = renders
    labels = _bins(cam)
    # Every display pixel of a bin lit: the bin is illuminated whole, like a
    # scanner's detector element integrates it.
    images = np.array([cam.image((labels == q).astype(np.float32)) for q in range(J * K)])
    images = images.reshape(J, K, *cam.image_shape)
    a = sch.deflection_map(images, flat=float(np.percentile(images[J // 2, K // 2], 99.5)))
    b = scan.deflection_map
    assert a.shape == b.shape
    lit = (a.sum(axis=(2, 3)) > 0.1) & (b.sum(axis=(2, 3)) > 0.1) & scan.object_mask
    assert lit.sum() > 300  # the lens within ±8° of deflection
    ax, ay = _mean_tangents(a)
    bx, by = _mean_tangents(b)
    bin_width = 2 * np.tan(np.radians(MAX_DEG)) / K
    for s, r in ((ax, bx), (ay, by)):
        assert np.corrcoef(s[lit], r[lit])[0, 1] > 0.99
        slope = np.polyfit(r[lit], s[lit], 1)[0]
        assert slope == pytest.approx(1.0, abs=0.05)  # mirrored back: same sign
        # Agreement to a fraction of a bin; what remains is the sampling difference
        # (scanner: beam entry point; schlieren: camera's plane of focus).
        assert np.sqrt(np.mean((s - r)[lit] ** 2)) < 0.5 * bin_width
        assert np.median(np.abs(s - r)[lit]) < 0.1 * bin_width


def test_multiplexed_schlieren_equals_single_angle_and_gains_snr(renders):
    cam, _ = renders
    labels = _bins(cam)
    n_src = J * K
    frames = Frames(cam, seed=0)
    dark = frames.snap(np.zeros(cam.emitter_shape, bool))
    singles = np.array([frames.snap(labels == q) for q in range(n_src)])
    mux = [frames.snap(np.isin(labels, np.flatnonzero(row)))
           for row in mx.multiplex_patterns(n_src)]
    a_one = sch.deflection_map(singles.reshape(J, K, *cam.image_shape), dark=dark)
    a_mux = sch.deflection_map_multiplexed(np.array(mux), (J, K), dark=dark)
    truth = np.array([cam.image((labels == q).astype(np.float32)) for q in range(n_src)])
    truth = truth.reshape(J, K, *cam.image_shape) * 3000.0
    a_true = sch.deflection_map(truth)
    err_one = np.sqrt(np.mean((a_one - a_true) ** 2))
    err_mux = np.sqrt(np.mean((a_mux - a_true) ** 2))
    # Most of the field is dark in most bins, where read noise dominates: the
    # multiplexed map is clearly less noisy (Harwit-Sloane: up to (n+1)/(2√n) ≈ 4.6).
    assert err_mux < 0.6 * err_one
