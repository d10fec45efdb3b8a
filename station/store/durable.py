"""Durable events and the webhook outbox, in the results database (SQLite WAL).

Three tables beside the results (created by :class:`station.store.Store`):

``meta``
    ``event_id_hwm``: the highest event id ever handed out or reserved. Event ids are
    reserved in blocks, so ids stay monotonic across restarts and kill -9 (a crash
    leaves a gap, never a repeat).
``events``
    Durable events (every ``ResultReady``, and any type a webhook subscribes to) with
    their id, type, time and data. A partial unique index allows one ``ResultReady``
    per job: the result row's final state, its event and its outbox rows commit in one
    transaction, so a job that ends has exactly one ``ResultReady`` — after a crash too
    (jobs found ``Processing`` at start are closed ``Aborted`` together with theirs).
``webhook_outbox``
    One row per (endpoint, event): ``pending`` → ``delivered``, or ``dead`` (the
    dead-letter state) after the last attempt or a final 4xx. Rows are delivered in id
    order per endpoint (each endpoint has its own sender task), so one failing endpoint
    never blocks another; pending rows survive a crash and are resumed at start.

All helpers take an open :class:`sqlite3.Connection` and run inside the store's lock.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterable, Sequence
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from station.store.sql import newest_first

__all__ = [
    "DURABLE_SCHEMA",
    "OUTBOX_STATES",
    "insert_event",
    "reserve_event_ids",
]

OUTBOX_STATES = ("pending", "delivered", "dead")

DURABLE_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY, type TEXT NOT NULL, ts REAL NOT NULL, data TEXT NOT NULL,
    job_id TEXT
);
CREATE UNIQUE INDEX IF NOT EXISTS events_one_result ON events(job_id)
    WHERE type = 'ResultReady';
CREATE TABLE IF NOT EXISTS webhook_outbox (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    endpoint TEXT NOT NULL,
    event_id INTEGER NOT NULL REFERENCES events(id) ON DELETE CASCADE,
    state TEXT NOT NULL DEFAULT 'pending',
    attempts INTEGER NOT NULL DEFAULT 0,
    next_attempt_at REAL NOT NULL,
    last_error TEXT,
    created_at REAL NOT NULL,
    finished_at REAL,
    UNIQUE (endpoint, event_id)
);
CREATE INDEX IF NOT EXISTS outbox_head ON webhook_outbox(endpoint, state, id);
CREATE INDEX IF NOT EXISTS outbox_event ON webhook_outbox(event_id);
"""


def reserve_event_ids(db: sqlite3.Connection, count: int) -> tuple[int, int]:
    """Reserve ``count`` event ids; returns ``(first, last)``. Call inside a transaction
    or alone (a single UPDATE commits by itself in autocommit mode)."""
    row = db.execute("SELECT value FROM meta WHERE key='event_id_hwm'").fetchone()
    if row is None:
        # A database from before durable events: start above anything persisted.
        top = db.execute("SELECT COALESCE(MAX(id), 0) FROM events").fetchone()[0]
        db.execute("INSERT INTO meta VALUES ('event_id_hwm', ?)", (top,))
        hwm = int(top)
    else:
        hwm = int(row[0])
    db.execute("UPDATE meta SET value=? WHERE key='event_id_hwm'", (hwm + count,))
    return hwm + 1, hwm + count


def insert_event(db: sqlite3.Connection, event_id: int, type_: str, ts: float,
                 data: dict[str, Any], endpoints: Iterable[str], *,
                 job_id: str | None = None) -> None:
    """Persist one event and queue it for each of ``endpoints`` (inside a transaction)."""
    db.execute("INSERT INTO events (id, type, ts, data, job_id) VALUES (?,?,?,?,?)",
               (event_id, type_, ts, json.dumps(data), job_id))
    now = time.time()
    db.executemany(
        "INSERT OR IGNORE INTO webhook_outbox (endpoint, event_id, next_attempt_at, created_at)"
        " VALUES (?,?,?,?)", [(e, event_id, now, now) for e in endpoints])


def events_after(db: sqlite3.Connection, after: int, limit: int) -> list[dict[str, Any]]:
    rows = db.execute("SELECT id, type, ts, data FROM events WHERE id > ? ORDER BY id LIMIT ?",
                      (after, limit)).fetchall()
    return [{"id": r[0], "type": r[1], "ts": r[2], "data": json.loads(r[3])} for r in rows]


def latest_events(db: sqlite3.Connection, limit: int) -> list[dict[str, Any]]:
    rows = db.execute("SELECT id, type, ts, data FROM events ORDER BY id DESC LIMIT ?",
                      (limit,)).fetchall()
    return [{"id": r[0], "type": r[1], "ts": r[2], "data": json.loads(r[3])}
            for r in reversed(rows)]


