"""Queries of the ``results`` and ``defects`` tables: one row per job, from submit to end.

A job is inserted ``Processing`` and closed exactly once (``Completed``, ``Aborted`` or
``Failed``) together with its ``ResultReady`` event and webhook deliveries, in one
transaction — also when the station finds it still ``Processing`` at start (it was in
flight at a crash: :func:`abort_in_flight`). :func:`public` is the result's JSON shape of
the REST API (``GET /api/v1/results/{id}``).

All helpers take an open :class:`sqlite3.Connection` and run inside the store's lock
(:class:`station.store.Store` calls them).
"""

from __future__ import annotations

import json
import sqlite3
import time
from typing import Any

from station.store import durable
from station.store.sql import immediate, newest_first

__all__ = ["RESULT_STATES", "abort_in_flight", "finish_job", "insert_job", "public"]

RESULT_STATES = ("Processing", "Completed", "Aborted", "Failed")

_RESTART_REASON = "station restarted while the job was in flight"


def insert_job(db: sqlite3.Connection, row: dict[str, Any]) -> None:
    seq = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM results").fetchone()[0]
    db.execute(
        "INSERT INTO results (job_id, seq, part_id, recipe_id, recipe_version, meas_id,"
        " result_state, created_at, idempotency_key, request_hash, submitted_by)"
        " VALUES (?, ?, ?, ?, ?, ?, 'Processing', ?, ?, ?, ?)",
        (row["job_id"], seq, row["part_id"], row["recipe_id"], row["recipe_version"],
         row.get("meas_id"), row["created_at"], row.get("idempotency_key"),
         row.get("request_hash"), row.get("submitted_by")),
    )


def finish_job(db: sqlite3.Connection, job_id: str, state: str, verdict: str | None,
               reason: str | None, content: dict[str, Any], *, event: Any,
               endpoints: tuple[str, ...]) -> bool:
    """Close a ``Processing`` job with its defects and ``event`` (queued for ``endpoints``)
    in one transaction; False (and nothing written) when it was closed already."""
    if state not in RESULT_STATES:
        raise ValueError(f"result state {state!r} not in {RESULT_STATES}")
    with immediate(db):
        cur = db.execute(
            "UPDATE results SET result_state=?, verdict=?, reason=?, content=?,"
            " finished_at=? WHERE job_id=? AND result_state='Processing'",
            (state, verdict, reason, json.dumps(content), time.time(), job_id),
        )
        if cur.rowcount == 0:
            return False  # the transaction commits nothing
        if event is not None:
            durable.insert_event(db, event.id, event.type, event.ts, event.data,
                                 endpoints, job_id=job_id)
        db.executemany(
            "INSERT OR REPLACE INTO defects VALUES (?, ?, ?, ?, ?, ?, ?)",
            [
                (job_id, i, d["center_mm"][0], d["center_mm"][1], d["area_mm2"],
                 d["grade_mm"], d["score"])
                for i, d in enumerate(content.get("defects", []))
            ],
        )
    return True


def abort_in_flight(db: sqlite3.Connection, endpoints: list[str]
                    ) -> tuple[list[str], list[dict[str, Any]]]:
    """Close every job still ``Processing`` (in flight at a crash or an unclean stop: it
    can never finish now) ``Aborted``, each with its one ``ResultReady`` queued for
    ``endpoints``, in one commit; returns their job ids and events (to publish at start)."""
    with immediate(db):
        rows = db.execute("SELECT job_id, part_id FROM results"
                          " WHERE result_state='Processing' ORDER BY seq").fetchall()
        events: list[dict[str, Any]] = []
        if rows:
            now = time.time()
            first, _ = durable.reserve_event_ids(db, len(rows))
            for i, r in enumerate(rows):
                data = {"job_id": r["job_id"], "part_id": r["part_id"],
                        "result_state": "Aborted", "verdict": None, "reason": _RESTART_REASON}
                db.execute(
                    "UPDATE results SET result_state='Aborted', finished_at=?, reason=?"
                    " WHERE job_id=?", (now, _RESTART_REASON, r["job_id"]))
                durable.insert_event(db, first + i, "ResultReady", now, data,
                                     endpoints, job_id=r["job_id"])
                events.append({"id": first + i, "type": "ResultReady", "ts": now,
                               "data": data})
    return [r["job_id"] for r in rows], events


