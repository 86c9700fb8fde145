"""Stream plans: what flying a path costs in cell content, as the tile routes would serve it; and the
missing items of a cell for a client that keeps what it received."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool

from schemas.errors import ErrorBody, UnprocessableError
from schemas.stream import MissingRequest, StreamPlan, StreamPlanRequest
from server.conditional import negotiate
from server.dependencies import MapRow, StateDep
from server.geoframe import answer_wgs84, require_georef, to_local
from server.mapstore import georef_of
from server.navcontent import MEDIA_TYPE
from server.tileurls import plan_urls
from tiles.cells import LEVELS, finest_set, missing_set, route_levels
from tiles.compress import ENCODERS, gzip_bytes
from workers.stream import IndexSizes, Sizes, plan_stream, price_strategies, split_path

router = APIRouter(prefix="/api/maps/{map_id}", tags=["stream"])
_ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorBody}, 403: {"model": ErrorBody}, 404: {"model": ErrorBody},
           409: {"model": ErrorBody}, 422: {"model": ErrorBody}}


@router.post("/stream-plan", response_model=StreamPlan, responses=_ERRORS)
def stream_plan(body: StreamPlanRequest, row: MapRow, state: StateDep) -> StreamPlan:
    """The cells the path crosses (exact segment/box intersection) and the bytes sent on entering each.

    The first cell's GLB is fetched before take-off (``initial_bytes``); every later cell costs the delta
    GLB from the cell before it, or its whole cell GLB when the two are not neighbours. Bytes are the
    gzip sizes of the files the tile routes serve (``lod: auto``), or, for ``fine``, ``medium`` and
    ``coarse``, of the same files with every feature forced to that level (encoded once, cached).
    ``deltas: upgrade`` prices the upgrade GLBs instead (only what the cell before does not cover: a finer
    level held is kept); ``deltas: cached`` a client that keeps everything it received, each transition
    being the missing route's answer for what it holds then; with ``lookahead_s`` that answer also covers
    the cells entered within that many seconds (``ahead``, ``initial_ahead``), and with ``refill_s`` the client
    downloads only when its buffer covers less than that many seconds ahead (``held`` transitions between). Stretches of the path in no cell are skipped
    and reported (``outside_m``, ``skipped_points``); a path that meets no cell is 422 ``path_outside_cells``.
    With ``lod: auto`` each GLB's URL comes along (``initial_url``, each transition's ``url``): token URLs on
    the public tile base when the server signs tile URLs (``urls_expire_at``), else paths to fetch with a key.
    With ``frame: wgs84`` the path is [lon, lat, alt] (a georeferenced map only, else 422
    ``map_not_georeferenced``), converted to the map-local frame first; a georeferenced map's answer
    adds the path in WGS 84 (``path_wgs84``). ``strategies`` prices the same path two more ways, at the
    plan's lod, both fetched before take-off: ``whole_map`` (every feature of the map; fine for lod auto)
    and ``path_union`` (the union of the visited cells' sets, each feature at the finest level the path
    wants: the lower bound); ``cheapest`` names the one of fewest bytes.
    """
    georef = require_georef(row, "frame") if body.frame == "wgs84" else georef_of(row)
    path = np.asarray(body.path, dtype=np.float64)
    path_wgs84 = None
    if georef is not None:
        if body.frame == "wgs84":
            path_wgs84 = [[float(v) for v in p] for p in body.path]
            path = to_local(georef, path)
        else:
            path_wgs84 = answer_wgs84(georef, path)
    content = state.store.content(row)
    split = split_path(content.lo, content.hi, path)
    if body.since_version is not None:
        return _since_plan(body, row, state, content, split, path_wgs84)
    sizes: Sizes
    encoded = content.auto_sizes() if body.lod == "auto" else content.forced_sizes(body.lod)
    sizes = IndexSizes(content.index) if body.lod == "auto" and body.deltas in ("exact", "upgrade") else encoded
    raw = plan_stream(split, sizes, body.speed_mps, lod=body.lod, deltas=body.deltas, lookahead_s=body.lookahead_s,
                      refill_s=body.refill_s)
    price_strategies(raw, split, encoded, LEVELS.index("fine" if body.lod == "auto" else body.lod))
    plan = StreamPlan.model_validate(plan_urls(state.tile_urls, row["id"], raw))
    plan.path_wgs84 = path_wgs84
    return plan


def _since_plan(body: StreamPlanRequest, row, state, content, split, path_wgs84) -> StreamPlan:
    """The plan of a client holding ``since_version``'s content of every cell of the path (docs/updates.md),
    with the same flight's plan for a client holding nothing (``fresh_total_bytes``) beside it."""
    from server.updates import require_since, since_sizes

    since = int(body.since_version)  # type: ignore[arg-type]
    with state.db.connect() as conn:
        require_since(conn, row, since)
    fresh = plan_stream(split, IndexSizes(content.index), body.speed_mps, lod="auto")
    plan = plan_stream(split, IndexSizes(content.index), body.speed_mps, lod="auto",
                       since=since_sizes(state.store, row, content, since))
    plan["fresh_total_bytes"] = fresh["total_bytes"]
    plan = plan_urls(state.tile_urls, row["id"], plan)
    token = state.tile_urls.map_token(row["id"])

    def url(cell: int) -> str:
        base = state.tile_urls.url(row["id"], f"cells/{cell}.glb", token)
        return f"{base}{'&' if '?' in base else '?'}since={since}"

    plan["initial_url"] = url(plan["cells"][0])
    for t in plan["transitions"]:
        t["url"] = url(t["to"]) if t["bytes"] else None
    if token is not None:
        from server.tileurls import expires_at

        plan["urls_expire_at"] = expires_at(token.expires)
    out = StreamPlan.model_validate(plan)
    out.path_wgs84 = path_wgs84
    return out


