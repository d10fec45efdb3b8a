"""The results store: SQLite in WAL mode plus artifact files, under ``var/``.

:class:`Store` is the one door to the database: the tables and their migrations are in
:mod:`station.store.schema`, the results' queries in :mod:`station.store.results`, the
tokens' in :mod:`station.tokens`, the durable events' and the webhook outbox's in
:mod:`station.store.durable`; conditions, audit and recipe versions (a statement each) and the
retention of results, events and artifact folders are here.

Durability: every write commits before it returns (``synchronous=FULL`` in WAL
mode), and the API answers only after the write returned, so a result a client
was told about survives a crash. Rows still ``Processing`` when the station
starts belong to jobs that were in flight at a crash; :meth:`Store.open` marks
them ``Aborted``, each with its one ``ResultReady`` event and webhook deliveries in the
same commit (as :meth:`Store.finish_job` does for every other end of a job).

A write that fails for space raises :class:`~station.store.space.StorageFullError` (507,
"storage full: N MB free") and calls :attr:`Store.on_full`; its transaction rolled back.

Design choice: one connection guarded by a lock and driven from worker threads
(``asyncio.to_thread``) — SQLite serialises writers anyway, and a single
writer keeps the daemon's latency predictable.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from station import tokens
from station.store import durable, space
from station.store import results as store_results
from station.store.results import RESULT_STATES
from station.store.schema import connect
from station.store.sql import immediate

__all__ = ["RESULT_STATES", "Store"]

T = TypeVar("T")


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
        #: Called with the free MiB when a write fails for space (from any thread), before
        #: the write raises :class:`~station.store.space.StorageFullError` (HTTP 507).
        self.on_full: Callable[[float], None] | None = None
        self.full_retry_after_s = 5

    def free_space(self) -> float:
        """Free MiB on the volume of ``var_dir``."""
        return space.free_mb(self.var_dir)

    # --- lifecycle ------------------------------------------------------------------------
    def open(self) -> Store:
        self.var_dir.mkdir(parents=True, exist_ok=True)
        self.artifacts_dir.mkdir(exist_ok=True)
        self.taught_dir.mkdir(exist_ok=True)
        self._db = connect(self.var_dir / "station.db")
        self.aborted_at_open, self.aborted_events = self._run(
            lambda db: store_results.abort_in_flight(db, self.result_endpoints))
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
        try:
            with self._lock:
                return fn(self._db)
        except (sqlite3.OperationalError, OSError) as exc:
            if not space.is_disk_full(exc):
                raise
            free = self.free_space()
            if self.on_full is not None:
                self.on_full(free)
            raise space.StorageFullError(free, retry_after_s=self.full_retry_after_s
                                         ) from exc

    def probe(self) -> None:
        """One small write (raises :class:`~station.store.space.StorageFullError` while the
        disk is still full): the storage watch's test that space is back."""
        self._run(lambda db: db.execute(
            "INSERT OR REPLACE INTO meta VALUES ('storage_probe', ?)", (int(time.time()),)))

    async def run(self, fn: Callable[[sqlite3.Connection], T]) -> T:
        """Run ``fn(connection)`` in a worker thread under the store lock."""
        return await asyncio.to_thread(self._run, fn)

    # --- results --------------------------------------------------------------------------
    def insert_job(self, row: dict[str, Any]) -> None:
        self._run(lambda db: store_results.insert_job(db, row))

    def finish_job(
        self, job_id: str, state: str, verdict: str | None, reason: str | None,
        content: dict[str, Any], *, event: Any = None, endpoints: tuple[str, ...] = (),
    ) -> bool:
        """Close a ``Processing`` job; False (and nothing written) when it was closed already.

        ``event`` (an :class:`station.events.Event`, its ``ResultReady``) is persisted and
        queued for ``endpoints`` in the same transaction as the final state.
        """
        return self._run(lambda db: store_results.finish_job(
            db, job_id, state, verdict, reason, content, event=event, endpoints=endpoints))

    def by_idempotency_key(self, key: str, *, window_s: float | None = None
                           ) -> dict[str, Any] | None:
        """The job a key was used for, within ``window_s`` of its creation (None: forever).
        A key found older than the window is forgotten here, so it can be used again."""
        return self._run(lambda db: store_results.by_idempotency_key(db, key,
                                                                     window_s=window_s))

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        return self._run(lambda db: store_results.get(db, job_id))

    def list_results(
        self, *, part_id: str | None = None, recipe_id: str | None = None,
        verdict: str | None = None, limit: int = 50, before_seq: int | None = None,
    ) -> list[dict[str, Any]]:
        return self._run(lambda db: store_results.listing(
            db, part_id=part_id, recipe_id=recipe_id, verdict=verdict, limit=limit,
            before_seq=before_seq))

    def acknowledge(self, job_id: str, who: str) -> None:
        """Acknowledge a result and audit it, in one transaction."""
        self._run(lambda db: store_results.acknowledge(db, job_id, who))

    def counts(self) -> dict[tuple[str, str | None], int]:
        return self._run(store_results.counts)

    # --- conditions, audit, recipes, tokens ---------------------------------------------
    def raise_condition(self, code: str, text: str, device: str | None,
                        job_id: str | None = None, *, raised_at: float | None = None,
                        cleared_at: float | None = None) -> None:
        self._run(lambda db: db.execute(
            "INSERT INTO conditions (code, text, device, raised_at, job_id, cleared_at)"
            " VALUES (?,?,?,?,?,?)",
            (code, text, device, time.time() if raised_at is None else raised_at, job_id,
             cleared_at)))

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

    # --- durable events and the webhook outbox (station.store.durable) ---------------------------
    def reserve_event_ids(self, count: int) -> tuple[int, int]:
        return self._run(lambda db: durable.reserve_event_ids(db, count))

    def persist_event(self, event: Any, endpoints: tuple[str, ...]) -> None:
        def fn(db: sqlite3.Connection) -> None:
            with immediate(db):
                durable.insert_event(db, event.id, event.type, event.ts, event.data, endpoints,
                                     job_id=event.data.get("job_id"))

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
        self._run(lambda db: store_results.delete_finished_before(db, cutoff_res))
        self._run(lambda db: durable.prune(db, before_ts=now - keep_events_days * 86400))
        if idempotency_window_s is not None:
            self.forget_idempotency_keys(now - idempotency_window_s)
        return removed

    def forget_idempotency_keys(self, before_ts: float) -> None:
        """Idempotency keys of jobs created before ``before_ts`` are forgotten (the key may
        then be used again, for a new job)."""
        self._run(lambda db: store_results.forget_idempotency_keys(db, before_ts))
