"""One place that maps the station's exception tree to HTTP answers.

Body: ``{"error": {"code", "message", "device", "hint"}}`` — the same fields as
:meth:`drivers.errors.StationError.to_dict`, so a PLC programmer reads one shape.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from drivers.errors import DeviceError, StationError
from station.errors import QueueFullError

__all__ = ["BodyLimit", "install_error_handlers"]


def _body(code: str, message: str, *, device=None, hint=None, detail=None) -> dict:
    err = {"code": code, "message": message, "device": device, "hint": hint}
    if detail is not None:
        err["detail"] = detail
    return {"error": err}


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StationError)
    async def station_error(request: Request, exc: StationError) -> JSONResponse:
        status = getattr(exc, "status_code", None) or (503 if isinstance(exc, DeviceError)
                                                       else 500)
        headers = {}
        if isinstance(exc, QueueFullError) or getattr(exc, "retry_after_s", None) is not None:
            headers["Retry-After"] = str(getattr(exc, "retry_after_s", None))
        if status == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse(_body(exc.code, str(exc), device=exc.device, hint=exc.hint),
                            status_code=status, headers=headers)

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
                    raise _TooLarge(seen)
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


class _TooLarge(Exception):
    def __init__(self, size: int) -> None:
        self.size = size
