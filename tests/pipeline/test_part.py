"""The part finder (:mod:`pipeline.part`): laser drift, clipping, completion of what no
measurement sees, and the robust-σ helper (:mod:`pipeline.robust`) it shares.

Synthetic deflection maps keep these fast: a free-field beam puts 99 % of its power in the
undeflected bin; a part either deflects the beam out of it or — a locally parallel slab —
passes it on exactly like the empty field. The counts get the simulated scanner's own
noise (shot noise, read noise, laser drift over the lines, 12-bit ADC).
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.part import beam_inside, deflection_part_mask, outline_from_disturbance, part_mask
from pipeline.robust import MAD_TO_SIGMA, mad_sigma, median_sigma
from sim.devices.scanner import acquire_counts
from tests._beams import J, K
from tests._beams import deflected_beam as _deflected_beam
from tests._beams import free_beam as _free_beam


@pytest.mark.parametrize("drift", [0.05, 0.1, 0.2])
def test_laser_drift_does_not_move_the_outline(drift):
    m = n = 48
    yy, xx = np.mgrid[:m, :n]
    disc = (yy - 23.5) ** 2 + (xx - 23.5) ** 2 <= 16**2
    a = np.broadcast_to(_free_beam(), (m, n, J, K)).copy()
    a[disc] = _deflected_beam(1)
    # The hull of a digital disc may take a pixel just outside it, no further.
    near = (yy - 23.5) ** 2 + (xx - 23.5) ** 2 <= 17**2
    for seed in range(3):
        counts = acquire_counts(a, np.random.default_rng(seed), laser_drift=drift)
        mask = deflection_part_mask(counts, full_scale=4095)
        assert mask[disc].all()
        assert not mask[~near].any(), f"free field judged as part at drift {drift}"


def test_clear_part_with_only_absorbing_edges_is_found_and_clipping_is_no_edge():
    """A pane deflecting nothing: its edge clips half the beam; its interior saturates."""
    m = n = 64
    a = np.broadcast_to(_free_beam(), (m, n, J, K)).copy()
    truth = np.zeros((m, n), bool)
    truth[4:60, 4:60] = True
    a[truth] *= 1.02  # a little more power than the free field: clips at full scale
    ring = truth & ~np.pad(np.ones((54, 54), bool), 5)
    a[ring] *= 0.5  # beams cut by the pane's edge faces
    counts = acquire_counts(a, np.random.default_rng(1), laser_drift=0.05)
    assert (counts[truth & ~ring, :, :][:, J // 2, K // 2] == 4095).mean() > 0.2
    mask = deflection_part_mask(counts, full_scale=4095)
    assert mask[truth].all() and not mask[~truth].any()


def test_hull_and_fill_completion():
    d = np.zeros((40, 40), bool)
    d[2:38, 2:10] = d[2:38, 30:38] = True  # two flanks, nothing visible between them
    d[0, 39] = True  # a one-sample speck far off: dropped, does not stretch the hull
    hull = outline_from_disturbance(d)
    assert hull[2:38, 2:38].all() and hull.sum() == 36 * 36
    fill = outline_from_disturbance(d, completion="fill")
    assert not fill[20, 20] and not fill[0, 39] and fill[2:38, 2:10].all()
    assert not outline_from_disturbance(np.zeros((5, 5), bool)).any()


def test_part_mask_fills_what_the_border_background_does_not_reach():
    bg = np.ones((30, 30), bool)
    yy, xx = np.mgrid[:30, :30]
    disc = (yy - 15) ** 2 + (xx - 15) ** 2 < 100
    bg[disc] = False
    bg[15, 15] = True  # the part's centre lets light through undeflected too
    part = part_mask(bg)
    assert part[15, 15] and not part[0, 0] and part.sum() == disc.sum()
    assert part_mask(np.zeros((5, 5), bool)).all()  # a part larger than the field


def test_robust_sigma_helper():
    rng = np.random.default_rng(7)
    v = rng.normal(3.0, 2.0, 20001)
    v[:500] = 1e6  # 2.5 % outliers move neither estimate much
    med, sig = median_sigma(v)
    assert abs(med - 3.0) < 0.15 and abs(sig - 2.0) < 0.15
    assert mad_sigma(v) == sig
    d = np.array([-2.0, -1.0, 0.5, 1.0, 8.0])
    assert mad_sigma(d, center=0.0) == pytest.approx(MAD_TO_SIGMA * 1.0)
    cols = np.array([[1.0, -4.0], [-1.0, 2.0], [3.0, 0.0]], np.float32)
    per_col = mad_sigma(cols, center=0.0, axis=0)
    assert per_col.dtype == np.float32 and per_col.shape == (2,)
    assert per_col == pytest.approx([MAD_TO_SIGMA * 1.0, MAD_TO_SIGMA * 2.0])
    assert mad_sigma(np.arange(5)) == pytest.approx(MAD_TO_SIGMA * 1.0)  # integers


@pytest.mark.parametrize(("pitch", "beam"), [(0.4375, 0.3), (0.25, 0.6), (0.5, 0.0)])
def test_judged_outline_is_where_the_whole_beam_lies_on_the_part(pitch, beam):
    """The free-field test finds every sample a beam of the part touches; the outline the
    edge margin is measured from keeps only beams wholly on the part, and no more than
    one pitch of those is lost."""
    rng = np.random.default_rng(4)
    n = 64
    x = y = (np.arange(n) - n / 2 + 0.5) * pitch
    xx, yy = np.meshgrid(x, y)
    for _ in range(5):
        cx, cy = rng.uniform(-pitch, pitch, 2)
        radius = rng.uniform(0.3, 0.4) * n * pitch
        r = np.hypot(xx - cx, yy - cy)
        touched = r <= radius + beam / 2
        inside = beam_inside(touched, x, y, beam)
        assert not inside[r > radius - beam / 2].any(), "a beam cut by the rim is judged"
        assert inside[r <= radius - beam / 2 - pitch].all()
    assert beam_inside(np.ones((5, 5), bool), x[:5], y[:5], beam, reach_px=1).all()
    one_step = beam_inside(touched, x, y, beam, reach_px=1)
    assert one_step.sum() < inside.sum() and not (one_step & ~inside).any()
    with pytest.raises(ValueError, match="beam_diameter_mm"):
        beam_inside(touched, x, y, -1.0)
    with pytest.raises(ValueError, match="reach_px"):
        beam_inside(touched, x, y, beam, reach_px=-1)