def by_idempotency_key(db: sqlite3.Connection, key: str, *, window_s: float | None
                       ) -> dict[str, Any] | None:
    row = db.execute("SELECT job_id, request_hash, created_at FROM results"
                     " WHERE idempotency_key=?", (key,)).fetchone()
    if row is None:
        return None
    if window_s is not None and row["created_at"] < time.time() - window_s:
        db.execute("UPDATE results SET idempotency_key=NULL WHERE job_id=?", (row["job_id"],))
        return None
    return {"job_id": row["job_id"], "request_hash": row["request_hash"]}


def forget_idempotency_keys(db: sqlite3.Connection, before_ts: float) -> None:
    db.execute("UPDATE results SET idempotency_key=NULL WHERE idempotency_key IS NOT NULL"
               " AND created_at < ?", (before_ts,))


def get(db: sqlite3.Connection, job_id: str) -> dict[str, Any] | None:
    row = db.execute("SELECT * FROM results WHERE job_id=?", (job_id,)).fetchone()
    return public(row) if row else None


def listing(db: sqlite3.Connection, *, part_id: str | None, recipe_id: str | None,
            verdict: str | None, limit: int, before_seq: int | None) -> list[dict[str, Any]]:
    sql, args = newest_first(
        "SELECT * FROM results",
        (("part_id", part_id), ("recipe_id", recipe_id), ("verdict", verdict)),
        key="seq", before=before_seq, limit=limit)
    return [public(r) for r in db.execute(sql, args).fetchall()]


def acknowledge(db: sqlite3.Connection, job_id: str, who: str) -> None:
    """Record who acknowledged the result and its audit row in one transaction: a write
    that fails (a full disk) leaves neither, never an acknowledgement without its audit."""
    now = time.time()
    with immediate(db):
        db.execute("UPDATE results SET acknowledged_at=?, acknowledged_by=? WHERE job_id=?",
                   (now, who, job_id))
        db.execute("INSERT INTO audit (ts, who, action, target, old, new)"
                   " VALUES (?, ?, 'result.acknowledge', ?, NULL, NULL)", (now, who, job_id))


def counts(db: sqlite3.Connection) -> dict[tuple[str, str | None], int]:
    rows = db.execute(
        "SELECT result_state, verdict, COUNT(*) AS n FROM results GROUP BY 1, 2").fetchall()
    return {(r["result_state"], r["verdict"]): r["n"] for r in rows}


def delete_finished_before(db: sqlite3.Connection, before_ts: float) -> None:
    """Retention: forget results (their defects cascade) finished before ``before_ts``."""
    db.execute("DELETE FROM results WHERE finished_at IS NOT NULL AND finished_at < ?",
               (before_ts,))


def public(row: sqlite3.Row) -> dict[str, Any]:
    """A result row as the REST API shows it (no idempotency key, no request hash)."""
    d = dict(row)
    content = json.loads(d.pop("content")) if d.get("content") else None
    if content is None and d["result_state"] != "Processing":
        # Aborted at a restart: no content was ever written, the reason is in the row.
        content = {"verdict": d["verdict"], "reason": d["reason"], "defects": []}
    return {
        "job_id": d["job_id"],
        "seq": d["seq"],
        "part_id": d["part_id"],
        "meas_id": d["meas_id"],
        "recipe_id": d["recipe_id"],
        "recipe_version": d["recipe_version"],
        "result_state": d["result_state"],
        "created_at": d["created_at"],
        "finished_at": d["finished_at"],
        "acknowledged_at": d["acknowledged_at"],
        "acknowledged_by": d["acknowledged_by"],
        "content": content,
    }
