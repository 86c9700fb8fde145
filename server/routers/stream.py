"""Stream plans: what flying a path costs in cell content, as the tile routes would serve it."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter

from schemas.errors import ErrorBody
from schemas.stream import StreamPlan, StreamPlanRequest
from server.dependencies import MapRow, StateDep
from server.navcontent import map_content
from workers.stream import IndexSizes, plan_stream, split_path

router = APIRouter(prefix="/api/maps/{map_id}", tags=["stream"])
_ERRORS = {401: {"model": ErrorBody}, 403: {"model": ErrorBody}, 404: {"model": ErrorBody},
           409: {"model": ErrorBody}, 422: {"model": ErrorBody}}


@router.post("/stream-plan", response_model=StreamPlan, responses=_ERRORS)
def stream_plan(body: StreamPlanRequest, row: MapRow, state: StateDep) -> StreamPlan:
    """The cells the path crosses (exact segment/box intersection) and the bytes sent on entering each.

    The first cell's GLB is fetched before take-off (``initial_bytes``); every later cell costs the delta
    GLB from the cell before it, or its whole cell GLB when the two are not neighbours. Bytes are the
    gzip sizes of the files the tile routes serve (``lod: auto``), or, for ``fine``, ``medium`` and
    ``coarse``, of the same files with every feature forced to that level (encoded once, cached).
    Stretches of the path in no cell are skipped and reported (``outside_m``, ``skipped_points``);
    a path that meets no cell is 422 ``path_outside_cells``.
    """
    content = map_content(row, state)
    split = split_path(content.lo, content.hi, np.asarray(body.path, dtype=np.float64))
    sizes = IndexSizes(content.index) if body.lod == "auto" else content.forced_sizes(body.lod)
    return StreamPlan.model_validate(plan_stream(split, sizes, body.speed_mps, lod=body.lod))
