"""Lens power in the decide step and per-defect classes (issue 24).

The lens is drawn here (not in config/scenes): R₁ 30 mm, R₂ −60 mm, 4 mm thick, n 1.62,
Ø 20 mm (thick-lens EFL 32.82 mm), scanned 48² over 24 mm with 9×9 bins over ±20°.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import sim
from pipeline.optics import thick_lens_efl
from station.inspection import lens
from station.inspection import tolerance as iso
from station.inspection.decide import decide
from station.inspection.methods import get_method
from station.inspection.methods.base import Acquisition
from station.inspection.recipes import Recipe
from station.inspection.teaching import TeachLot

LENS = {"kind": "lens", "diameter_mm": 20, "center_thickness_mm": 4.0, "front_radius_mm": 30.0,
        "back_radius_mm": -60.0, "ior": 1.62}
SCAN = {"field_mm": [24, 24], "spatial": [48, 48], "angular": [9, 9], "max_angle_deg": 20,
        "beam_diameter_mm": 0.3, "rays_per_beam": 16}


def _scene(name: str, seed: int = 3, **obj) -> dict:
    lens_ = {**LENS, **obj}
    return {"name": name, "seed": seed, "object": lens_, "scanner": SCAN,
            "variation": {"radius_rel_sigma": 0.002, "thickness_sigma_mm": 0.01,
                          "ior_sigma": 0.0002, "shift_sigma_mm": 0.02}}


def _acq(scene: dict, seed: int) -> Acquisition:
    r = sim.render_scanner(sim.load_scene(copy.deepcopy(scene)))
    rng = np.random.default_rng(seed)
    counts = rng.poisson(r.deflection_map * 4000).astype(np.uint16)
    psd = (r.psd + rng.normal(0, 2e-4, r.psd.shape)).astype(np.float32)
    return Acquisition(data={"deflection_map": counts, "psd": psd}, x_mm=r.x_mm, y_mm=r.y_mm,
                       meta={"bit_depth": 12, "max_angle_deg": 20})


def _recipe(method: str) -> Recipe:
    return Recipe(id="drawn-lens", method=method,
                  acquisition={"spatial": [48, 48], "field_mm": [24, 24], "angular": [9, 9],
                               "max_angle_deg": 20, "beam_diameter_mm": 0.3},
                  masks={"edge_margin_mm": 1.0}, optics={"enabled": True},
                  threshold={"strategy": "sigma", "k": 6, "per_pixel": True, "floor": 0.05,
                             "dilate_px": 2})


@pytest.fixture(scope="module")
def lot() -> list[Acquisition]:
    return [_acq(_scene("drawn-ok", seed=10 + i), i) for i in range(4)]


@pytest.mark.parametrize("method", ["psd", "cmd"])
def test_power_out_of_tolerance_is_nok_for_power_with_no_defects(method, lot):
    recipe, m = _recipe(method), get_method(method)
    teach = TeachLot(recipe)
    for acq in lot[:3]:
        teach.add(m.process(acq, {}, recipe))
    taught = teach.taught()
    assert taught["optics_lot"].shape == (3, 3)
    good = decide(m.process(lot[3], taught, recipe), recipe, taught)
    assert good.verdict == "OK", good.reason
    efl = thick_lens_efl(30.0, -60.0, 4.0, 1.62)
    assert good.optics["focal_mm"] == pytest.approx(efl, rel=0.003)
    assert good.optics["lot"]["n"] == 3 and good.optics["lot"]["focal_sigma_mm"] < 0.1
    for name, obj in (("short-radius", {"front_radius_mm": 29.1}), ("index", {"ior": 1.62 * 1.03})):
        d = decide(m.process(_acq(_scene(name, seed=99, **obj), 7), taught, recipe), recipe,
                   taught)
        assert d.verdict == "NOK" and d.defects == []
        assert d.reason.startswith("power +") and "tolerance ±1 %" in d.reason, d.reason
        assert d.content()["optics"]["ok"] is False


def test_decentration_tolerance_names_the_figure():
    body = _recipe("psd").model_dump(mode="json")
    body["optics"] = {"enabled": True, "focal_mm": 32.8, "decenter_tol_mm": 0.1}
    recipe = Recipe.model_validate(body)
    from pipeline.optics import LensFit

    fit = LensFit(32.8, 30.49, 0.0, (0, 0), (0.3, 0.0), (0, 0), (0, 0), 0.1, 100,
                  np.eye(2) / 32.8, np.zeros((2, 10)), 9.0, 3)
    reason, content = lens.judge(fit, recipe, {})
    assert reason == "decentration 0.300 mm (+0.300, +0.000), tolerance 0.1 mm"
    assert content["nominal_focal_mm"] == 32.8


@pytest.mark.parametrize(("sig", "length", "expected"), [
    ({"elongation": 6.0}, 3.0, "scratch"),
    ({"elongation": 1.3, "power_ratio": 0.0, "scatter": 0.0, "misdirected": 0.0}, 1.0,
     "inclusion"),
    ({"elongation": 1.3, "power_ratio": 0.12, "scatter": 0.6, "misdirected": 1.0,
      "bent_share": 0.0}, 1.0, "bubble"),
    ({"elongation": 1.2, "power_ratio": 0.12, "scatter": 0.5, "misdirected": 1.0,
      "bent_share": 0.2}, 2.0, "shape"),
    ({"elongation": 1.0, "power_ratio": 1.0, "deflection_mrad": 20.0}, 1.0, "shape"),
    ({"elongation": 1.0, "power_ratio": 1.0, "scatter": 0.0}, 1.0, "unknown"),
])
def test_class_rule(sig, length, expected):
    assert lens._rule(sig, length) == expected


def test_scratch_graded_by_part_7_and_bubble_by_part_3_in_one_part():
    tol = iso.parse("1/2×0.25; 5/1×0.1; L1×0.04")
    bubble = {"class": "bubble", "area_mm2": 0.04, "grade_mm": 0.2, "length_mm": 0.2,
              "width_mm": 0.2}
    scratch = {"class": "scratch", "area_mm2": 0.3, "grade_mm": 0.548, "length_mm": 5.0,
               "width_mm": 0.06}
    ok, reason, res = iso.evaluate(tol, [bubble, scratch])
    by = {r.code: r for r in res}
    assert by["1/2×0.25"].defects == [0] and by["1/2×0.25"].ok  # the bubble, not the scratch
    assert by["L1×0.04"].defects == [1]
    assert not ok and reason == "long scratch #2 is 0.060 mm wide, above 0.04 mm " \
        "(ISO 10110-7 L1×0.04)"
    # without classes every code judges every defect, as before
    ok, reason, _ = iso.evaluate(iso.parse("1/2×0.25"), [{**scratch, "class": None}])
    assert not ok and reason.startswith("defect #1 has grade 0.548 mm")
    # a tolerance of part 3 only still judges a scratch (no code of its part)
    ok, reason, _ = iso.evaluate(iso.parse("1/2×0.25"), [scratch])
    assert reason == "defect #1 (scratch) has grade 0.548 mm, above 0.25 mm (ISO 10110-3 1/2×0.25)"