def _set_key(items) -> bytes:
    """A digest of a (features, levels) item set, for the answer cache."""
    features, levels = (np.ascontiguousarray(a) for a in items)
    order = np.lexsort((levels, features))
    h = hashlib.blake2b(digest_size=16)
    h.update(features[order].astype(np.int64).tobytes())
    h.update(levels[order].astype(np.uint8).tobytes())
    return h.digest()


_MISSING_RESPONSES: dict[int | str, dict[str, Any]] = {200: {"content": {MEDIA_TYPE: {}}, "description": "the GLB (Content-Encoding as negotiated)"},
                      **_ERRORS}


@router.post("/cells/{cell_id}/missing", response_class=Response, responses=_MISSING_RESPONSES)
async def missing_items(cell_id: int, body: MissingRequest, row: MapRow, state: StateDep, request: Request) -> Response:
    """The items of cell ``cell_id``'s set that a client holding ``body`` does not cover (no held level of the
    feature at the cell's level or finer), as a GLB like the cell and delta GLBs (one node per item with
    ``extras: {"feature", "lod"}``). So held ∪ answer covers the cell: a client that keeps everything it
    received downloads each (feature, level) at most once per flight. ``ahead``: cells the client enters
    next, covered by the answer too, each feature at the finest level any of the cells wants (what
    stream plans with ``lookahead_s`` count). ``route``: cells the client passes later on a route it knows;
    each item of the answer comes at the finest level any of them wants too (what stream plans with
    ``deltas: planned`` count). Encoded on demand (the server keeps recent answers by their
    item set; HTTP caches may not: ``Cache-Control: no-store``); gzip is byte for byte what stream plans
    with ``deltas: cached`` count."""
    if body.items is not None:
        features, lods = [i.feature for i in body.items], [i.lod for i in body.items]
    else:  # the parallel arrays (the schema's validator saw both)
        features, lods = body.features or [], body.lods or []
        if len(features) != len(lods):
            raise UnprocessableError("features and lods need one entry per held item", code="invalid_held_set",
                                     details={"features": len(features), "lods": len(lods)})
    content = await run_in_threadpool(state.store.content, row)
    content.cell(cell_id)
    for name, cells in (("ahead", body.ahead), ("route", body.route)):
        unknown = sorted({c for c in cells if not 0 <= c < len(content.index.cells)})
        if unknown:
            raise UnprocessableError(f"{name} names cells the map does not have (it has 0..{len(content.index.cells) - 1})",
                                     code=f"invalid_{name}", details={"cells": unknown[:20]})
    held = (np.asarray(features, np.int64), np.asarray([LEVELS.index(x) for x in lods], np.uint8))
    coding = negotiate(request.headers.get("accept-encoding"))
    answers = state.store.answers

    def encode() -> bytes:
        sizes = content.auto_sizes()
        window = finest_set([sizes.sets[c] for c in [cell_id, *body.ahead]])
        wanted = missing_set(held, route_levels(window, [sizes.sets[c] for c in body.route]))
        key = (content.version, coding, _set_key(wanted))
        hit = answers.get(key)
        if hit is not None:
            return hit
        data = sizes.encoder.glb(wanted)
        if coding == "gzip":
            data = gzip_bytes(data)
        elif coding != "identity":
            data = ENCODERS[coding](data)
        return answers.put(key, data)

    data = await run_in_threadpool(encode)
    headers = {"Cache-Control": "no-store", "Vary": "Accept-Encoding"}
    if coding != "identity":
        headers["Content-Encoding"] = coding
    return Response(data, media_type=MEDIA_TYPE, headers=headers)
