"""The station's own errors, under the one tree of :mod:`drivers.errors`.

Each carries the HTTP status the API answers with, so one exception handler
maps the whole tree (``station.api.errors``) and routes never build error
bodies by hand.
"""

from __future__ import annotations

from drivers.errors import StationError

__all__ = [
    "ConflictError",
    "IdempotencyError",
    "InvalidRequestError",
    "NotFoundError",
    "QueueFullError",
    "RetryLaterError",
    "StateError",
    "TeachError",
]


class StationRequestError(StationError):
    status_code = 400


class StateError(StationRequestError):
    """The action is not allowed in the current state (OPC 40100: method not executable)."""

    status_code = 409
    default_code = "wrong_state"

    def __init__(self, action: str, state: str, allowed: list[str] | None = None) -> None:
        self.action, self.state = action, state
        hint = f"allowed in: {', '.join(allowed)}" if allowed else None
        super().__init__(f"cannot {action} in state {state}", device="station", hint=hint)


class ConflictError(StationRequestError):
    status_code = 409
    default_code = "conflict"


class NotFoundError(StationRequestError):
    status_code = 404
    default_code = "not_found"


class InvalidRequestError(StationRequestError):
    status_code = 422
    default_code = "invalid_request"


class IdempotencyError(InvalidRequestError):
    default_code = "idempotency_key_reused"


class RetryLaterError(StationError):
    """A refusal for now: the client may retry after ``retry_after_s`` seconds (the API's
    ``Retry-After`` header); ``then`` ends the hint (what to retry with)."""

    def __init__(self, message: str, retry_after_s: int, *, device: str, then: str = "") -> None:
        self.retry_after_s = retry_after_s
        super().__init__(message, device=device, hint=f"retry after {retry_after_s} s{then}")


class QueueFullError(StationRequestError, RetryLaterError):
    status_code = 503
    default_code = "queue_full"

    def __init__(self, size: int, retry_after_s: int) -> None:
        super().__init__(f"job queue is full ({size} jobs waiting)", retry_after_s,
                         device="station")


class TeachError(StationError):
    default_code = "teach_failed"
