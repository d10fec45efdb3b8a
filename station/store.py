"""The results store: SQLite in WAL mode plus artifact files, under ``var/``.

Tables: ``results`` (one row per job: ResultState, verdict, content, timings),
``defects`` (one row per defect, for queries), ``conditions`` (device faults,
raised and cleared), ``audit`` (who changed what: old and new value),
``recipe_versions`` (every recipe version ever used), ``tokens`` (SHA-256 of API
tokens with roles, ids, expiry and revocation: :mod:`station.tokens`), and the durable
events with the webhook outbox (``meta``, ``events``, ``webhook_outbox``:
:mod:`station.durable`).

Durability: every write commits before it returns (``synchronous=FULL`` in WAL
mode), and the API answers only after the write returned, so a result a client
was told about survives a crash. Rows still ``Processing`` when the station
starts belong to jobs that were in flight at a crash; :meth:`Store.open` marks
them ``Aborted``, each with its one ``ResultReady`` event and webhook deliveries in the
same commit (as :meth:`Store.finish_job` does for every other end of a job).

Design choice: one connection guarded by a lock and driven from worker threads
(``asyncio.to_thread``) — SQLite serialises writers anyway, and a single
writer keeps the daemon's latency predictable.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import shutil
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from station import durable, tokens
from station.durable import DURABLE_SCHEMA

__all__ = ["RESULT_STATES", "Store"]

RESULT_STATES = ("Processing", "Completed", "Aborted", "Failed")
T = TypeVar("T")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS results (
    job_id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    part_id TEXT NOT NULL,
    recipe_id TEXT NOT NULL,
    recipe_version INTEGER NOT NULL,
    meas_id TEXT,
    result_state TEXT NOT NULL,
    verdict TEXT,
    reason TEXT,
    content TEXT,
    created_at REAL NOT NULL,
    finished_at REAL,
    idempotency_key TEXT UNIQUE,
    request_hash TEXT,
    submitted_by TEXT,
    acknowledged_at REAL,
    acknowledged_by TEXT
);
CREATE INDEX IF NOT EXISTS results_part ON results(part_id);
CREATE INDEX IF NOT EXISTS results_seq ON results(seq);
CREATE TABLE IF NOT EXISTS defects (
    job_id TEXT NOT NULL REFERENCES results(job_id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    x_mm REAL, y_mm REAL, area_mm2 REAL, grade_mm REAL, score REAL,
    PRIMARY KEY (job_id, idx)
);
CREATE TABLE IF NOT EXISTS conditions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    code TEXT NOT NULL, text TEXT NOT NULL, device TEXT,
    raised_at REAL NOT NULL, cleared_at REAL, job_id TEXT
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    ts REAL NOT NULL, who TEXT NOT NULL, action TEXT NOT NULL, target TEXT,
    old TEXT, new TEXT
);
CREATE TABLE IF NOT EXISTS recipe_versions (
    recipe_id TEXT NOT NULL, version INTEGER NOT NULL, body TEXT NOT NULL,
    created_at REAL NOT NULL, created_by TEXT NOT NULL,
    PRIMARY KEY (recipe_id, version)
);
CREATE TABLE IF NOT EXISTS tokens (
    token_hash TEXT PRIMARY KEY, role TEXT NOT NULL, label TEXT,
    created_at REAL NOT NULL, created_by TEXT
);
""" + DURABLE_SCHEMA


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class Store:
    """Results, defects, conditions, audit and recipe versions in ``var_dir/station.db``."""

    def __init__(self, var_dir: Path) -> None:
        self.var_dir = Path(var_dir)
        self.artifacts_dir = self.var_dir / "artifacts"
        self.taught_dir = self.var_dir / "taught"
        self._db: sqlite3.Connection | None = None
        self._lock = threading.Lock()
        self.aborted_at_open: list[str] = []
        #: Outbox keys of the webhooks that receive ``ResultReady`` (set before :meth:`open`,
        #: so the jobs aborted there are queued for them too).
        self.result_endpoints: list[str] = []
        #: The ``ResultReady`` events of :attr:`aborted_at_open` (to publish at start).
        self.aborted_events: list[dict[str, Any]] = []

    # --- lifecycle ------------------------------------------------------------------------
    def open(self) -> Store:
        self.var_dir.mkdir(parents=True, exist_ok=True)
        self.artifacts_dir.mkdir(exist_ok=True)
        self.taught_dir.mkdir(exist_ok=True)
        db = sqlite3.connect(self.var_dir / "station.db", check_same_thread=False,
                             isolation_level=None)
        db.row_factory = sqlite3.Row
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=FULL")
        db.execute("PRAGMA foreign_keys=ON")
        db.executescript(_SCHEMA)
        tokens.migrate(db)
        self._db = db
        # Jobs in flight at a crash (or an unclean stop) can never finish now: close them
        # Aborted, each with its one ResultReady (and webhook deliveries), in one commit.
        reason = "station restarted while the job was in flight"
        db.execute("BEGIN IMMEDIATE")
        try:
            rows = db.execute("SELECT job_id, part_id FROM results"
                              " WHERE result_state='Processing' ORDER BY seq").fetchall()
            self.aborted_at_open = [r["job_id"] for r in rows]
            self.aborted_events = []
            if rows:
                now = time.time()
                first, _ = durable.reserve_event_ids(db, len(rows))
                for i, r in enumerate(rows):
                    data = {"job_id": r["job_id"], "part_id": r["part_id"],
                            "result_state": "Aborted", "verdict": None, "reason": reason}
                    db.execute(
                        "UPDATE results SET result_state='Aborted', finished_at=?, reason=?"
                        " WHERE job_id=?", (now, reason, r["job_id"]))
                    durable.insert_event(db, first + i, "ResultReady", now, data,
                                         self.result_endpoints, job_id=r["job_id"])
                    self.aborted_events.append({"id": first + i, "type": "ResultReady",
                                                "ts": now, "data": data})
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise
        return self

    @property
    def is_open(self) -> bool:
        return self._db is not None

    def close(self) -> None:
        if self._db is not None:
            with self._lock:
                self._db.close()
            self._db = None

    def _run(self, fn: Callable[[sqlite3.Connection], T]) -> T:
        if self._db is None:
            raise RuntimeError("store is not open")
        with self._lock:
            return fn(self._db)

    async def run(self, fn: Callable[[sqlite3.Connection], T]) -> T:
        """Run ``fn(connection)`` in a worker thread under the store lock."""
        return await asyncio.to_thread(self._run, fn)

    # --- results --------------------------------------------------------------------------
    def insert_job(self, row: dict[str, Any]) -> None:
        def fn(db: sqlite3.Connection) -> None:
            seq = db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM results").fetchone()[0]
            db.execute(
                "INSERT INTO results (job_id, seq, part_id, recipe_id, recipe_version, meas_id,"
                " result_state, created_at, idempotency_key, request_hash, submitted_by)"
                " VALUES (?, ?, ?, ?, ?, ?, 'Processing', ?, ?, ?, ?)",
                (row["job_id"], seq, row["part_id"], row["recipe_id"], row["recipe_version"],
                 row.get("meas_id"), row["created_at"], row.get("idempotency_key"),
                 row.get("request_hash"), row.get("submitted_by")),
            )

        self._run(fn)

    def finish_job(
        self, job_id: str, state: str, verdict: str | None, reason: str | None,
        content: dict[str, Any], *, event: Any = None, endpoints: tuple[str, ...] = (),
    ) -> bool:
        """Close a ``Processing`` job; False (and nothing written) when it was closed already.

        ``event`` (an :class:`station.events.Event`, its ``ResultReady``) is persisted and
        queued for ``endpoints`` in the same transaction as the final state.
        """
        if state not in RESULT_STATES:
            raise ValueError(f"result state {state!r} not in {RESULT_STATES}")

        def fn(db: sqlite3.Connection) -> bool:
            db.execute("BEGIN IMMEDIATE")
            try:
                cur = db.execute(
                    "UPDATE results SET result_state=?, verdict=?, reason=?, content=?,"
                    " finished_at=? WHERE job_id=? AND result_state='Processing'",
                    (state, verdict, reason, json.dumps(content), time.time(), job_id),
                )
                if cur.rowcount == 0:
                    db.execute("ROLLBACK")
                    return False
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
                db.execute("COMMIT")
            except BaseException:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise
            return True

        return self._run(fn)

    def by_idempotency_key(self, key: str, *, window_s: float | None = None
                           ) -> dict[str, Any] | None:
        """The job a key was used for, within ``window_s`` of its creation (None: forever).
        A key found older than the window is forgotten here, so it can be used again."""
        row = self._run(lambda db: db.execute(
            "SELECT job_id, request_hash, created_at FROM results WHERE idempotency_key=?",
            (key,)).fetchone())
        if row is None:
            return None
        if window_s is not None and row["created_at"] < time.time() - window_s:
            self._run(lambda db: db.execute(
                "UPDATE results SET idempotency_key=NULL WHERE job_id=?", (row["job_id"],)))
            return None
        return {"job_id": row["job_id"], "request_hash": row["request_hash"]}

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        row = self._run(lambda db: db.execute(
            "SELECT * FROM results WHERE job_id=?", (job_id,)).fetchone())
        return _public(row) if row else None

    def list_results(
        self, *, part_id: str | None = None, recipe_id: str | None = None,
        verdict: str | None = None, limit: int = 50, before_seq: int | None = None,
    ) -> list[dict[str, Any]]:
        where: list[str] = []
        args: list[Any] = []
        for col, val in (("part_id", part_id), ("recipe_id", recipe_id), ("verdict", verdict)):
            if val is not None:
                where.append(f"{col}=?")
                args.append(val)
        if before_seq is not None:
            where.append("seq<?")
            args.append(before_seq)
        sql = "SELECT * FROM results"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY seq DESC LIMIT ?"
        args.append(limit)
        rows = self._run(lambda db: db.execute(sql, args).fetchall())
        return [_public(r) for r in rows]

    def acknowledge(self, job_id: str, who: str) -> None:
        self._run(lambda db: db.execute(
            "UPDATE results SET acknowledged_at=?, acknowledged_by=? WHERE job_id=?",
            (time.time(), who, job_id)))

    def counts(self) -> dict[tuple[str, str | None], int]:
        rows = self._run(lambda db: db.execute(
            "SELECT result_state, verdict, COUNT(*) AS n FROM results GROUP BY 1, 2").fetchall())
        return {(r["result_state"], r["verdict"]): r["n"] for r in rows}

    # --- conditions, audit, recipes, tokens ---------------------------------------------
    def raise_condition(self, code: str, text: str, device: str | None,
                        job_id: str | None = None) -> None:
        self._run(lambda db: db.execute(
            "INSERT INTO conditions (code, text, device, raised_at, job_id) VALUES (?,?,?,?,?)",
            (code, text, device, time.time(), job_id)))

    def clear_conditions(self, device: str | None = None) -> None:
        if device is None:
            self._run(lambda db: db.execute(
                "UPDATE conditions SET cleared_at=? WHERE cleared_at IS NULL", (time.time(),)))
        else:
            self._run(lambda db: db.execute(
                "UPDATE conditions SET cleared_at=? WHERE cleared_at IS NULL AND device=?",
                (time.time(), device)))

    def list_conditions(self, *, active_only: bool = False, limit: int = 100) -> list[dict]:
        sql = "SELECT * FROM conditions"
        if active_only:
            sql += " WHERE cleared_at IS NULL"
        sql += " ORDER BY id DESC LIMIT ?"
        return [dict(r) for r in self._run(lambda db: db.execute(sql, (limit,)).fetchall())]

    def audit(self, who: str, action: str, target: str | None, old: Any, new: Any) -> None:
        self._run(lambda db: db.execute(
            "INSERT INTO audit (ts, who, action, target, old, new) VALUES (?,?,?,?,?,?)",
            (time.time(), who, action, target,
             None if old is None else json.dumps(old, default=str),
             None if new is None else json.dumps(new, default=str))))

    def list_audit(self, *, limit: int = 100, target: str | None = None) -> list[dict]:
        sql = "SELECT * FROM audit"
        args: list[Any] = []
        if target is not None:
            sql += " WHERE target=?"
            args.append(target)
        sql += " ORDER BY id DESC LIMIT ?"
        args.append(limit)
        out = []
        for r in self._run(lambda db: db.execute(sql, args).fetchall()):
            d = dict(r)
            d["old"] = json.loads(d["old"]) if d["old"] else None
            d["new"] = json.loads(d["new"]) if d["new"] else None
            out.append(d)
        return out

    def save_recipe_version(self, recipe_id: str, version: int, body: dict, who: str) -> None:
        self._run(lambda db: db.execute(
            "INSERT OR IGNORE INTO recipe_versions VALUES (?,?,?,?,?)",
            (recipe_id, version, json.dumps(body), time.time(), who)))

    def recipe_versions(self, recipe_id: str) -> list[dict[str, Any]]:
        rows = self._run(lambda db: db.execute(
            "SELECT * FROM recipe_versions WHERE recipe_id=? ORDER BY version", (recipe_id,)
        ).fetchall())
        return [{**dict(r), "body": json.loads(r["body"])} for r in rows]

    def latest_recipes(self) -> dict[str, dict[str, Any]]:
        rows = self._run(lambda db: db.execute(
            "SELECT r.* FROM recipe_versions r JOIN (SELECT recipe_id, MAX(version) AS v"
            " FROM recipe_versions GROUP BY recipe_id) m"
            " ON r.recipe_id=m.recipe_id AND r.version=m.v").fetchall())
        return {r["recipe_id"]: json.loads(r["body"]) for r in rows}

    def add_token(self, token: str, role: str, label: str | None, who: str | None, *,
                  expires_at: float | None = None) -> dict[str, Any]:
        """Store ``token`` hashed; returns its public record (with ``id``, never the hash)."""
        return self._run(lambda db: tokens.add(db, token, role, label, who, expires_at))

    def token_role(self, token: str) -> str | None:
        found = self.token_lookup(token)
        return found[1] if found else None

    def token_lookup(self, token: str) -> tuple[str, str] | None:
        """``(id, role)`` of a live (not expired, not revoked) token, else None."""
        return self._run(lambda db: tokens.lookup(db, token, time.time()))

    def list_tokens(self, *, include_revoked: bool = False) -> list[dict[str, Any]]:
        return self._run(lambda db: tokens.listing(db, include_revoked=include_revoked))

    def revoke_token(self, token_id: str, who: str) -> dict[str, Any] | None:
        return self._run(lambda db: tokens.revoke(db, token_id, who))

    # --- durable events and the webhook outbox (station.durable) ---------------------------
    def reserve_event_ids(self, count: int) -> tuple[int, int]:
        return self._run(lambda db: durable.reserve_event_ids(db, count))

    def persist_event(self, event: Any, endpoints: tuple[str, ...]) -> None:
        def fn(db: sqlite3.Connection) -> None:
            db.execute("BEGIN IMMEDIATE")
            try:
                durable.insert_event(db, event.id, event.type, event.ts, event.data, endpoints,
                                     job_id=event.data.get("job_id"))
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise

        self._run(fn)

    def events_after(self, after: int, limit: int = 1000) -> list[dict[str, Any]]:
        return self._run(lambda db: durable.events_after(db, after, limit))

    def latest_events(self, limit: int) -> list[dict[str, Any]]:
        return self._run(lambda db: durable.latest_events(db, limit))

    def outbox_head(self, endpoint: str) -> dict[str, Any] | None:
        return self._run(lambda db: durable.outbox_head(db, endpoint))

    def outbox_record(self, row_id: int, *, state: str, attempts: int, next_attempt_at: float,
                      error: str | None) -> None:
        self._run(lambda db: durable.outbox_record(db, row_id, state=state, attempts=attempts,
                                                   next_attempt_at=next_attempt_at,
                                                   error=error))

    def outbox_count(self, endpoint: str | None = None, state: str = "pending") -> int:
        return self._run(lambda db: durable.outbox_count(db, endpoint, state))

    def outbox_list(self, *, state: str | None = None, endpoint: str | None = None,
                    limit: int = 100, before: int | None = None) -> list[dict[str, Any]]:
        return self._run(lambda db: durable.outbox_list(db, state=state, endpoint=endpoint,
                                                        limit=limit, before=before))

    def outbox_summary(self) -> dict[str, dict[str, int]]:
        return self._run(durable.outbox_summary)

    def outbox_retry(self, row_id: int) -> bool:
        return self._run(lambda db: durable.outbox_retry(db, row_id))

    # --- artifacts and retention ------------------------------------------------------------
    def artifact_dir(self, job_id: str) -> Path:
        return self.artifacts_dir / job_id

    def apply_retention(self, *, keep_results_days: float, keep_artifacts_days: float,
                        keep_events_days: float = 7.0,
                        idempotency_window_s: float | None = None) -> int:
        """Delete artifacts and results past their retention; returns the artifact dirs removed."""
        now = time.time()
        cutoff_art = now - keep_artifacts_days * 86400
        removed = 0
        for d in self.artifacts_dir.iterdir() if self.artifacts_dir.is_dir() else []:
            if d.is_dir() and d.stat().st_mtime < cutoff_art:
                shutil.rmtree(d, ignore_errors=True)
                removed += 1
        cutoff_res = now - keep_results_days * 86400
        self._run(lambda db: db.execute(
            "DELETE FROM results WHERE finished_at IS NOT NULL AND finished_at < ?",
            (cutoff_res,)))
        self._run(lambda db: durable.prune(db, before_ts=now - keep_events_days * 86400))
        if idempotency_window_s is not None:
            self.forget_idempotency_keys(now - idempotency_window_s)
        return removed

    def forget_idempotency_keys(self, before_ts: float) -> None:
        """Idempotency keys of jobs created before ``before_ts`` are forgotten (the key may
        then be used again, for a new job)."""
        self._run(lambda db: db.execute(
            "UPDATE results SET idempotency_key=NULL WHERE idempotency_key IS NOT NULL"
            " AND created_at < ?", (before_ts,)))


def _public(row: sqlite3.Row) -> dict[str, Any]:
    d = dict(row)
    content = json.loads(d.pop("content")) if d.get("content") else None
    if content is None and d["result_state"] != "Processing":
        # Aborted at a restart: no content was ever written, the reason is in the row.
        content = {"verdict": d["verdict"], "reason": d["reason"], "defects": []}
    d.pop("request_hash", None)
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
