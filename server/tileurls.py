"""Signed tile URLs: an expiring token for one map's ``/tiles/{map_id}/`` prefix, instead of a key.

A token is the query ``md5={hash}&expires={t}``: ``t`` the Unix time it is good until, ``hash`` the MD5 of
``{t}/tiles/{map_id}/ {secret}`` in base64url without padding. That is what nginx's ``secure_link``
module computes from ``secure_link $arg_md5,$arg_expires;`` and
``secure_link_md5 "$secure_link_expires$tile_prefix $secret";`` (deploy/nginx.conf), so nginx or a CDN
with the same rule serves the map's files without asking the API, and one token covers every file of
the map (the tileset, its content, the cell, delta and upgrade GLBs). The tile routes (the routes of
server/routers/tiles.py and the fast path of server/middleware.py) accept the same query by the same
rules, so a deployment without nginx answers alike:

- a request is judged by its token when its first ``md5`` argument (names case-insensitive, values as
  sent: nginx's ``$arg_md5``) is neither empty nor ``0``; otherwise by its key, as before;
- a hash that is not the one of the path's map and the ``expires`` sent (another map's token, a changed
  ``expires``, no ``expires``): 403 ``invalid_tile_token``; the right hash past ``expires``: 410
  ``tile_token_expired`` (ask for a new one).

A token says nothing about the map's state: while it is good the API still answers 404 for a deleted map
and 409 while it builds; nginx serves what is on disk. Tokens are not revocable one by one: changing the
secret (API and nginx) revokes them all. Expiry times are rounded up to :data:`EXPIRY_STEP_S`, so tokens
minted within that step are the same URL (one cache entry in a CDN or browser).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import math
import time
from dataclasses import dataclass
from datetime import UTC, datetime

from schemas.errors import ForbiddenError, NavtilesError, NotFoundError
from schemas.tiletokens import DEFAULT_TTL_S
from server.settings import Settings

EXPIRY_STEP_S = 60


class TileTokenExpired(NavtilesError, status=410, code="tile_token_expired"):
    """A tile token whose hash is right, past its ``expires``."""


def prefix(map_id: str) -> str:
    """The path prefix a map's token covers."""
    return f"/tiles/{map_id}/"


def digest(secret: str, map_id: str, expires: str) -> str:
    """The token hash of ``expires`` (as sent) for ``map_id``'s prefix: nginx's ``secure_link_md5``."""
    md5 = hashlib.md5(f"{expires}{prefix(map_id)} {secret}".encode(), usedforsecurity=False).digest()
    return base64.urlsafe_b64encode(md5).rstrip(b"=").decode()


def token_args(query: str) -> tuple[str, str] | None:
    """(md5, expires) of a query string when it asks to be judged by a token (see the module doc), else None.

    The first argument of each name, compared case-insensitively, its value as sent (not decoded)."""
    if not query:
        return None
    md5 = expires = None
    for part in query.split("&"):
        name, eq, value = part.partition("=")
        name = name.lower()
        if name == "md5" and md5 is None:
            md5 = value if eq else ""
        elif name == "expires" and expires is None:
            expires = value if eq else ""
    if not md5 or md5 == "0":
        return None
    return md5, expires or ""


def check(secret: str, map_id: str, md5: str, expires: str, now: float | None = None) -> None:
    """Raise unless ``md5`` is the token hash of ``expires`` for ``map_id`` and ``expires`` is not past.

    nginx's order: the hash first (403 ``invalid_tile_token``), then the time (410 ``tile_token_expired``).
    ``expires`` must be a positive integer in decimal digits (nginx's ``ngx_atotm``)."""
    if not (expires.isascii() and expires.isdigit() and int(expires) > 0) or \
            not hmac.compare_digest(md5.encode("latin-1", "replace"), digest(secret, map_id, expires).encode()):
        raise ForbiddenError(f"this tile token is not valid for map {map_id!r}; ask for one with "
                             f"POST /api/maps/{map_id}/tile-token", code="invalid_tile_token")
    if int(expires) < (time.time() if now is None else now):
        raise TileTokenExpired(f"this tile token expired at {int(expires)} (Unix time); ask for a new one with "
                               f"POST /api/maps/{map_id}/tile-token", code="tile_token_expired",
                               details={"expires": int(expires)})


@dataclass(frozen=True)
class TileToken:
    query: str
    expires: int


class TileUrls:
    """The tile URLs the API hands out under the server's settings (module doc)."""

    def __init__(self, settings: Settings):
        secret = settings.tile_url_secret
        self.secret: str | None = secret.get_secret_value() if secret else None
        self.base = settings.tile_url_base or ""

    @property
    def signed(self) -> bool:
        return self.secret is not None

    def token(self, map_id: str, ttl_s: float = DEFAULT_TTL_S, now: float | None = None) -> TileToken:
        """A token good for at least ``ttl_s`` seconds (its expiry rounded up to :data:`EXPIRY_STEP_S`)."""
        if self.secret is None:
            raise NotFoundError("this server does not hand out signed tile URLs (NAVTILES_TILE_URL_SECRET is "
                                "not set); fetch tiles with your key", code="tile_urls_off")
        t = time.time() if now is None else now
        expires = int(math.ceil((t + ttl_s) / EXPIRY_STEP_S) * EXPIRY_STEP_S)
        return TileToken(f"md5={digest(self.secret, map_id, str(expires))}&expires={expires}", expires)

    def url(self, map_id: str, rel: str, token: TileToken | None) -> str:
        """The URL of ``/tiles/{map_id}/{rel}``: on the public base with the token's query when signed,
        else the path (fetched with a key)."""
        path = prefix(map_id) + rel
        return path if token is None else f"{self.base}{path}?{token.query}"

    def map_token(self, map_id: str) -> TileToken | None:
        """A token of the default lifetime when the server signs tile URLs, else None."""
        return self.token(map_id) if self.signed else None


def expires_at(expires: int) -> str:
    """A token's expiry as RFC 3339 (UTC, ``Z``)."""
    return datetime.fromtimestamp(expires, UTC).isoformat().replace("+00:00", "Z")


#: the tile route of each stream-plan transition kind that is a GET (``missing`` is a POST with the key)
_TRANSITION_RELS = {"delta": "cells/{from}/to/{to}.glb", "upgrade": "cells/{from}/upgrade/{to}.glb",
                    "cell": "cells/{to}.glb"}


def plan_urls(urls: TileUrls, map_id: str, plan: dict) -> dict:
    """A stream plan (workers/stream.py's dict) with the URL of each GLB it prices: ``initial_url``, each
    transition's ``url`` and, when signed, ``urls_expire_at``. Only plans of ``lod: auto`` price the files
    the tile routes serve; a forced level, or a first download covering cells ahead (``deltas: cached``
    with ``lookahead_s``, or any planned one), is no tile URL (None)."""
    token = urls.map_token(map_id)
    auto = plan["lod"] == "auto"
    first = auto and not plan.get("initial_ahead") and plan.get("deltas") != "planned"
    plan["initial_url"] = urls.url(map_id, f"cells/{plan['cells'][0]}.glb", token) if first else None
    for t in plan["transitions"]:
        rel = _TRANSITION_RELS.get(t["kind"]) if auto else None
        t["url"] = None if rel is None else urls.url(map_id, rel.format(**t), token)
    named = plan["initial_url"] is not None or any(t["url"] for t in plan["transitions"])
    plan["urls_expire_at"] = expires_at(token.expires) if token is not None and named else None
    return plan
