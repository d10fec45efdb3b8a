"""The two SQL habits every table of the results database shares.

- :func:`immediate`: a write transaction that takes SQLite's write lock when it begins
  (``BEGIN IMMEDIATE``), commits when the block ends and rolls back on any exception —
  so a row and the events/outbox rows that go with it land together or not at all.
- :func:`newest_first`: one page of a listing, newest first, filtered on equal columns and
  paged by key (``before``: the smallest key of the previous page), as the REST listings
  of results and webhook deliveries page.

A leaf module (no station imports), so :mod:`station.store.durable` and
:mod:`station.store.results` both build on it.
"""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Iterable, Iterator
from typing import Any

__all__ = ["immediate", "newest_first"]


@contextlib.contextmanager
def immediate(db: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    """``BEGIN IMMEDIATE`` … ``COMMIT``; ``ROLLBACK`` when the block raises."""
    db.execute("BEGIN IMMEDIATE")
    try:
        yield db
        db.execute("COMMIT")
    except BaseException:
        if db.in_transaction:
            db.execute("ROLLBACK")
        raise


def newest_first(select: str, equal: Iterable[tuple[str, Any]], *, key: str,
                 before: int | None, limit: int,
                 ranges: Iterable[tuple[str, Any]] = ()) -> tuple[str, list[Any]]:
    """``select`` restricted to the ``(column, value)`` pairs of ``equal`` and the
    ``(condition with one ?, value)`` pairs of ``ranges`` whose value is not None and to
    ``key < before``, ordered by ``key`` descending, at most ``limit`` rows; returns the
    SQL and its arguments."""
    where: list[str] = []
    args: list[Any] = []
    for col, val in equal:
        if val is not None:
            where.append(f"{col}=?")
            args.append(val)
    for cond, val in ranges:
        if val is not None:
            where.append(cond)
            args.append(val)
    if before is not None:
        where.append(f"{key}<?")
        args.append(before)
    sql = select
    if where:
        sql += " WHERE " + " AND ".join(where)
    sql += f" ORDER BY {key} DESC LIMIT ?"
    args.append(limit)
    return sql, args
