"""API keys: created with a role (and sensors for ingest keys), stored only as SHA-256 hashes.

A key is ``nt_`` and 32 random bytes (256 bits), so a plain SHA-256 is enough to store it: there is
no dictionary to try. A key is found by its hash (an indexed ``WHERE key_hash = ?``), never by
comparing it with stored keys, so how long the lookup takes depends on the hash, which the caller
cannot steer byte by byte, and tells nothing about how much of a guess was right. The one key not
stored, ``NAVTILES_BOOTSTRAP_KEY``, is compared with :func:`hmac.compare_digest` (constant time).
A revoked key keeps its row (``revoked_at`` set) and is refused like an unknown one: 401.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import sqlite3

from schemas.auth import ROLES, Identity, Role
from schemas.errors import AuthError, ForbiddenError, InputError, NotFoundError
from server.db import utcnow

KEY_PREFIX = "nt_"
BOOTSTRAP_KEY_ID = "bootstrap"


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def create_key(
    conn: sqlite3.Connection, role: str, *, sensor_ids: list[str] | None = None, label: str | None = None
) -> tuple[str, Identity]:
    """Store a new key and return (the key itself, who it is). The key is shown once, never stored."""
    if role not in ROLES:
        raise InputError(f"unknown role {role!r}; use one of {', '.join(ROLES)}", code="unknown_role",
                         details={"allowed": list(ROLES)})
    sensor_ids = sorted(set(sensor_ids or []))
    if role == "ingest" and not sensor_ids:
        raise InputError("an ingest key must be bound to at least one sensor (--sensor ID)", code="sensor_required")
    if role != "ingest" and sensor_ids:
        raise InputError("only ingest keys are bound to sensors", code="sensor_not_allowed")
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    key_id = "key_" + secrets.token_hex(6)
    conn.execute(
        "INSERT INTO api_keys (id, key_hash, role, sensor_ids, label, created_at) VALUES (?, ?, ?, ?, ?, ?)",
        (key_id, hash_key(key), role, json.dumps(sensor_ids), label, utcnow()),
    )
    return key, Identity(key_id=key_id, role=role, sensor_ids=sensor_ids)


def revoke_key(conn: sqlite3.Connection, key_or_id: str) -> tuple[str, bool]:
    """Revoke a stored key, named by its id (``key_...``) or by the key itself; (key id, whether it
    was active until now). NotFoundError when no stored key matches (the bootstrap key is not stored:
    unset NAVTILES_BOOTSTRAP_KEY to retire it)."""
    row = conn.execute("SELECT id, revoked_at FROM api_keys WHERE id = ? OR key_hash = ?",
                       (key_or_id, hash_key(key_or_id))).fetchone()
    if row is None:
        raise NotFoundError("no stored key has this id (or is this key); `navtiles keys list` shows the ids",
                            code="key_not_found")
    if row["revoked_at"] is not None:
        return row["id"], False
    conn.execute("UPDATE api_keys SET revoked_at = ? WHERE id = ?", (utcnow(), row["id"]))
    return row["id"], True


def list_keys(conn: sqlite3.Connection) -> list[dict]:
    """Every stored key without its secret: id, role, sensors, label, created_at, revoked_at."""
    return [{"id": r["id"], "role": r["role"], "sensor_ids": json.loads(r["sensor_ids"]), "label": r["label"],
             "created_at": r["created_at"], "revoked_at": r["revoked_at"]}
            for r in conn.execute("SELECT * FROM api_keys ORDER BY created_at, id")]


def identify(conn: sqlite3.Connection, authorization: str | None, bootstrap_key: str | None) -> Identity:
    """Who sends ``Authorization: Bearer <key>``; AuthError (401) when missing, malformed or unknown."""
    if not authorization:
        raise AuthError("send an API key as 'Authorization: Bearer <key>'", code="missing_key")
    scheme, _, key = authorization.partition(" ")
    key = key.strip()
    if scheme.lower() != "bearer" or not key:
        raise AuthError("the Authorization header must be 'Bearer <key>'", code="malformed_authorization")
    if bootstrap_key and hmac.compare_digest(key.encode(), bootstrap_key.encode()):
        return Identity(key_id=BOOTSTRAP_KEY_ID, role="admin", sensor_ids=[])
    row = conn.execute(
        "SELECT id, role, sensor_ids FROM api_keys WHERE key_hash = ? AND revoked_at IS NULL", (hash_key(key),)
    ).fetchone()
    if row is None:
        raise AuthError("this API key is not valid; ask an admin for a key (navtiles keys create)", code="invalid_key")
    return Identity(key_id=row["id"], role=row["role"], sensor_ids=json.loads(row["sensor_ids"]))


def require_role(identity: Identity, roles: tuple[Role, ...]) -> Identity:
    if identity.role not in roles:
        raise ForbiddenError(
            f"this needs a key with role {' or '.join(roles)}; yours is {identity.role}",
            code="forbidden", details={"required": list(roles), "role": identity.role},
        )
    return identity
