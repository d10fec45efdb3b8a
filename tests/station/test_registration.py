"""The registered variation model (:mod:`station.inspection.registration`): teaching in the
reference frame, moved taught images and design features, the pose in every result, and a part that
cannot be registered — another part type, or one placed beyond the capture range — NOK
with a reason in words, through the decide step, the REST API and ``station inspect``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from station.app import create_app
from station.cli import main as station_main
from station.inspection.decide import decide, inspectable_mask
from station.inspection.methods import Processed
from station.inspection.recipes import Recipe
from station.inspection.registration import TeachLot
from tests.station.conftest import LENS, client_for, sim_recipe, wait_result, write_recipes

N = 48
PITCH = 0.5
AXIS = (np.arange(N) - (N - 1) / 2) * PITCH


def _part(shift_px=(0, 0), radius=18.0, seed=0, spot=None) -> Processed:
    """A round part with one-sample-wide rings of high score (a lens's bin crossings)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:N, :N].astype(np.float64)
    r = np.hypot(yy - 23.5 - shift_px[0], xx - 23.5 - shift_px[1])
    mask = r <= radius
    score = 0.1 + rng.normal(0, 0.01, (N, N))
    for ring in (6.0, 11.0, 15.0):
        score[np.abs(r - ring) < 0.5] += 2.0
    if spot is not None:
        score[spot[0]:spot[0] + 2, spot[1]:spot[1] + 2] += 1.0
    return Processed(score.astype(np.float32), AXIS.copy(), AXIS.copy(), mask)


def _recipe(**kw) -> Recipe:
    kw = {"masks": {"edge_margin_mm": 1.0}, **kw}
    return Recipe(id="r", method="cmd", threshold={"strategy": "sigma", "k": 6,
                  "per_pixel": True, "dilate_px": 1}, tolerance="1/1×0.5", **kw)


def _teach(recipe, shifts=((0, 0), (0, 0.4), (0.3, -0.2), (-0.4, 0.1))):
    lot = TeachLot(recipe)
    for k, s in enumerate(shifts):
        lot.add(_part(s, seed=k))
    return lot.taught()


@pytest.mark.parametrize("subsample", [False, True])
def test_a_shifted_good_part_passes_only_when_registered(subsample):
    recipe = _recipe(registration={"subsample": subsample})
    taught = _teach(recipe)
    assert {"reg_outline", "reg_mask", "reg_lot", "score_max"} <= set(taught)
    assert ("reg_image" in taught) == subsample  # the structure the pose is refined on
    good = _part((4, -6), seed=9)  # 2 mm down, 3 mm left: the rings moved
    d = decide(good, recipe, taught)
    assert d.verdict == "OK", d.reason
    assert d.pose["shift_mm"] == [pytest.approx(-3.0, abs=0.05), pytest.approx(2.0, abs=0.05)]
    assert d.pose["rotation_deg"] == 0.0 and d.content()["pose"] == d.pose
    unregistered = {k: v for k, v in taught.items() if not k.startswith("reg_")}
    assert decide(good, recipe, unregistered).verdict == "NOK"  # the old behaviour
    assert decide(good, recipe, unregistered).pose is None
    bad = _part((4, -6), seed=9, spot=(27, 26))  # a defect between the moved rings
    d = decide(bad, recipe, taught)
    assert d.verdict == "NOK" and d.defects and "wrong" not in (d.reason or "")


def test_design_features_move_with_the_part():
    recipe = _recipe(masks={"edge_margin_mm": 1.0, "exclude": [{"circle_mm": [4.2, 0.0, 1.0]}]})
    taught = _teach(recipe)
    # The part moved 3 samples (1.5 mm) right: the feature with it, to x = 5.7 mm
    # (column 34.9); a flaw there lies in the moved feature, not in the taught place.
    shifted = _part((0, 3), seed=5, spot=(23, 34))
    d = decide(shifted, recipe, taught)
    assert d.verdict == "OK", d.defects
    assert not d.mask[23:25, 34:36].any() and d.mask[23, 31]
    assert inspectable_mask(shifted.mask, AXIS, AXIS, recipe.masks)[23:25, 34:36].all()
    assert decide(_part((0, 3), seed=5), recipe, taught).verdict == "OK"


def test_wrong_part_type_and_misplaced_parts_are_named():
    recipe = _recipe(registration={"capture_mm": 2.0})
    taught = _teach(recipe)
    small = decide(_part(radius=14.0, seed=7), recipe, taught)
    assert small.verdict == "NOK" and small.defects == []
    assert small.reason.startswith("wrong part type: outline diameter")
    far = decide(_part((0, 6), seed=7), recipe, taught)  # 3 mm, capture range 2 mm
    assert far.verdict == "NOK" and far.reason.startswith("misplaced: shifted 3.0")
    assert far.pose["shift_mm"][0] == pytest.approx(3.0, abs=0.05)
    square = _part(seed=7)
    yy, xx = np.mgrid[:N, :N]
    square.mask = (np.abs(yy - 23.5) <= 16) & (np.abs(xx - 23.5) <= 16)  # same area, not round
    d = decide(square, recipe, taught)
    assert d.verdict == "NOK" and d.reason.startswith("wrong part type"), d.reason
    off = _recipe(registration={"enabled": False})
    assert decide(_part(radius=14.0, seed=7), off, _teach(off)).pose is None


def test_a_part_the_field_cuts_is_registered_and_judged_where_seen():
    recipe = _recipe()
    taught = _teach(recipe)
    cut = _part((0, 8), seed=3)  # the disc reaches 2.5 samples past the field's edge
    inner = np.zeros((N, N), bool)
    inner[3:-3, 3:-3] = True  # the judged outline recedes from the cut edge
    cut.mask &= inner
    d = decide(cut, recipe, taught)
    assert d.verdict == "OK", d.reason
    assert d.pose["shift_mm"][0] == pytest.approx(4.0, abs=0.3)
    small = _part((0, 8), radius=14.0, seed=3)
    small.mask &= inner
    d = decide(small, recipe, taught)
    # Near the edge only the overlap can tell: the small part slides the match outwards.
    assert d.verdict == "NOK" and d.defects == []
    assert d.reason.startswith(("wrong part type", "misplaced")), d.reason


def test_a_teach_lot_the_field_cuts_in_part_is_refused_with_the_part_named():
    # Two whole good parts, then one placed so far off that the field cuts it: the model
    # would silently lose its registration (its reference must be whole) — the teach
    # stops and says which part, and what to do.
    lot = TeachLot(_recipe())
    lot.add(_part((0, 0), seed=0))
    lot.add(_part((0, 0.4), seed=1))
    with pytest.raises(ValueError, match=r"good part 3: the scan field's border cuts good "
                                         r"part\(s\) 3 of the teach lot but not part\(s\) "
                                         r"1, 2.*place good part\(s\) 3 again, or enlarge "
                                         r"the recipe's field"):
        lot.add(_part((0, 8), seed=2))
    # The same when the first (the reference) is the one cut.
    lot = TeachLot(_recipe())
    lot.add(_part((8, 0), seed=0))
    with pytest.raises(ValueError, match=r"good part 2: .* cuts good part\(s\) 1 of the "
                                         r"teach lot but not part\(s\) 2"):
        lot.add(_part((0, 0), seed=1))


def test_a_part_larger_than_the_field_is_taught_unregistered():
    # Cut in every teach part (a pane larger than the field): no registration model, and
    # no error — its outline is the field's, not the part's.
    lot = TeachLot(_recipe())
    for k in range(3):
        lot.add(_part((0, 0.3 * k), radius=40.0, seed=k))
    taught = lot.taught()
    assert "score_mean" in taught and "reg_outline" not in taught


def test_a_part_of_the_taught_outline_but_other_structure_is_the_wrong_type():
    recipe = _recipe()
    # placed on whole samples (the sub-sample scatter of _teach leaves the one-sample rings
    # half a sample off their nearest move: a lot that matches itself poorly checks little)
    taught = _teach(recipe, shifts=((0, 0), (0, 1), (1, 0), (-1, 1)))
    assert taught["reg_structure"].shape == (3,) and taught["reg_structure"].min() > 0.9
    other = _part(seed=8)  # same outline, its rings elsewhere (another curvature)
    yy, xx = np.mgrid[:N, :N].astype(np.float64)
    r = np.hypot(yy - 23.5, xx - 23.5)
    other.score = (0.1 + np.random.default_rng(8).normal(0, 0.01, (N, N))).astype(np.float32)
    for ring in (4.0, 8.5, 13.0, 17.0):
        other.score[np.abs(r - ring) < 0.5] += 2.0
    d = decide(other, recipe, taught)
    assert d.verdict == "NOK" and d.defects == []
    assert d.reason.startswith("wrong part type: the score image lacks the taught structure")
    # a defect on a good part is a defect, not another part type
    d = decide(_part((4, -6), seed=9, spot=(27, 26)), recipe, taught)
    assert d.verdict == "NOK" and d.defects and "wrong" not in (d.reason or "")
    # a recipe taught before (no lot structure): a list of defects, as before
    old = {k: v for k, v in taught.items() if k != "reg_structure"}
    d = decide(other, recipe, old)
    assert d.verdict == "NOK" and d.defects and not d.reason.startswith("wrong part type")


def test_registration_recipe_keys_are_bounded():
    with pytest.raises(ValueError, match="capture_mm"):
        _recipe(registration={"capture_mm": -1})
    with pytest.raises(ValueError, match="spread_k"):
        _recipe(registration={"spread_k": 0})
    with pytest.raises(ValueError, match=r"extra|unknown|not permitted"):
        _recipe(registration={"capture": 1})


# ----------------------------------------------------------------- through the station
OTHER = {**LENS, "name": "lens-other-type",
         "object": {"kind": "lens", "diameter_mm": 9.0, "center_thickness_mm": 2.5,
                    "front_radius_mm": 20.0, "back_radius_mm": -20.0, "ior": 1.5}}
#: The harder case: the same diameter (the outline cannot tell), another curvature.
SAME_SIZE = {**LENS, "name": "lens-same-size-other-radius",
             "object": {**LENS["object"], "front_radius_mm": 20.0, "back_radius_mm": -20.0}}
FAR = {**LENS, "name": "lens-small-far", "pose": {"shift_mm": [1.6, 0.0, 0.0]}}
NEAR = {**LENS, "name": "lens-small-near", "pose": {"shift_mm": [0.5, 0.0, 0.0]}}


@pytest.fixture
def reg_settings(sim_settings, tmp_path):
    recipe = sim_recipe("cmd-reg", "cmd", 0.05)
    recipe["registration"] = {"capture_mm": 1.0}
    write_recipes(tmp_path / "recipes", [recipe])
    return sim_settings


async def test_rest_results_carry_the_pose_and_name_unregistrable_parts(reg_settings):
    app = create_app(reg_settings())
    async with client_for(app) as c:
        r = await c.post("/api/v1/recipes/cmd-reg/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        out = {}
        for scene in (NEAR, OTHER, SAME_SIZE, FAR):
            assert (await c.put("/api/v1/sim/part", json={"scene": scene})).status_code == 200
            r = await c.post("/api/v1/jobs", json={"part_id": scene["name"],
                                                    "recipe_id": "cmd-reg"})
            out[scene["name"]] = (await wait_result(c, r.json()["job_id"]))["content"]
    near = out["lens-small-near"]
    assert near["verdict"] == "OK", near
    assert near["pose"]["shift_mm"][0] == pytest.approx(0.5, abs=0.25)
    other = out["lens-other-type"]
    assert other["verdict"] == "NOK" and other["reason"].startswith("wrong part type"), other
    assert other["defects"] == []
    same = out["lens-same-size-other-radius"]
    assert same["verdict"] == "NOK" and same["defects"] == [], same
    assert same["reason"].startswith("wrong part type: the score image lacks the taught "
                                     "structure"), same
    far = out["lens-small-far"]
    assert far["verdict"] == "NOK" and far["reason"].startswith("misplaced"), far


@pytest.mark.parametrize("scene, reason", [(OTHER, "wrong part type"),
                                           (SAME_SIZE, "wrong part type: the score image"),
                                           (FAR, "misplaced")])
def test_station_inspect_names_unregistrable_parts(reg_settings, capsys, scene, reason):
    settings = reg_settings()
    scenes = settings.scenes_dir
    (scenes / f"{scene['name']}.yaml").write_text(yaml.safe_dump(scene))
    rc = station_main(["inspect", scene["name"], "--method", "cmd", "--recipe", "cmd-reg",
                       "--reference", "lens-small-ok", "--recipes-dir",
                       str(settings.recipes_dir), "--scenes-dir", str(scenes), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["verdict"] == "NOK" and out["reason"].startswith(reason), out
    assert out["defects"] == [] and set(out["pose"]) == {"shift_mm", "rotation_deg", "tilt_deg"}


@pytest.mark.parametrize("masks", [{"edge_margin_mm": 20.0},
                                   {"edge_margin_mm": 1.0,
                                    "exclude": [{"rect_mm": [-12, -12, 12, 12]}]}])
def test_a_part_with_nothing_left_to_judge_is_nok_not_ok(masks):
    # The masks leave none of the found part: "no defect" would be a verdict on nothing.
    recipe = Recipe(id="r", method="cmd", threshold={"strategy": "fixed", "value": 1.0},
                    masks=masks)
    d = decide(_part(seed=1), recipe, {})
    assert d.verdict == "NOK" and d.defects == []
    assert d.reason.startswith("nothing to judge: the recipe's masks leave none of the part's")
    assert "check masks.edge_margin_mm and masks.exclude" in d.reason
    # A method that says why itself keeps its reason.
    part = _part(seed=1)
    part.reason = "part missing: the light never reached the detector"
    assert decide(part, recipe, {}).reason == part.reason
