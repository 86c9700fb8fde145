"""Signed tile URLs: a token for one map's tile prefix (docs/scaling.md)."""

from __future__ import annotations

from pydantic import Field

from schemas.common import Integer, Number, WireModel

#: the lifetime of a token when the request names none, and the longest one handed out, s
DEFAULT_TTL_S = 3600
MAX_TTL_S = 7 * 86400


class TileTokenRequest(WireModel):
    ttl_s: Number = Field(DEFAULT_TTL_S, gt=0, le=MAX_TTL_S,
                          description="how long the token should be good for, s (its expiry is rounded up to "
                                      "the next minute)")


class TileToken(WireModel):
    """Append ``?{query}`` to any ``/tiles/{map_id}/...`` URL to fetch it without a key until ``expires_at``."""

    query: str = Field(description="md5={hash}&expires={unix time}: what nginx's secure_link checks")
    expires_at: str = Field(description="when the token stops being accepted (RFC 3339, UTC)")
    expires: Integer = Field(description="expires_at as Unix time (the query's expires)")
    base_url: str = Field(description="where the tiles are fetched with it: the public base serving /tiles "
                                      "(NAVTILES_TILE_URL_BASE), or '' for the API's own origin")
    tileset_url: str = Field(description="the map's tileset.json with the token")