def outbox_head(db: sqlite3.Connection, endpoint: str) -> dict[str, Any] | None:
    """The oldest pending delivery of ``endpoint`` with its event, or None."""
    r = db.execute(
        "SELECT o.id, o.attempts, o.next_attempt_at, e.id, e.type, e.ts, e.data"
        " FROM webhook_outbox o JOIN events e ON e.id = o.event_id"
        " WHERE o.endpoint=? AND o.state='pending' ORDER BY o.id LIMIT 1", (endpoint,)
    ).fetchone()
    if r is None:
        return None
    return {"id": r[0], "attempts": r[1], "next_attempt_at": r[2], "event_id": r[3],
            "type": r[4], "ts": r[5], "data": json.loads(r[6])}


def outbox_record(db: sqlite3.Connection, row_id: int, *, state: str, attempts: int,
                  next_attempt_at: float, error: str | None) -> None:
    if state not in OUTBOX_STATES:
        raise ValueError(f"outbox state {state!r} not in {OUTBOX_STATES}")
    db.execute(
        "UPDATE webhook_outbox SET state=?, attempts=?, next_attempt_at=?, last_error=?,"
        " finished_at=? WHERE id=?",
        (state, attempts, next_attempt_at, error,
         None if state == "pending" else time.time(), row_id))


def outbox_count(db: sqlite3.Connection, endpoint: str | None = None,
                 state: str = "pending") -> int:
    sql, args = "SELECT COUNT(*) FROM webhook_outbox WHERE state=?", [state]
    if endpoint is not None:
        sql += " AND endpoint=?"
        args.append(endpoint)
    return int(db.execute(sql, args).fetchone()[0])


def outbox_list(db: sqlite3.Connection, *, state: str | None, endpoint: str | None,
                limit: int, before: int | None) -> list[dict[str, Any]]:
    sql, args = newest_first(
        "SELECT o.id, o.endpoint, o.event_id, o.state, o.attempts, o.next_attempt_at,"
        " o.last_error, o.created_at, o.finished_at, e.type, e.data"
        " FROM webhook_outbox o JOIN events e ON e.id = o.event_id",
        (("o.state", state), ("o.endpoint", endpoint)), key="o.id", before=before,
        limit=limit)
    out = []
    for r in db.execute(sql, args).fetchall():
        data = json.loads(r[10])
        out.append({"id": r[0], "endpoint": r[1], "event_id": r[2], "state": r[3],
                    "attempts": r[4], "next_attempt_at": r[5], "last_error": r[6],
                    "created_at": r[7], "finished_at": r[8], "event_type": r[9],
                    "job_id": data.get("job_id")})
    return out


def outbox_summary(db: sqlite3.Connection) -> dict[str, dict[str, int]]:
    rows = db.execute("SELECT endpoint, state, COUNT(*) FROM webhook_outbox GROUP BY 1, 2")
    out: dict[str, dict[str, int]] = {}
    for endpoint, state, n in rows.fetchall():
        out.setdefault(endpoint, dict.fromkeys(OUTBOX_STATES, 0))[state] = n
    return out


def outbox_retry(db: sqlite3.Connection, row_id: int) -> bool:
    """Put a dead delivery back to pending (a fresh round of attempts); False if not dead."""
    cur = db.execute(
        "UPDATE webhook_outbox SET state='pending', attempts=0, next_attempt_at=?,"
        " finished_at=NULL WHERE id=? AND state='dead'", (time.time(), row_id))
    return cur.rowcount == 1


def prune(db: sqlite3.Connection, *, before_ts: float) -> None:
    """Forget delivered/dead deliveries and events older than ``before_ts`` (pending
    deliveries and their events are kept whatever their age)."""
    db.execute("DELETE FROM webhook_outbox WHERE state!='pending' AND created_at < ?",
               (before_ts,))
    db.execute("DELETE FROM events WHERE ts < ? AND id NOT IN"
               " (SELECT event_id FROM webhook_outbox)", (before_ts,))


def endpoint_keys(urls: Sequence[str]) -> list[str]:
    """Stable outbox keys for the configured webhook URLs (a URL given twice gets ``#2``)."""
    seen: dict[str, int] = {}
    keys = []
    for u in urls:
        seen[u] = seen.get(u, 0) + 1
        keys.append(u if seen[u] == 1 else f"{u}#{seen[u]}")
    return keys


def public_url(url: str) -> str:
    """An endpoint as shown below admin and in ``/metrics``: without credentials or query
    (they may hold keys)."""
    p = urlsplit(url)
    netloc = (p.hostname or "") + (f":{p.port}" if p.port else "")
    return urlunsplit((p.scheme, netloc, p.path, "", p.fragment))
