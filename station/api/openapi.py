"""The OpenAPI document: the one error shape and every error status, declared per route.

Routes declare their success bodies and their own special answers (``503`` queue full
with ``Retry-After``, ...); this module adds, once the document is generated, the error
answers every route shares, so a schema-driven client or fuzzer (schemathesis, in
``tests/station/test_fuzz_api.py``) can check them:

* ``401``/``403``/``429`` on every operation that takes the bearer token (``security``;
  429 + ``Retry-After`` after too many failed authentications from one address);
* ``400``, ``413``, ``422`` on every operation with a request body; ``422`` on every
  operation with parameters (FastAPI's validation, answered in the station's shape);
* ``404``, ``409``, ``503`` on every ``/api/`` operation (an unknown id or a resource this
  mode does not have; an action the state machine forbids; a device, the queue or the
  store unavailable).

Every one of them has the body :class:`ErrorBody` — ``{"error": {"code", "message",
"device", "hint"}}`` — which replaces FastAPI's ``HTTPValidationError`` for 422.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel, Field

__all__ = ["ErrorBody", "ErrorInfo", "install_openapi"]

_DESCRIPTIONS = {
    400: "malformed request (unreadable body)",
    401: "no, unknown, expired or revoked bearer token",
    403: "the token's role may not do this",
    404: "unknown id or path, or not available in this mode",
    409: "not allowed in the current state",
    413: "request body larger than max_body_bytes",
    429: "too many failed authentications from this address (Retry-After)",
    422: "invalid request (body, parameters, scene, recipe, memory budget)",
    503: "a device, the job queue or the store is unavailable (Retry-After when the queue "
         "is full)",
}


class ErrorInfo(BaseModel):
    code: str = Field(description="machine-readable error code, e.g. not_found, wrong_state")
    message: str = Field(description="what failed, in words")
    device: str | None = Field(description="the device or part of the station concerned")
    hint: str | None = Field(description="what to do about it")
    detail: list[dict[str, Any]] | None = Field(
        None, description="422 from request validation: one entry per invalid field")


class ErrorBody(BaseModel):
    """Every error answer of the station, for every status."""

    error: ErrorInfo


def _error_statuses(path: str, op: dict[str, Any]) -> set[int]:
    codes: set[int] = set()
    if op.get("security"):
        codes |= {401, 403, 429}
    if "requestBody" in op:
        codes |= {400, 413, 422}
    if op.get("parameters"):
        codes.add(422)
    if path.startswith("/api/"):
        codes |= {404, 409, 503}
    return codes


def declare_errors(schema: dict[str, Any]) -> dict[str, Any]:
    """Add the shared error answers to ``schema`` (an OpenAPI document) in place."""
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    body = ErrorBody.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in body.pop("$defs", {}).items():
        components[name] = sub
    components["ErrorBody"] = body
    ref = {"$ref": "#/components/schemas/ErrorBody"}
    for path, item in schema.get("paths", {}).items():
        for method, op in item.items():
            if method not in ("get", "put", "post", "delete", "patch"):
                continue
            responses = op.setdefault("responses", {})
            for code in sorted(_error_statuses(path, op) | {int(c) for c in responses
                                                               if c.isdigit()
                                                               and int(c) >= 400}):
                entry = responses.setdefault(str(code), {})
                entry.setdefault("description", _DESCRIPTIONS.get(code, "error"))
                if code == 422:  # FastAPI's HTTPValidationError is not what the station sends
                    entry["description"] = _DESCRIPTIONS[422]
                entry["content"] = {"application/json": {"schema": ref}}
    for unused in ("HTTPValidationError", "ValidationError"):
        components.pop(unused, None)
    return schema


def _component(components: dict[str, Any], model: type[BaseModel]) -> dict[str, Any]:
    sub = model.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, part in sub.pop("$defs", {}).items():
        components.setdefault(name, part)
    name = model.__name__
    components[name] = sub
    return {"$ref": f"#/components/schemas/{name}"}


def declare_bodies(schema: dict[str, Any]) -> dict[str, Any]:
    """Type the answers that are not 2xx but have a body of their own
    (:data:`station.api.models.OTHER`) and the free-form request bodies
    (:data:`~station.api.models.REQUESTS`) of ``schema`` in place. Success bodies are the
    routes' ``response_model``."""
    import importlib

    from station.api import models

    components = schema.setdefault("components", {}).setdefault("schemas", {})
    # An inline scene (PUT /api/v1/sim/part) is described by the scene model itself.
    from sim.scene import Scene

    _component(components, Scene)
    for item in schema.get("paths", {}).values():
        for op in item.values():
            if not isinstance(op, dict) or "operationId" not in op:
                continue
            oid = op["operationId"]
            targets = []
            if oid in models.OTHER:
                status, model = models.OTHER[oid]
                ref = _component(components, model)
                op["responses"].setdefault(status, {"description": "not ready"})
                targets = [(c, ref) for c in op["responses"] if c.startswith("2")]
                targets.append((status, ref))
            for code, ref in targets:
                entry = op["responses"][code]
                entry["content"] = {"application/json": {"schema": ref}}
            if oid in models.REQUESTS and "requestBody" in op:
                module, _, name = models.REQUESTS[oid].partition(":")
                model = getattr(importlib.import_module(module), name)
                sub = model.model_json_schema(ref_template="#/components/schemas/{model}")
                for dname, part in sub.pop("$defs", {}).items():
                    components.setdefault(dname, part)
                # the path names the id; the body may leave it out
                sub["required"] = [r for r in sub.get("required", []) if r != "id"]
                components[f"{name}Body"] = sub
                op["requestBody"]["content"] = {
                    "application/json": {"schema": {"$ref": f"#/components/schemas/{name}Body"}}}
    return schema


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` (``/openapi.json``) include the shared error answers."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version,
                                 description=app.description, routes=app.routes,
                                 tags=app.openapi_tags, servers=app.servers)
            app.openapi_schema = declare_bodies(declare_errors(schema))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
