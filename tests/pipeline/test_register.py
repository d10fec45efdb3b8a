"""Registration (:mod:`pipeline.register`): pose from the outline, nearest-sample moves,
overlap matching for a part the field cuts, and the outline residual."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.register import (
    Outline,
    Pose,
    describe_outline,
    estimate_pose,
    match_outline,
    move_image,
    move_mask,
    outline_residual,
    reference_coordinates,
)


def _ellipse(h, w, cy, cx, a, b, angle_deg=0.0):
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    t = math.radians(angle_deg)
    u = (xx - cx) * math.cos(t) + (yy - cy) * math.sin(t)
    v = -(xx - cx) * math.sin(t) + (yy - cy) * math.cos(t)
    return (u / a) ** 2 + (v / b) ** 2 <= 1.0


def test_pose_of_a_shifted_disc_and_a_rotated_ellipse():
    ref = describe_outline(_ellipse(64, 64, 31.5, 31.5, 20, 20))
    cur = describe_outline(_ellipse(64, 64, 34.5, 28.5, 20, 20))
    pose = estimate_pose(ref, cur)
    assert pose.shift_px == pytest.approx((3.0, -3.0), abs=0.05)
    assert pose.rotation_rad == 0.0  # a disc's rotation is invisible: reported as none
    assert ref.anisotropy < 0.01 and not ref.touches_border
    ref = describe_outline(_ellipse(80, 80, 40, 40, 30, 15))
    cur = describe_outline(_ellipse(80, 80, 42, 39, 30, 15, angle_deg=7.0))
    pose = estimate_pose(ref, cur)
    assert math.degrees(pose.rotation_rad) == pytest.approx(7.0, abs=0.3)
    assert pose.to_dict((0.5, 0.25)) == {
        "shift_mm": [pytest.approx(-0.5, abs=0.02), pytest.approx(0.5, abs=0.01)],
        "rotation_deg": pytest.approx(7.0, abs=0.3), "tilt_deg": [0.0, 0.0]}
    assert Outline.from_array(ref.to_array()) == ref
    with pytest.raises(ValueError, match="empty"):
        describe_outline(np.zeros((4, 4), bool))


def test_nearest_sample_moves_keep_one_sample_rings_intact():
    """A one-sample-wide ring keeps its peak value when moved (bilinear would halve it)."""
    yy, xx = np.mgrid[:48, :48]
    ring = (np.abs(np.hypot(yy - 23.5, xx - 23.5) - 12) < 0.5).astype(np.float32) * 10
    pose = Pose((2.4, -3.6), 0.0, (23.5, 23.5))
    moved = move_image(ring, pose)
    assert set(np.unique(moved)) <= {0.0, 10.0}
    assert np.array_equal(moved[2:, :44], ring[:46, 4:])  # rounded to (2, -4) samples
    back = move_image(moved, pose, to_reference=True)
    assert np.array_equal(back[2:46, 4:44], ring[2:46, 4:44])
    rot = move_image(ring, Pose((0.0, 0.0), math.radians(10), (23.5, 23.5)))
    assert set(np.unique(rot)) <= {0.0, 10.0} and rot.max() == 10.0
    m = move_mask(ring > 0, pose)
    assert m.dtype == bool and m.sum() <= (ring > 0).sum()


def test_design_features_follow_the_part_exactly():
    x = np.arange(40) * 0.5
    y = np.arange(30) * 0.5
    pose = Pose((4.0, 6.0), 0.0, (15.0, 20.0))  # 2 mm down, 3 mm right
    xx, yy = reference_coordinates(x, y, pose)
    assert xx[10, 26] == pytest.approx(x[20]) and yy[10, 26] == pytest.approx(y[6])
    rot = Pose((0.0, 0.0), math.pi / 2, (15.0, 20.0))
    xx, yy = reference_coordinates(x, y, rot)
    # 5 samples right of the centre after a quarter turn (counter-clockwise in x, y)
    # came from 5 samples above it
    assert (xx[15, 25], yy[15, 25]) == (pytest.approx(x[20]), pytest.approx(y[10]))


def test_a_part_cut_by_the_field_is_matched_by_overlap():
    ref_mask = _ellipse(64, 64, 31.5, 31.5, 29, 29)
    cur_mask = _ellipse(64, 64, 31.5, 41.5, 29, 29)  # 10 samples right: cut by the border
    ref, cur = describe_outline(ref_mask), describe_outline(cur_mask)
    assert cur.touches_border
    rough = estimate_pose(ref, cur)
    assert rough.shift_px[1] < 9.0  # the centre of what is seen lags
    pose = match_outline(ref_mask, cur_mask, rough)
    assert pose.shift_px == (0.0, 10.0)
    assert outline_residual(ref_mask, cur_mask, pose) == 0.0
    assert outline_residual(ref_mask, _ellipse(64, 64, 31.5, 31.5, 20, 20), Pose(
        centre_px=ref.centre_px)) > 0.3


def test_the_size_of_a_part_is_registered_along_its_axes():
    from pipeline.register import Outline, describe_outline, estimate_pose, move_mask

    ref = np.zeros((96, 72), bool)
    ref[5:91, 8:64] = True                 # a gob seen from the side, 56 samples wide
    wide = np.zeros((96, 72), bool)
    wide[5:91, 4:68] = True                # the same length, 64 samples wide
    r, w = describe_outline(ref), describe_outline(wide)
    pose = estimate_pose(r, w, scale=True)
    assert pose.scale[0] == 1.0 and pose.scale[1] == pytest.approx(64 / 56, rel=0.01)
    assert not (move_mask(ref, pose) ^ wide).any()  # the moved reference is the part
    assert estimate_pose(r, w).scale == (1.0, 1.0)  # only when asked
    # below a sample at the outline's ends: left at 1 (the sampled outline jitters so)
    near = np.zeros((96, 72), bool)
    near[5:91, 8:65] = True
    assert not estimate_pose(r, describe_outline(near), scale=True).scaled
    # an outline stored before the spreads were (6 values) still loads, and never scales
    old = Outline.from_array(r.to_array()[:6])
    assert not estimate_pose(old, w, scale=True).scaled


def _rings(h, w, cy, cx, pitch=3.0, width=0.6):
    """Rings about (cy, cx), about one sample wide: a lens' bin-crossing score."""
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    r = np.hypot(yy - cy, xx - cx)
    return np.exp(-0.5 * (((r + 0.5 * pitch) % pitch - 0.5 * pitch) / width) ** 2
                  ).astype(np.float32)


