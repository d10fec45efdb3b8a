"""One place that maps the station's exception tree to HTTP answers.

Body: ``{"error": {"code", "message", "device", "hint"}}`` — the same fields as
:meth:`drivers.errors.StationError.to_dict`, so a PLC programmer reads one shape.
"""

from __future__ import annotations

import json
import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from drivers.errors import DeviceError, StationError
from station.errors import QueueFullError, StateError

__all__ = ["BodyLimit", "FiniteJson", "install_error_handlers"]

log = logging.getLogger("station.api")


def _body(code: str, message: str, *, device=None, hint=None, detail=None) -> dict:
    err = {"code": code, "message": message, "device": device, "hint": hint}
    if detail is not None:
        err["detail"] = detail
    return {"error": err}


#: Error codes of the HTTP statuses Starlette and FastAPI answer by themselves.
HTTP_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
              405: "method_not_allowed", 406: "not_acceptable", 409: "conflict",
              413: "body_too_large", 415: "unsupported_media_type", 422: "invalid_request",
              429: "too_many_requests", 500: "internal_error", 503: "unavailable",
              507: "insufficient_storage"}

_HINTS = {404: "see /docs for the API's paths", 405: "see the Allow header",
          413: "send a smaller body (max_body_bytes in settings)"}


def _storage_full(request: Request) -> StationError | None:
    """The station's full-disk refusal while that condition holds (its StorageWatch)."""
    storage = getattr(getattr(request.app.state, "station", None), "storage", None)
    return None if storage is None else storage.refusal()


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(HTTPException)
    async def http_error(request: Request, exc: HTTPException) -> JSONResponse:
        # Starlette's own answers (unknown path, wrong method, unreadable body) get the
        # station's one error shape too, keeping their headers (Allow, ...).
        status = exc.status_code
        message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if status == 404 and message == "Not Found":
            message = f"no such path: {request.url.path}"
        headers = dict(exc.headers or {})
        if status == 405:
            message = f"method {request.method} not allowed on {request.url.path}"
            # Starlette lists the methods of the first route that matched the path only;
            # a path served by several routes (POST and DELETE) allows all of theirs.
            allowed = _allowed_methods(request)
            if allowed:
                headers["Allow"] = ", ".join(allowed)
        return JSONResponse(
            _body(HTTP_CODES.get(status, f"http_{status}"), message, device="api",
                  hint=_HINTS.get(status)),
            status_code=status, headers=headers)

    @app.exception_handler(StationError)
    async def station_error(request: Request, exc: StationError) -> JSONResponse:
        if isinstance(exc, StateError):
            # Refused because the disk is full: say so (507), not just the state (409).
            # The PLC and OPC UA keep their own answer (NOT_READY, BadInvalidState).
            full = _storage_full(request)
            if full is not None:
                exc = full
        status = getattr(exc, "status_code", None) or (503 if isinstance(exc, DeviceError)
                                                       else 500)
        headers = {}
        if isinstance(exc, QueueFullError) or getattr(exc, "retry_after_s", None) is not None:
            headers["Retry-After"] = str(getattr(exc, "retry_after_s", None))
        if status == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse(_body(exc.code, str(exc), device=exc.device, hint=exc.hint),
                            status_code=status, headers=headers)

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        # A bug: logged with its traceback by the server; the client gets the one shape.
        log.error("unhandled error on %s %s", request.method, request.url.path,
                  exc_info=(type(exc), exc, exc.__traceback__))
        return JSONResponse(_body("internal_error", f"internal error: {type(exc).__name__}",
                                  device="station", hint="see the station's log"),
                            status_code=500)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        parts = []
        for e in errors[:5]:
            loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body") or "body"
            parts.append(f"{loc}: {e.get('msg')}")
        detail = [{"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")}
                  for e in errors]
        return JSONResponse(
            _body("invalid_request", "invalid request: " + "; ".join(parts), detail=detail),
            status_code=422)


def _allowed_methods(request: Request) -> list[str]:
    from starlette.routing import Match

    def leaves(routes):
        for route in routes:
            inner = getattr(route, "original_router", None)  # FastAPI's included routers
            if inner is not None:
                yield from leaves(inner.routes)
            else:
                yield route

    methods: set[str] = set()
    probe = {**request.scope, "method": "__none__"}
    for route in leaves(request.app.router.routes):
        if getattr(route, "methods", None) and route.matches(probe)[0] is not Match.NONE:
            methods |= set(route.methods)
    return sorted(methods)


class BodyLimit:
    """ASGI middleware: answer 413 when a request body exceeds ``max_bytes``.

    Checks ``Content-Length`` first and counts streamed chunks too, so a chunked
    upload cannot get around the limit.
    """

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for name, value in scope.get("headers", ()):
            if name == b"content-length" and value.isdigit() and int(value) > self.max_bytes:
                return await self._reject(send, int(value))
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    # An HTTPException passes FastAPI's body reading unchanged (anything
                    # else becomes a 400) and reaches the handler above: 413.
                    raise _TooLarge(seen, self.max_bytes)
            return message

        try:
            await self.app(scope, limited, send)
        except _TooLarge as exc:
            await self._reject(send, exc.size)

    async def _reject(self, send, size: int) -> None:
        body = JSONResponse(_body(
            "body_too_large", f"request body of {size} bytes exceeds the limit of "
            f"{self.max_bytes} bytes", hint="send a smaller body (max_body_bytes in settings)",
        ), status_code=413).body
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


class _TooLarge(HTTPException):
    def __init__(self, size: int, limit: int) -> None:
        super().__init__(413, f"request body of more than {limit} bytes exceeds the limit of "
                         f"{limit} bytes (at least {size} bytes sent)")
        self.size = size


class FiniteJson:
    """ASGI middleware: a JSON body with ``NaN``, ``Infinity`` or ``-Infinity`` answers 422.

    Python's ``json`` (which FastAPI uses) accepts these non-standard constants, and a
    ``dict[str, Any]`` body (scene, recipe) would carry them on unchecked. Bodies are
    already bounded by :class:`BodyLimit` (placed outside this one), so buffering is cheap.
    """

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") in ("GET", "HEAD", "OPTIONS"):
            return await self.app(scope, receive, send)
        ctype = dict(scope.get("headers", ())).get(b"content-type", b"").lower()
        if b"json" not in ctype:
            return await self.app(scope, receive, send)
        messages, chunks = [], []
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        bad = _non_finite_constant(b"".join(chunks))
        if bad is not None:
            response = JSONResponse(_body(
                "invalid_request", f"invalid request: the JSON body contains {bad}, which is "
                "not a number JSON allows", device="api",
                hint="send finite numbers only (no NaN, Infinity)"), status_code=422)
            return await response(scope, receive, send)
        pending = list(messages)

        async def replay():
            if pending:
                return pending.pop(0)
            return await receive()

        await self.app(scope, replay, send)


def _non_finite_constant(raw: bytes) -> str | None:
    if not any(c in raw for c in (b"NaN", b"Infinity")):
        return None
    found: list[str] = []

    def constant(name: str) -> float:
        found.append(name)
        return 0.0

    try:
        json.loads(raw, parse_constant=constant)
    except (ValueError, UnicodeDecodeError):
        return None  # malformed JSON: FastAPI answers it as usual
    return found[0] if found else None
