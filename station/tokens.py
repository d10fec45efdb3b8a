"""API tokens in the results database: hashed, expiring, revocable.

A token is 32 random bytes (``secrets.token_urlsafe(32)``, 256 bits); the store keeps
only its SHA-256 (a fast hash is enough for a high-entropy secret: there is nothing to
brute-force, unlike a password) and a public id ``tok_<12 hex>`` that names it in
listings, the audit log and ``DELETE /api/v1/tokens/{id}``. Lookup is by hash, then the
stored hash is compared again in constant time.

A token is accepted while it is neither revoked nor past ``expires_at``.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import sqlite3
import time
from typing import Any

__all__ = ["hash_token", "new_token", "new_token_id"]

_COLUMNS = {
    "id": "TEXT",
    "expires_at": "REAL",
    "revoked_at": "REAL",
    "revoked_by": "TEXT",
    "last_used_at": "REAL",
}


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token() -> str:
    return secrets.token_urlsafe(32)


def new_token_id() -> str:
    return "tok_" + secrets.token_hex(6)


def migrate(db: sqlite3.Connection) -> None:
    """Add the id/expiry/revocation columns to a ``tokens`` table from the first release."""
    have = {r[1] for r in db.execute("PRAGMA table_info(tokens)").fetchall()}
    for col, kind in _COLUMNS.items():
        if col not in have:
            db.execute(f"ALTER TABLE tokens ADD COLUMN {col} {kind}")
    # Tokens created before ids existed get one derived from their hash.
    db.execute("UPDATE tokens SET id = 'tok_' || substr(token_hash, 1, 12) WHERE id IS NULL")
    db.execute("CREATE UNIQUE INDEX IF NOT EXISTS tokens_id ON tokens(id)")


def add(db: sqlite3.Connection, token: str, role: str, label: str | None, who: str | None,
        expires_at: float | None) -> dict[str, Any]:
    token_id = new_token_id()
    now = time.time()
    db.execute(
        "INSERT INTO tokens (token_hash, role, label, created_at, created_by, id, expires_at)"
        " VALUES (?,?,?,?,?,?,?)",
        (hash_token(token), role, label, now, who, token_id, expires_at))
    return {"id": token_id, "role": role, "label": label, "created_at": now,
            "created_by": who, "expires_at": expires_at, "revoked_at": None,
            "last_used_at": None}


def lookup(db: sqlite3.Connection, token: str, now: float) -> tuple[str, str] | None:
    """``(id, role)`` of a live token, or None (unknown, expired or revoked)."""
    h = hash_token(token)
    row = db.execute("SELECT token_hash, id, role, expires_at, revoked_at, last_used_at"
                     " FROM tokens WHERE token_hash=?", (h,)).fetchone()
    if row is None or not hmac.compare_digest(row[0], h):
        return None
    if row[4] is not None or (row[3] is not None and row[3] <= now):
        return None
    if row[5] is None or now - row[5] > 60:  # at most one write a minute per token
        db.execute("UPDATE tokens SET last_used_at=? WHERE token_hash=?", (now, h))
    return row[1], row[2]


def listing(db: sqlite3.Connection, *, include_revoked: bool) -> list[dict[str, Any]]:
    sql = ("SELECT id, role, label, created_at, created_by, expires_at, revoked_at, revoked_by,"
           " last_used_at FROM tokens")
    if not include_revoked:
        sql += " WHERE revoked_at IS NULL"
    sql += " ORDER BY created_at DESC"
    return [dict(zip(("id", "role", "label", "created_at", "created_by", "expires_at",
                      "revoked_at", "revoked_by", "last_used_at"), r, strict=True))
            for r in db.execute(sql).fetchall()]


def revoke(db: sqlite3.Connection, token_id: str, who: str) -> dict[str, Any] | None:
    """Revoke ``token_id``; returns its record (revoking twice keeps the first time)."""
    db.execute("UPDATE tokens SET revoked_at=?, revoked_by=? WHERE id=? AND revoked_at IS NULL",
               (time.time(), who, token_id))
    for t in listing(db, include_revoked=True):
        if t["id"] == token_id:
            return t
    return None
