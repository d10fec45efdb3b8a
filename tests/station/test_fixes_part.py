"""The scanner methods' part finder: flat zones, laser drift, weakly deflecting panes, and
the recipe's explicit outline (``masks.part``).

Synthetic deflection maps keep these fast: a free-field beam puts 99 % of its power in the
undeflected bin; a part either deflects the beam out of it or — a locally parallel slab —
passes it on exactly like the empty field. The counts get the simulated scanner's own
noise (shot noise, read noise, laser drift over the lines, 12-bit ADC).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sim.devices.scanner import acquire_counts
from station.decide import inspectable_mask
from station.methods import Acquisition, get_method
from station.methods.scanner import beam_inside, deflection_part_mask, outline_from_disturbance
from station.recipes import MaskSpec, Recipe

J = K = 5


def _free_beam() -> np.ndarray:
    b = np.zeros((J, K))
    b[J // 2, K // 2] = 0.99
    for dj, dk in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        b[J // 2 + dj, K // 2 + dk] = 0.0025
    return b


def _deflected_beam(dk: int) -> np.ndarray:
    b = np.zeros((J, K))
    b[J // 2, K // 2 + dk] = 0.99
    return b


def _process(method: str, data: dict, m: int, n: int, **masks):
    x, y = np.arange(n) * 0.5, np.arange(m) * 0.5
    recipe = Recipe(id="r", method=method, acquisition={"spatial": [m, n]},
                    masks=MaskSpec(**masks))
    return get_method(method).process(Acquisition(data, x, y, meta={"bit_depth": 12}), {},
                                      recipe), recipe


def _gob(m: int = 40, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder seen from the side: its flanks deflect, its central column does not."""
    a = np.broadcast_to(_free_beam(), (m, n, J, K)).copy()
    truth = np.zeros((m, n), bool)
    truth[3:m - 3, 6:26] = True
    a[3:m - 3, 6:14] = _deflected_beam(-2)
    a[3:m - 3, 18:26] = _deflected_beam(2)
    return a, truth  # columns 14..17 of the part pass the beam on undeflected


def test_flat_central_column_is_part_of_the_gob():
    a, truth = _gob()
    counts = acquire_counts(a, np.random.default_rng(0), laser_drift=0.01)
    p, _ = _process("cmd", {"deflection_map": counts}, *truth.shape)
    assert p.reason is None
    outline = deflection_part_mask(counts, full_scale=4095)
    assert outline[truth].all(), "the undeflected central column was taken for background"
    assert not outline[~truth].any()
    # judged: where the gradient's four neighbours all lie on the part
    inner = np.zeros_like(truth)
    inner[4:-4, 7:25] = True
    assert (p.mask == inner).all()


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


def test_psd_finds_a_pane_deflecting_less_than_the_old_fixed_level():
    """A curved pane deflects a few 1e-3 (less than the former fixed 0.01 level)."""
    m = n = 64
    rng = np.random.default_rng(2)
    xx = np.broadcast_to(np.arange(n) - 31.5, (m, n))
    yy = np.broadcast_to((np.arange(m) - 31.5)[:, None], (m, n))
    truth = (np.abs(xx) < 28) & (np.abs(yy) < 28)
    w = np.zeros((m, n, 2))
    w[..., 0] = np.where(truth, 0.004 * xx / 28, 0.0)
    w[..., 1] = np.where(truth, 0.004 * yy / 28, 0.0)
    w += rng.normal(0.0, 0.0004, w.shape)
    p, _ = _process("psd", {"psd": w.astype(np.float32)}, m, n)
    assert p.reason is None
    assert p.mask[truth].all() and not p.mask[~truth].any()


def test_hull_and_fill_completion():
    d = np.zeros((40, 40), bool)
    d[2:38, 2:10] = d[2:38, 30:38] = True  # two flanks, nothing visible between them
    d[0, 39] = True  # a one-sample speck far off: dropped, does not stretch the hull
    hull = outline_from_disturbance(d)
    assert hull[2:38, 2:38].all() and hull.sum() == 36 * 36
    fill = outline_from_disturbance(d, completion="fill")
    assert not fill[20, 20] and not fill[0, 39] and fill[2:38, 2:10].all()
    assert not outline_from_disturbance(np.zeros((5, 5), bool)).any()


def test_recipe_gives_the_outline():
    m, n = 40, 32
    counts = acquire_counts(np.broadcast_to(_free_beam(), (m, n, J, K)),
                            np.random.default_rng(3))
    p, recipe = _process("cmd", {"deflection_map": counts}, m, n)
    assert p.reason == "no part found in the field"  # nothing disturbs the beam
    p, recipe = _process("cmd", {"deflection_map": counts}, m, n,
                         part={"rect_mm": [2.0, 2.0, 12.0, 16.0]}, edge_margin_mm=0.5)
    assert p.reason is None and p.mask.all()
    judged = inspectable_mask(p.mask, p.x_mm, p.y_mm, recipe.masks)
    cols, rows = np.flatnonzero(judged.any(0)), np.flatnonzero(judged.any(1))
    # rect 2..12 mm in x (columns 4..24 at 0.5 mm) less one pixel of margin on each side
    assert (cols[0], cols[-1], rows[0], rows[-1]) == (5, 23, 5, 31)
    p, recipe = _process("cmd", {"deflection_map": counts}, m, n, part="field",
                         edge_margin_mm=0.0)
    assert inspectable_mask(p.mask, p.x_mm, p.y_mm, recipe.masks).all()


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


def test_cmd_leaves_the_ring_of_rim_cut_beams_out_of_the_judged_area():
    """A lens-like disc whose rim cuts the beams of a one-sample ring: with the beam's
    diameter in the recipe the cmd part mask keeps those beams, and the samples whose
    gradient compares them, out, so the edge margin keeps the rim's intense score out of
    the judged area."""
    m = n = 48
    yy, xx = np.mgrid[:m, :n]
    r = np.hypot(yy - 23.5, xx - 23.5)
    disc, rim = r <= 15, (r > 15) & (r <= 16)
    a = np.broadcast_to(_free_beam(), (m, n, J, K)).copy()
    a[disc] = _deflected_beam(1)
    a[rim] = 0.5 * _free_beam() + 0.5 * _deflected_beam(2)  # half on the rim, half free
    counts = acquire_counts(a, np.random.default_rng(5), laser_drift=0.01)
    x, y = np.arange(n) * 0.5, np.arange(m) * 0.5
    recipe = Recipe(id="r", method="cmd", masks=MaskSpec(edge_margin_mm=1.0),
                    acquisition={"spatial": [m, n], "beam_diameter_mm": 0.5})
    p = get_method("cmd").process(Acquisition({"deflection_map": counts}, x, y,
                                              meta={"bit_depth": 12}), {}, recipe)
    assert deflection_part_mask(counts, full_scale=4095)[rim].all()  # the rim is touched
    assert p.reason is None and not p.mask[rim].any() and p.mask[r <= 13].all()
    judged = inspectable_mask(p.mask, p.x_mm, p.y_mm, recipe.masks)
    # the gradient reaches one sample: no judged sample has a rim-cut beam beside it
    beside_rim = cv2.dilate(rim.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert judged.any() and not (judged & beside_rim).any()
    # the same margin measured from the touched outline judges beside the rim
    touched = deflection_part_mask(counts, full_scale=4095)
    assert (inspectable_mask(touched, x, y, recipe.masks) & beside_rim).any()
