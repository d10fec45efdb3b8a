"""Typed recipe parameters (station/inspection/params.py): every method declares a ``Params`` model,
and a recipe is validated against it when loaded (start-up error naming the file and the
key path) and when saved (``PUT`` answers 422 naming the key path)."""

from __future__ import annotations

import pytest
import yaml
from pydantic import ValidationError

from station.inspection.methods import method_names, method_params
from station.inspection.methods.camera import CameraParams, InverseLfParams
from station.inspection.methods.ltm import LtmParams
from station.inspection.methods.scanner import ScanParams
from station.inspection.methods.schlieren import SchlierenParams
from station.inspection.params import MethodParams, NoParams
from station.inspection.recipes import Recipe, load_recipe_dir
from station.settings import REPO_ROOT

from .conftest import mock_station


def test_every_method_declares_its_params():
    for name in method_names():
        if name.startswith("test-"):
            continue
        params = method_params(name)
        assert issubclass(params, MethodParams) and params is not NoParams, name


def test_every_shipped_recipe_validates_against_its_method():
    recipes = load_recipe_dir(REPO_ROOT / "config" / "recipes")
    assert recipes
    for recipe in recipes.values():
        assert isinstance(recipe.params, method_params(recipe.method)), recipe.id


def test_the_parsed_params_are_parsed_once_and_follow_a_copy():
    recipe = Recipe(id="r", method="cmd", acquisition={"spatial": [12, 10]})
    p = ScanParams.of(recipe)
    assert p is recipe.params and p.spatial == (12, 10) and p.part_completion == "hull"
    assert ScanParams.of(recipe) is p
    # The recipe keeps its acquisition block as written (the JSON shape is unchanged).
    assert recipe.public()["acquisition"] == {"spatial": [12, 10]}
    copy = recipe.model_copy(update={"acquisition": {"spatial": [20, 30]}})
    assert ScanParams.of(copy).spatial == (20, 30)


def _bad(method: str, acquisition: dict) -> list[dict]:
    with pytest.raises(ValidationError) as err:
        Recipe(id="r", method=method, acquisition=acquisition)
    return err.value.errors()


def test_the_spatail_misspelling_is_refused_naming_the_key_path():
    errors = _bad("cmd", {"spatail": [96, 96]})
    assert [(e["loc"], e["type"]) for e in errors] == [(("acquisition", "spatail"),
                                                       "extra_forbidden")]


@pytest.mark.parametrize(("method", "acquisition", "loc"), [
    ("cmd", {"spatial": [2, 96]}, ("acquisition", "spatial", 0)),
    ("cmd", {"spatial": [96, 100_000]}, ("acquisition", "spatial", 1)),
    ("cmd", {"spatial": [96]}, ("acquisition", "spatial", 1)),  # N missing
    ("cmd", {"angular": [0, 9]}, ("acquisition", "angular", 0)),
    ("emd", {"rays_per_beam": 1_000_000}, ("acquisition", "rays_per_beam")),
    ("psd", {"exposure_us": 0}, ("acquisition", "exposure_us")),
    ("psd", {"part_completion": "convex"}, ("acquisition", "part_completion")),
    ("euclidean", {"timeout_s": -1}, ("acquisition", "timeout_s")),
    ("inverse-lf", {"exposure_us": 1e9}, ("acquisition", "exposure_us")),
    ("brightfield", {"background_window": 0}, ("acquisition", "background_window")),
    ("inverse-lf", {"code": "morse"}, ("acquisition", "code")),
    ("inverse-lf", {"lfg_px_per_mm": [1e9, 0, 0, 1]}, ("acquisition", "lfg_px_per_mm", 0)),
    ("inverse-lf", {"lfg_px_per_mm": [2, 0, 0, "nan"]}, ("acquisition", "lfg_px_per_mm", 3)),
    ("inverse-lf", {"lfg_px_per_mm": [2, 0, 0]}, ("acquisition", "lfg_px_per_mm", 3)),
    ("ltm-count", {"blocks": [65, 1]}, ("acquisition", "blocks", 0)),
    ("ltm-width", {"mode": "raster"}, ("acquisition", "mode")),
    ("schlieren-cmd", {"distance": "cosine"}, ("acquisition", "distance")),
    ("schlieren-cmd", {"max_angle_deg": 90}, ("acquisition", "max_angle_deg")),
])
def test_out_of_range_keys_are_refused_naming_the_key_path(method, acquisition, loc):
    assert [e["loc"] for e in _bad(method, acquisition)] == [loc]


