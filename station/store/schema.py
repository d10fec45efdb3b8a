"""The results database's tables and how a connection to it is opened and migrated.

Tables: ``results`` (one row per job: ResultState, verdict, content, timings),
``defects`` (one row per defect, for queries), ``conditions`` (device faults, raised and
cleared), ``audit`` (who changed what: old and new value), ``recipe_versions`` (every
recipe version ever used), ``tokens`` (SHA-256 of API tokens with roles, ids, expiry and
revocation; its later columns are added by :func:`station.tokens.migrate`), and the
durable events with the webhook outbox (``meta``, ``events``, ``webhook_outbox``:
:data:`station.store.durable.DURABLE_SCHEMA`).

Every statement is ``CREATE … IF NOT EXISTS`` and every migration adds what is missing,
so opening a database of any earlier release brings it up to date in place.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from station import tokens
from station.store.durable import DURABLE_SCHEMA

__all__ = ["SCHEMA", "connect"]

SCHEMA = """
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


def connect(path: Path) -> sqlite3.Connection:
    """Open (or create) the database at ``path`` with every table, migrated.

    Autocommit mode (``isolation_level=None``: transactions are explicit), WAL with
    ``synchronous=FULL`` (a write has reached the disk when it returns), foreign keys on
    (a result's defects go with it). ``check_same_thread=False``: the store drives the one
    connection from worker threads, one at a time under its lock.
    """
    db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
    db.row_factory = sqlite3.Row
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=FULL")
    db.execute("PRAGMA foreign_keys=ON")
    db.executescript(SCHEMA)
    tokens.migrate(db)
    return db
