"""Bounded inputs through the API (issue 14): scenes are names or inline documents, never
paths; sizes are bounded; NaN/inf refused; one error shape for every status."""

from __future__ import annotations

import json

import pytest

from station.app import create_app
from tests.station.conftest import LENS, client_for, mock_station

SHAPE = {"code", "message", "device", "hint"}


def _error(r, status):
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"}, body
    assert SHAPE <= set(body["error"]), body
    return body["error"]


@pytest.mark.parametrize(
    ("scene", "text"),
    [
        ("/dev/zero", "not a plain name"),
        ("/etc/passwd", "not a plain name"),
        ("../scenes/lens-small-ok", "not a plain name"),
        ("..", "not a plain name"),
        ("lens-small-ok/../../x", "not a plain name"),
        ("name: x\nobject: {kind: none}", "not a plain name"),  # YAML text is no name
        ("lens-biconvex-ok", "no scene named 'lens-biconvex-ok'"),  # only scenes_dir counts
        ({**LENS, "camera": {"shape": [100000, 100000]}}, "camera.shape"),
        ({**LENS, "scanner": {"spatial": [4096, 4096]}}, "exceeds the bound"),
        ({**LENS, "defects": [{"kind": "bubble"}] * 100}, "at most 62"),
    ],
)
async def test_scene_reproducers_are_422_and_keep_the_part(sim_settings, scene, text):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        before = (await c.get("/api/v1/sim/part")).json()
        err = _error(await c.put("/api/v1/sim/part", json={"scene": scene}), 422)
        assert text in err["message"], err
        after = (await c.get("/api/v1/sim/part")).json()
        assert after["hash"] == before["hash"]
        assert (await c.get("/health")).status_code == 200


async def test_nan_in_a_json_body_is_422(sim_settings):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        raw = json.dumps({"scene": {**LENS, "defects": [
            {"kind": "bubble", "center_mm": [float("nan"), 0.0, 0.0], "radius_mm": 0.3}]}})
        assert "NaN" in raw
        r = await c.put("/api/v1/sim/part", content=raw,
                        headers={"content-type": "application/json"})
        err = _error(r, 422)
        assert "NaN" in err["message"]
        for const in ("Infinity", "-Infinity"):
            r = await c.post("/api/v1/jobs", headers={"content-type": "application/json"},
                             content='{"part_id": "p", "recipe_id": "cmd-small", "x": '
                             + const + "}")
            assert const in _error(r, 422)["message"]
        # a string that merely contains the word is fine
        r = await c.put("/api/v1/sim/part", json={"scene": {**LENS, "name": "NaN-Infinity"}})
        assert r.status_code == 200, r.text


async def test_every_status_has_the_one_error_shape(mock_settings):
    async with mock_station(mock_settings()) as c:
        err = _error(await c.get("/api/v1/no-such-thing"), 404)
        assert err["code"] == "not_found" and "/api/v1/no-such-thing" in err["message"]
        r = await c.delete("/api/v1/jobs")
        err = _error(r, 405)
        assert err["code"] == "method_not_allowed" and "POST" in r.headers["allow"]
        err = _error(await c.post("/api/v1/jobs", content=b"{not json",
                                  headers={"content-type": "application/json"}), 422)
        assert err["code"] == "invalid_request"
        err = _error(await c.get("/api/v1/results", params={"before": 2**63}), 422)
        assert "before" in err["message"]
        r = await c.get("/api/v1/results", params={"before": 2**63 - 1})
        assert r.status_code == 200, r.text
        _error(await c.get("/api/v1/results", headers={"Authorization": "Bearer nope"}), 401)


async def test_a_chunked_body_over_the_limit_is_413(mock_settings):
    async with mock_station(mock_settings(max_body_bytes=2048)) as c:
        async def chunks():
            yield b'{"part_id": "'
            for _ in range(10):
                yield b"x" * 512
            yield b'", "recipe_id": "fake"}'

        r = await c.post("/api/v1/jobs", content=chunks(),
                         headers={"content-type": "application/json"})
        assert "content-length" not in {k.lower() for k in r.request.headers}
        err = _error(r, 413)
        assert err["code"] == "body_too_large" and "2048" in err["message"]
        r = await c.post("/api/v1/jobs", content=b"x" * 4096,
                         headers={"content-type": "application/json"})
        assert _error(r, 413)["code"] == "body_too_large"


def test_openapi_declares_the_bearer_scheme_errors_and_bodies(mock_settings):
    from station.app import create_app as make

    doc = make(mock_settings()).openapi()
    assert doc["components"]["securitySchemes"]["bearer"] == {
        "type": "http", "scheme": "bearer",
        "description": "a station token: `Authorization: Bearer <token>`"}
    error_ref = {"$ref": "#/components/schemas/ErrorBody"}
    assert "HTTPValidationError" not in doc["components"]["schemas"]
    ops = [(path, method, op) for path, item in doc["paths"].items()
           for method, op in item.items()]
    assert len(ops) > 30
    for path, method, op in ops:
        codes = set(op["responses"])
        if path.startswith("/api/"):
            assert op.get("security") == [{"bearer": []}], (method, path)
            assert {"401", "403", "404", "409", "429", "503"} <= codes, (method, path)
        if "requestBody" in op:
            assert {"400", "413", "422"} <= codes, (method, path)
        for code, resp in op["responses"].items():
            if int(code) >= 400 and path != "/ready":
                assert resp["content"]["application/json"]["schema"] == error_ref, (path, code)
    typed = {op["operationId"]: op for _, _, op in ops}
    for oid in ("get_system", "create_job", "list_results", "get_result", "list_recipes",
                "place_part", "health"):
        schema = next(iter(typed[oid]["responses"].values()))["content"]["application/json"]
        assert schema["schema"]["$ref"].startswith("#/components/schemas/"), oid
    body = typed["place_part"]["requestBody"]["content"]["application/json"]["schema"]
    scene = doc["components"]["schemas"]["PartPlacement"]["properties"]["scene"]["anyOf"]
    assert body == {"$ref": "#/components/schemas/PartPlacement"}
    assert scene[1] == {"$ref": "#/components/schemas/Scene"} and "pattern" in scene[0]
    assert typed["ready"]["responses"]["503"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/Ready"}


async def test_405_allows_every_method_of_the_path(mock_settings):
    async with mock_station(mock_settings()) as c:
        r = await c.options("/api/v1/system/continuous")
        assert _error(r, 405)["code"] == "method_not_allowed"
        assert r.headers["allow"] == "DELETE, POST"
        r = await c.patch("/api/v1/recipes/fake")
        assert _error(r, 405) and r.headers["allow"] == "GET, PUT"
