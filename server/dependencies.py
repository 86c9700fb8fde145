"""FastAPI dependencies: the app's state, the caller's identity, role checks, resource loaders.

The map loaders ask the map store (server/mapstore.py) for the row (404 ``map_not_found``); a route
asks it for the part it serves (the 409s) in its body, so that FastAPI's 422s for the route's own
parameters still come before them, as FastAPI runs every dependency before it validates those.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, Header, Request

from schemas.auth import Identity, Role
from schemas.errors import AuthError, ForbiddenError
from server import auth
from server.db import Database
from server.mapstore import MapStore
from server.settings import Settings
from server.tileurls import TileUrls, check, token_args


@dataclass
class AppState:
    settings: Settings
    db: Database
    #: the app's server.middleware.TileFastPath, once Starlette has built its middleware stack
    tile_fast_path: Any = None
    #: the per-key token buckets of server.ratelimit, made on the first rate-limited request
    rate_limits: Any = None
    #: the maps as the server reads them (made from settings.maps_dir and db)
    store: MapStore = field(init=False)
    #: the tile URLs handed out (signed when settings.tile_url_secret is set)
    tile_urls: TileUrls = field(init=False)

    def __post_init__(self) -> None:
        self.store = MapStore(self.settings.maps_dir, self.db)
        self.tile_urls = TileUrls(self.settings)

    def bootstrap(self) -> str | None:
        """The bootstrap admin key, if one is set."""
        key = self.settings.bootstrap_key
        return key.get_secret_value() if key else None


def get_state(request: Request) -> AppState:
    return request.app.state.navtiles


StateDep = Annotated[AppState, Depends(get_state)]


def get_db(state: StateDep) -> Iterator[sqlite3.Connection]:
    with state.db.connect() as conn:
        yield conn


DbDep = Annotated[sqlite3.Connection, Depends(get_db)]


def get_identity(state: StateDep, db: DbDep, authorization: Annotated[str | None, Header()] = None) -> Identity:
    bootstrap = state.bootstrap()
    return auth.identify(db, authorization, bootstrap)


def require(*roles: Role) -> Callable[..., Identity]:
    """A dependency admitting only keys of these roles (401 without a valid key, 403 with another role)."""

    def dependency(identity: Annotated[Identity, Depends(get_identity)]) -> Identity:
        return auth.require_role(identity, roles)

    dependency.roles = roles  # type: ignore[attr-defined]  # read by refusal_before_body
    return dependency


def _role_sets(dependant) -> Iterator[tuple[Role, ...]]:
    for sub in getattr(dependant, "dependencies", ()):
        roles = getattr(sub.call, "roles", None)
        if roles is not None:
            yield roles
        yield from _role_sets(sub)


def required_roles(route) -> tuple[Role, ...] | None:
    """The roles a route admits, from the role checks among its dependencies (None: it asks for no key)."""
    return _required_roles(getattr(route, "dependant", None))


def _required_roles(dependant) -> tuple[Role, ...] | None:
    """The roles every role check among a route's dependencies admits (None: the route asks for no key)."""
    sets = list(_role_sets(dependant))
    if not sets:
        return None
    return tuple(r for r in sets[0] if all(r in s for s in sets[1:]))


def refusal_before_body(request: Request) -> Exception | None:
    """The 401 or 403 a request is owed before its body is looked at, or None.

    FastAPI parses a JSON body before it runs a route's dependencies, so a body that is not JSON would
    be answered 422 before the key is checked; the error handler asks this first, so a request without
    a valid key is 401 and a key of the wrong role 403 whatever its body."""
    roles = required_roles(request.scope.get("route"))
    if roles is None:
        return None
    state: AppState = request.app.state.navtiles
    bootstrap = state.bootstrap()
    try:
        with state.db.connect() as conn:
            auth.require_role(auth.identify(conn, request.headers.get("authorization"), bootstrap), roles)
    except (AuthError, ForbiddenError) as exc:
        return exc
    return None


Admin = Annotated[Identity, Depends(require("admin"))]
Reader = Annotated[Identity, Depends(require("admin", "operator"))]


def get_map_row(map_id: str, state: StateDep, db: DbDep, _who: Reader) -> sqlite3.Row:
    return state.store.row(db, map_id)


MapRow = Annotated[sqlite3.Row, Depends(get_map_row)]


async def get_tile_map_row(map_id: str, request: Request,
                           authorization: Annotated[str | None, Header()] = None) -> sqlite3.Row:
    """The map of a tile request for an admin or operator key, or with a signed URL's token for the map
    (server/tileurls.py), as :data:`MapRow`, in two short reads on the event loop instead of a chain of
    thread-pool dependencies (the tile routes are hot)."""
    state: AppState = request.app.state.navtiles
    conn = state.store.reader()
    secret = state.tile_urls.secret
    token = None if secret is None else token_args(request.scope["query_string"].decode("latin-1"))
    if token is not None:  # a signed URL (server/tileurls.py): the token decides, not a key
        check(secret, map_id, *token)  # type: ignore[arg-type]
    else:
        auth.require_role(auth.identify(conn, authorization, state.bootstrap()), ("admin", "operator"))
    return state.store.row(conn, map_id)


TileMapRow = Annotated[sqlite3.Row, Depends(get_tile_map_row)]

