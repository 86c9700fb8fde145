"""Streaming a map cell by cell: what the content stage built, and stream plans along a path."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import ConfigDict, Field, model_validator

from schemas.cells import FeatureLod, LodLevel
from schemas.common import Integer, LocalPoint, Number, Vec3, WireModel
from schemas.sensors import PositionFrame

#: auto, or one of the levels of detail (forced)
StreamLod = Literal["auto", LodLevel]
STREAM_LODS: tuple[StreamLod, ...] = get_args(StreamLod)
TransitionKind = Literal["delta", "upgrade", "missing", "cell", "since", "held"]
StreamDeltas = Literal["exact", "upgrade", "cached", "planned"]
#: stream: the plan itself; path_union: the union of the path's cells' sets before take-off (the lower
#: bound); whole_map: every feature of the map before take-off
StreamStrategy = Literal["stream", "path_union", "whole_map"]

MAX_PATH_POINTS = 20_000
#: held (feature, level) items a missing request may list: far above three levels of any map's features
MAX_HELD_ITEMS = 262_144


class CellContentReport(WireModel):
    """The cell and delta GLBs of a map (``/tiles/{map_id}/cells/...``), as the content stage wrote them."""

    cells: int = Field(description="cell GLBs, one per navigation cell")
    deltas: int = Field(description="delta GLBs, one per ordered pair of neighbouring cells")
    files: int = Field(description="distinct files (identical content is stored once)")
    bytes: int = Field(description="the distinct files, uncompressed")
    gzip_bytes: int = Field(description="the distinct files as served with Content-Encoding: gzip")
    cell_gzip_bytes_mean: float
    cell_gzip_bytes_max: int
    delta_gzip_bytes_mean: float
    delta_gzip_bytes_max: int
    empty_deltas: int = Field(description="deltas with no mesh: the source cell already holds all the target needs")
    upgrades: int | None = Field(None, description="upgrade GLBs, one per ordered pair of neighbouring cells "
                                                   "(absent for content built before they existed)")
    upgrade_gzip_bytes_mean: float | None = None
    empty_upgrades: int | None = Field(None, description="upgrades with no mesh: the source cell covers the target")
    files_encoded: int | None = Field(None, description="files this build encoded; the others are a base version's, "
                                                        "hard-linked (absent for content built before versions)")
    gzip_bytes_encoded: int | None = Field(None, description="gzip bytes of the files this build encoded")


class StreamPlanRequest(WireModel):
    """A flight path to price: which cells it crosses and what streaming their content costs."""

    path: list[LocalPoint] = Field(min_length=2, max_length=MAX_PATH_POINTS,
                             description="polyline in the map-local frame, metres ([x, y, z]), or with frame "
                                         "wgs84 [lon, lat, alt]; at least two points")
    frame: PositionFrame = Field("map_local", description="map_local: path points are [x, y, z] map-local "
                                                          "metres; wgs84: [lon, lat, alt] (degrees, metres "
                                                          "above the WGS 84 ellipsoid), for a georeferenced "
                                                          "map only (else 422 map_not_georeferenced)")
    speed_mps: Number = Field(20.0, gt=0, le=500, description="ground speed along the path, m/s")
    lod: StreamLod = Field("auto", description="auto: each cell's own levels (the served GLBs); fine, medium, "
                                               "coarse: every feature forced to that level")
    deltas: StreamDeltas = Field("exact", description="exact: the delta GLB of each transition (what `to` needs "
                                                      "that `from` does not hold); upgrade: the upgrade GLB (what "
                                                      "`from` does not cover: a finer level held is kept); cached: "
                                                      "the client keeps everything it received and downloads only "
                                                      "the items it does not cover yet (the missing route); "
                                                      "planned: the same client on a route it knows, each item "
                                                      "asked for at the finest level the rest of the path wants "
                                                      "(the missing route's route), so none is sent twice")
    lookahead_s: Number = Field(0.0, ge=0, le=3600,
                               description="with deltas: cached or planned, each download also covers the cells the path "
                                           "enters within this many seconds after it (the missing route's "
                                           "ahead), each feature at the finest level any of them wants; 0: "
                                           "only the cell entered")
    refill_s: Number | None = Field(None, ge=0, le=3600,
                                    description="with lookahead_s: a buffering client, which downloads only when "
                                                "what it holds covers less than this many seconds of the path "
                                                "ahead, and then fills it to lookahead_s ahead in one download; a "
                                                "cell entered with nothing due is a held transition (0 bytes, no "
                                                "request). At most lookahead_s (else 422 invalid_refill); null: "
                                                "a download on every cell entered")
    since_version: Integer | None = Field(
        None, ge=1, description="price a client that holds this earlier version's content of every cell of the "
                                "path (docs/updates.md): each cell's first entry costs its ?since= GLB (what that "
                                "content lacks for the current version), re-entries nothing; deltas and "
                                "lookahead_s do not apply. 404 version_not_found for a version the map lacks")

    @model_validator(mode="after")
    def _wgs84_ranges(self) -> StreamPlanRequest:
        if self.frame == "wgs84":
            for i, (lon, lat, _alt) in enumerate(self.path):
                if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
                    raise ValueError(f"path[{i}] is not [lon, lat, alt]: lon must lie in [-180, 180] and "
                                     "lat in [-90, 90]")
        return self


class StreamTransition(WireModel):
    """Entering cell ``to`` from cell ``from``: what must be downloaded then."""

    t_s: float = Field(description="time along the path at which ``to`` is entered, s")
    from_: int = Field(alias="from", serialization_alias="from", description="the cell left")
    to: int = Field(description="the cell entered")
    bytes: int = Field(description="bytes sent for the transition (gzip)")
    kind: TransitionKind = Field(description="delta: the delta GLB from → to; upgrade: the upgrade GLB from → to; "
                                             "missing: the items of ``to`` the client does not cover yet; cell: the "
                                             "whole cell GLB of ``to`` (the two cells are not neighbours, so no "
                                             "delta exists); since: the ?since= GLB of ``to`` (since_version); "
                                             "held: nothing to download, the buffer covers ``to`` (refill_s)")
    ahead: list[int] = Field(default_factory=list,
                             description="with lookahead_s: the cells entered within lookahead_s after ``to`` "
                                         "that no earlier download covered, which this one covers too (the "
                                         "missing route's ahead; the others are held already)")
    url: str | None = Field(None, description="with lod auto, the GLB to GET (delta, upgrade or cell): a token URL "
                                              "when the server signs tile URLs, else a path fetched with a key; "
                                              "null for missing (POST the missing route)")

    model_config = ConfigDict(populate_by_name=True)


class MissingRequest(WireModel):
    """What a client holds: (feature, level) items, as ``items`` or as parallel ``features`` and ``lods``.

    Any features, possibly several levels of one. The parallel arrays carry one entry each per item; a
    request sends one form or the other, not both."""

    items: list[FeatureLod] | None = Field(None, max_length=MAX_HELD_ITEMS,
                                           description="the held items; or send features and lods instead")
    features: list[Integer] | None = Field(None, max_length=MAX_HELD_ITEMS,
                                           description="feature ids (planes, and -1 - i for residual piece i), "
                                                       "as in the GLBs' node extras; with lods, instead of items")
    lods: list[LodLevel] | None = Field(None, max_length=MAX_HELD_ITEMS,
                                        description="the level held of each feature; with features, instead of items")
    ahead: list[Integer] = Field(default_factory=list, max_length=100_000,
                             description="cells the client will enter next: the answer then covers them "
                                         "too, each feature at the finest level the cell or any of them "
                                         "wants")
    route: list[Integer] = Field(default_factory=list, max_length=100_000,
                                 description="cells the client will pass later on a route it knows: the answer "
                                             "covers only the cell (and ahead), but each item at the finest level "
                                             "any of these cells wants too, so none is needed again finer")

    @model_validator(mode="after")
    def _one_form(self) -> MissingRequest:
        arrays = (self.features is not None, self.lods is not None)
        if self.items is not None and any(arrays):
            raise ValueError("send the held items as items or as features and lods, not both")
        if self.items is None and not all(arrays):
            raise ValueError("send the held items as items, or as features and lods (both)")
        return self


class StreamPlan(WireModel):
    """What streaming a map along a path costs. Bytes are as sent with ``Content-Encoding: gzip``."""

    cells: list[int] = Field(description="the cells the path crosses, in order (a cell re-entered appears again)")
    initial_bytes: int = Field(description="the first cell's GLB, fetched before take-off")
    transitions: list[StreamTransition]
    total_bytes: int = Field(description="initial_bytes plus every transition's bytes")
    duration_s: float = Field(description="path length / speed_mps")
    mean_bandwidth_bps: float = Field(description="total_bytes / duration_s, bytes per second")
    lod: StreamLod
    deltas: StreamDeltas = "exact"
    speed_mps: float
    length_m: float = Field(description="length of the path")
    outside_m: float = Field(description="length of the path inside no cell (skipped)")
    skipped_points: int = Field(description="path points inside no cell")
    encoding: Literal["gzip"] = "gzip"
    lookahead_s: float = Field(0.0, description="as requested")
    refill_s: float | None = Field(None, description="as requested")
    initial_ahead: list[int] = Field(default_factory=list,
                                     description="with lookahead_s: the cells entered within lookahead_s of "
                                                 "take-off, which the first download covers too")
    initial_url: str | None = Field(None, description="with lod auto, the first cell's GLB to GET (a token URL when "
                                                      "the server signs tile URLs); null when the first download "
                                                      "is no tile (a forced lod, initial_ahead, or deltas planned: the missing route)")
    urls_expire_at: str | None = Field(None, description="when the token URLs stop being accepted (RFC 3339); null "
                                                         "without token URLs")
    since_version: int | None = Field(None, description="as requested: the version whose content the client "
                                                        "holds along the path")
    fresh_total_bytes: int | None = Field(None, description="with since_version: the same flight's total_bytes for "
                                                            "a client holding nothing (the plan without "
                                                            "since_version), to compare with")
    path_wgs84: list[Vec3] | None = Field(None, description="the request's path as [lon, lat, alt] (degrees, "
                                                             "metres above the WGS 84 ellipsoid) when the map is "
                                                             "georeferenced; null otherwise")
    strategies: dict[StreamStrategy, int] | None = Field(
        None, description="bytes (gzip) of three ways of serving this path at the plan's lod: stream (this plan, "
                          "total_bytes), path_union (one GLB of the union of the visited cells' sets, each feature "
                          "at the finest level any of them wants, fetched before take-off: the lower bound of any "
                          "strategy up to per-file overhead) and whole_map (one GLB of every feature of the map, at "
                          "fine for lod auto, else at the forced lod); null where not priced")
    cheapest: StreamStrategy | None = Field(None, description="the strategy of fewest bytes (ties: stream, then "
                                                              "path_union, then whole_map); null where not priced")
