"""The scanner methods' part finder through the methods: flat zones, weakly deflecting
panes, and the recipe's explicit outline (``masks.part``); the finder itself is tested in
``tests/pipeline/test_part.py``.

Synthetic deflection maps keep these fast: a free-field beam puts 99 % of its power in the
undeflected bin; a part either deflects the beam out of it or — a locally parallel slab —
passes it on exactly like the empty field. The counts get the simulated scanner's own
noise (shot noise, read noise, laser drift over the lines, 12-bit ADC).
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.part import deflection_part_mask
from sim.devices.scanner import acquire_counts
from station.inspection.decide import inspectable_mask
from station.inspection.methods import Acquisition, get_method
from station.inspection.recipes import MaskSpec, Recipe
from tests._beams import J, K
from tests._beams import deflected_beam as _deflected_beam
from tests._beams import free_beam as _free_beam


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


def test_excluded_zones_grow_by_the_gradients_reach():
    """A gradient at a sample beside an excluded zone compares it with one inside: such
    samples are not judged either (the rows next to a headlamp's ripple zone)."""
    m, n = 40, 32
    counts = acquire_counts(np.broadcast_to(_free_beam(), (m, n, J, K)),
                            np.random.default_rng(6))
    p, recipe = _process("cmd", {"deflection_map": counts}, m, n, part="field",
                         edge_margin_mm=0.0, exclude=({"rect_mm": [4.0, 4.0, 8.0, 8.0]},))
    assert p.reach_px == 1
    zone = inspectable_mask(p.mask, p.x_mm, p.y_mm, recipe.masks)
    grown = inspectable_mask(p.mask, p.x_mm, p.y_mm, recipe.masks, reach_px=1)
    lost = zone & ~grown
    assert lost.sum() == 4 * 9  # one sample round the 9×9-sample zone, no corners
    assert lost[7, 8:17].all() and lost[17, 8:17].all() and not lost[7, 7]
