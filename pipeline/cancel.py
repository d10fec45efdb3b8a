"""Cooperative cancellation of blocking work (renders, processing) running in threads.

A thread cannot be stopped from outside, and ``asyncio.wait_for`` around
``asyncio.to_thread`` only stops *waiting* for it: the thread renders on,
holding its memory and a core. Long loops therefore call :func:`check` between
blocks of work; it raises :class:`Cancelled` once the caller's token is set.

The token travels in a :mod:`contextvars` variable: ``asyncio.to_thread`` runs
its function in a copy of the caller's context, so a token bound with
:func:`bound` around an ``await`` reaches every thread that await starts,
without passing it through each signature. Outside a :func:`bound` block
:func:`check` costs one lookup and never raises.

Example
-------
>>> import threading
>>> token = threading.Event()
>>> with bound(token):
...     check()          # not set: returns
...     token.set()
...     try:
...         check()
...     except Cancelled as exc:
...         print(exc)
work cancelled
"""

from __future__ import annotations

import contextlib
import contextvars
import threading
from collections.abc import Iterator

__all__ = ["Cancelled", "bound", "check", "current"]

_TOKEN: contextvars.ContextVar[threading.Event | None] = contextvars.ContextVar(
    "pipeline_cancel_token", default=None)


class Cancelled(RuntimeError):
    """The work's token was set (a timed-out, halted or stopping job): stop now."""


def current() -> threading.Event | None:
    """The token bound in this context, or ``None``."""
    return _TOKEN.get()


def check(what: str = "work") -> None:
    """Raise :class:`Cancelled` when this context's token is set.

    Parameters
    ----------
    what : str
        Names the interrupted work in the message.
    """
    token = _TOKEN.get()
    if token is not None and token.is_set():
        raise Cancelled(f"{what} cancelled")


@contextlib.contextmanager
def bound(token: threading.Event) -> Iterator[threading.Event]:
    """Bind ``token`` for the block (and the threads ``asyncio.to_thread`` starts in it)."""
    reset = _TOKEN.set(token)
    try:
        yield token
    finally:
        _TOKEN.reset(reset)