@pytest.mark.parametrize(("method", "acquisition", "text"), [
    ("cmd", {"spatial": [2048, 2048], "angular": [64, 64]}, "GiB"),
    ("ltm-count", {"blocks": [40, 40]}, "images"),
    ("ltm-count", {"blocks": [40, 40], "mode": "scan"}, "1600 images"),
    ("schlieren-cmd", {"angular": [64, 64]}, "bins"),
])
def test_memory_bounds_refuse_a_job_a_station_cannot_hold(method, acquisition, text):
    errors = _bad(method, acquisition)
    assert errors[0]["loc"] == ("acquisition",) and text in errors[0]["msg"]


def test_a_singular_display_map_is_refused():
    # [[2, 4], [1, 2]] maps the object plane onto a line: no display move would realise a
    # part's shift (the inspection would fail on a singular solve mid-job).
    errors = _bad("inverse-lf", {"lfg_px_per_mm": [2, 4, 1, 2]})
    assert errors[0]["loc"] == ("acquisition",) and "invertible" in errors[0]["msg"]
    assert InverseLfParams.from_recipe({"lfg_px_per_mm": [2, 0.1, 0, 2]}).lfg_px_per_mm \
        == (2, 0.1, 0, 2)


def test_subclass_params_keep_the_camera_keys_and_the_old_pairs():
    lp, cp = LtmParams.from_recipe({"blocks": [7, 7], "exposure_us": 500})
    assert lp is cp and isinstance(cp, CameraParams) and cp.exposure_us == 500
    sp, cp = SchlierenParams.from_recipe({"angular": [5, 5], "pixel_mm": 0.2})
    assert sp.angular == (5, 5) and cp.pixel_mm == 0.2
    with pytest.raises(ValueError, match="spatail"):
        ScanParams.from_recipe({"spatail": [9, 9]})


def test_a_recipe_file_with_a_bad_key_is_a_start_up_error_naming_file_and_path(tmp_path):
    (tmp_path / "cmd-typo.yaml").write_text(yaml.safe_dump(
        {"method": "cmd", "acquisition": {"spatail": [96, 96]}}))
    with pytest.raises(ValueError, match=r"cmd-typo\.yaml") as err:
        load_recipe_dir(tmp_path)
    assert "acquisition.spatail" in str(err.value)


async def test_put_with_a_misspelt_key_is_422_naming_the_key_path(mock_settings):
    body = {"method": "cmd", "acquisition": {"spatail": [96, 96]}}
    async with mock_station(mock_settings()) as c:
        r = await c.put("/api/v1/recipes/cmd-new", json=body)
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert set(err) == {"code", "message", "device", "hint"}
        assert err["code"] == "invalid_request" and err["device"] == "recipes"
        assert "acquisition.spatail" in err["message"]
        assert "spatial" in err["hint"]  # the known keys
        assert (await c.get("/api/v1/recipes/cmd-new")).status_code == 404
        r = await c.put("/api/v1/recipes/cmd-new", json={
            "method": "cmd", "acquisition": {"spatial": [96, 5000]}})
        assert r.status_code == 422 and "acquisition.spatial.1" in r.json()["error"]["message"]
        ok = await c.put("/api/v1/recipes/cmd-new", json={
            "method": "cmd", "acquisition": {"spatial": [96, 96]}})
        assert ok.status_code == 200, ok.text
        assert ok.json()["acquisition"] == {"spatial": [96, 96]}
