"""Free space on the volume of ``var/``: what a full disk looks like, and its error.

A write that fails for space (SQLite's ``SQLITE_FULL`` "database or disk is full", or an
``OSError`` with ``ENOSPC``/``EDQUOT``) is a :class:`StorageFullError`: HTTP 507 in the
station's error shape, with the free megabytes in its message ("storage full: N MB
free") and a ``Retry-After`` of the watch's period. :class:`station.store.Store` raises
it in place of the database's error and calls its ``on_full`` hook, which the runtime's
:class:`~station.runtime.storage.StorageWatch` turns into a station condition (state
Error, seen by the PLC and OPC UA) and clears once space is back.

A leaf module (no station imports beyond the error tree).
"""

from __future__ import annotations

import errno
import shutil
import sqlite3
from pathlib import Path

from drivers.errors import StationError

__all__ = ["CONDITION_CODE", "StorageFullError", "free_mb", "is_disk_full"]

#: The condition (and error) code of a full disk.
CONDITION_CODE = "storage_full"

_FULL_ERRNOS = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


class StorageFullError(StationError):
    """A write failed (or is refused) because the volume of ``var/`` is full."""

    status_code = 507
    default_code = CONDITION_CODE

    def __init__(self, free: float, *, retry_after_s: int = 5, text: str | None = None) -> None:
        self.free_mb, self.retry_after_s = free, retry_after_s
        super().__init__(text or f"storage full: {free:.0f} MB free", device="store",
                         hint="free space on the volume of var/ (old artifacts, logs); the "
                              "station recovers by itself when space is back")

    @classmethod
    def from_condition(cls, text: str) -> StorageFullError:
        """The refusal of an action while the ``storage_full`` condition holds."""
        return cls(0.0, text=text)


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is a write refused for lack of space."""
    if isinstance(exc, sqlite3.OperationalError):
        if getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL:
            return True
        return "database or disk is full" in str(exc)
    return isinstance(exc, OSError) and exc.errno in _FULL_ERRNOS


def free_mb(path: Path | str) -> float:
    """Free space in MiB (2²⁰ bytes) on the volume that holds ``path``."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free / (1 << 20)
