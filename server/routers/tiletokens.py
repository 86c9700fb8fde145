"""Signed tile URLs: ``POST /api/maps/{map_id}/tile-token`` (server/tileurls.py has the scheme)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from schemas.errors import ErrorBody
from schemas.tiletokens import TileToken, TileTokenRequest
from server.dependencies import MapRow, StateDep
from server.tileurls import expires_at
from tiles.layout import TILESET_FILE

router = APIRouter(prefix="/api/maps/{map_id}", tags=["tiles"])
_ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorBody}, 403: {"model": ErrorBody},
                                            404: {"model": ErrorBody}, 422: {"model": ErrorBody}}


@router.post("/tile-token", response_model=TileToken, responses=_ERRORS)
def tile_token(row: MapRow, state: StateDep, body: TileTokenRequest | None = None) -> TileToken:
    """A token for every file under ``/tiles/{map_id}/``: append ``?{query}`` to a tile URL to fetch it without a
    key (from nginx, a CDN or this server) until ``expires_at``. An admin or operator key; 404
    ``tile_urls_off`` when the server does not sign tile URLs (NAVTILES_TILE_URL_SECRET unset)."""
    urls = state.tile_urls
    token = urls.token(row["id"], (body or TileTokenRequest()).ttl_s)
    return TileToken(query=token.query, expires_at=expires_at(token.expires), expires=token.expires, base_url=urls.base,
                     tileset_url=urls.url(row["id"], TILESET_FILE, token))