@pytest.mark.parametrize("shift", [(0.3, -0.4), (2.45, 1.2), (-1.7, 0.05)])
def test_the_structure_places_the_part_to_a_fraction_of_a_sample(shift):
    from pipeline.register import refine_shift

    ref = _rings(64, 64, 31.5, 31.5)
    cur = _rings(64, 64, 31.5 + shift[0], 31.5 + shift[1])
    mask = _ellipse(64, 64, 31.5 + shift[0], 31.5 + shift[1], 20, 20)
    start = Pose((float(round(shift[0])), float(round(shift[1]))), 0.0, (31.5, 31.5))
    pose, ncc = refine_shift(ref, cur, start, mask)
    assert ncc is not None and ncc > 0.5
    assert pose.shift_px == pytest.approx(shift, abs=0.12)
    # reported to a fraction of a sample, not rounded
    d = pose.to_dict((0.25, 0.25))
    assert d["shift_mm"] == [pytest.approx(shift[1] * 0.25, abs=0.03),
                             pytest.approx(shift[0] * 0.25, abs=0.03)]
    # another structure (a flat part) leaves the pose as it was
    same, none = refine_shift(np.ones_like(ref), np.ones_like(cur), start, mask)
    assert same == start and none is None


def test_subsample_moves_keep_the_taught_spread_on_one_sample_rings():
    from pipeline.register import subsample_envelope

    ref = _rings(64, 64, 31.5, 31.5)
    pose = Pose((0.5, -0.5), 0.0, (31.5, 31.5))
    mean = move_image(ref, pose, subsample=True)
    # the mean moves by interpolation: it lies between the bracketing whole-sample moves
    assert float(mean[20:44, 20:44].max()) < float(ref.max())
    env = subsample_envelope(ref, pose)
    # the spread is never lowered: at least every bracketing whole-sample move, sample by sample
    for dy in (0.0, 1.0):
        for dx in (-1.0, 0.0):
            assert (env >= move_image(ref, Pose((dy, dx))) - 1e-7).all()
    # and the ring keeps its taught peak level where the interpolated one loses it
    assert float(env.max()) == pytest.approx(float(ref.max()), rel=1e-6)
    assert float(mean.max()) < 0.99 * float(ref.max())
    # a zero pose moves nothing
    assert np.array_equal(move_image(ref, Pose(), subsample=True), ref)


def test_a_whole_sample_move_reports_the_shift_as_measured():
    pose = Pose((2.0, -1.0), 0.0, (31.5, 31.5), measured_px=(2.3, -0.6))
    assert pose.to_dict((0.5, 0.5))["shift_mm"] == [pytest.approx(-0.3), pytest.approx(1.15)]
    assert pose.to_dict((0.5, 0.5))["tilt_deg"] == [0.0, 0.0]
    img = np.arange(64.0, dtype=np.float32).reshape(8, 8)
    # the move is the whole-sample one
    assert np.array_equal(move_image(img, pose), move_image(img, Pose((2.0, -1.0))))
