"""Navigation cells of a map: the list (with a bbox filter), locating a point, per-cell LOD and PVS."""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query

from schemas.cells import CellLocated, CellLod, CellPublic, CellPvs, CellsPublic, VisibleFeature
from schemas.errors import ErrorBody, InputError, NotFoundError
from server.dependencies import MapRow, StateDep
from tiles.pieces import piece_extras
from workers.navmap import LEVELS, NavMap

router = APIRouter(prefix="/api/maps/{map_id}/cells", tags=["cells"])
_ERRORS: dict[int | str, dict[str, Any]] = {400: {"model": ErrorBody}, 404: {"model": ErrorBody}, 409: {"model": ErrorBody}}

def _cell(nav: NavMap, cell_id: int):
    if not 0 <= cell_id < len(nav.cells):
        raise NotFoundError(f"cell {cell_id} does not exist: the map has cells 0..{len(nav.cells) - 1}",
                            code="cell_not_found", details={"cell_id": cell_id})
    return nav.cells[cell_id]


_NUMBER = r"\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*"
#: the bbox's form, in the OpenAPI document (checked by _bbox, which answers 400 ``invalid_bbox``)
BBOX_PATTERN = rf"^({_NUMBER}(,{_NUMBER}){{5}})?$"


def _bbox(text: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6 or not all(math.isfinite(x) for x in v) or any(v[i] > v[i + 3] for i in range(3)):
        raise InputError("bbox must be minx,miny,minz,maxx,maxy,maxz with each min at most its max",
                         code="invalid_bbox", details={"bbox": text})
    return np.array(v[:3]), np.array(v[3:])


@router.get("", response_model=CellsPublic, responses=_ERRORS)
def list_cells(row: MapRow, state: StateDep,
               bbox: Annotated[str | None, Query(
                   description="minx,miny,minz,maxx,maxy,maxz: cells intersecting it (empty: every cell)",
                   json_schema_extra={"pattern": BBOX_PATTERN})] = None
               ) -> CellsPublic:
    """The map's navigation cells; with ``bbox`` only those whose box intersects it (touching counts)."""
    nav = state.store.nav(row)
    cells = nav.cells
    if bbox:
        lo, hi = _bbox(bbox)
        cells = [c for c in cells if (c.min <= hi).all() and (c.max >= lo).all()]
    off = nav.pvs_offsets
    return CellsPublic(cells=[CellPublic(id=c.id, kind=c.kind, min=c.min.tolist(), max=c.max.tolist(),
                                         neighbors=c.neighbors, pvs_faces=int(off[c.id + 1] - off[c.id]))
                              for c in cells])


@router.get("/locate", response_model=CellLocated, responses=_ERRORS)
def locate_cell(row: MapRow, state: StateDep, x: float, y: float, z: float) -> CellLocated:
    """The cell holding the point (map-local metres); 404 ``no_cell`` when the point is in none
    (inside or near geometry, below the ground, above the ceiling)."""
    from workers.navcells import locate

    nav = state.store.nav(row)
    p = np.array([x, y, z])
    if not np.isfinite(p).all():
        raise InputError("x, y and z must be finite numbers", code="invalid_point")
    cid = locate(nav.cells, p)
    if cid is None:
        raise NotFoundError(f"no navigation cell holds ({x}, {y}, {z})", code="no_cell",
                            details={"point": [x, y, z]})
    return CellLocated(cell_id=cid)


@router.get("/{cell_id}/lod", response_model=CellLod, responses=_ERRORS)
def cell_lod(row: MapRow, state: StateDep, cell_id: int) -> CellLod:
    """Per feature potentially visible from the cell: its level of detail and the L(φ,d) maximum behind it."""
    from workers.lod import LodParams

    nav = state.store.nav(row)
    _cell(nav, cell_id)
    feats, lm, lev = nav.lod(cell_id)
    params = LodParams(**nav.params.get("lod", {}))
    return CellLod(cell_id=cell_id, levels=list(LEVELS), thresholds=[params.fine_l, params.medium_l],
                   features=[VisibleFeature(feature=int(f), lod=LEVELS[int(v)], l_max=float(x), **piece_extras(int(f)))
                             for f, x, v in zip(feats, lm, lev, strict=True)])


@router.get("/{cell_id}/pvs", response_model=CellPvs, responses=_ERRORS)
def cell_pvs(row: MapRow, state: StateDep, cell_id: int) -> CellPvs:
    """The fine triangles potentially visible from the cell, with L(φ,d) maximised over the cell."""
    from workers.lod import LodParams, l_max

    nav = state.store.nav(row)
    c = _cell(nav, cell_id)
    ids = nav.pvs(cell_id)
    feature = nav.feature
    lod_params = LodParams(**nav.params.get("lod", {}))
    if nav.face is not None:  # cut into pieces: the tiles' faces the PVS triangles were cut from
        lm = l_max(nav.tri[ids].astype(np.float64), c.min, c.max, lod_params)
        pairs = np.stack([feature[ids].astype(np.int64), nav.face[ids].astype(np.int64)], axis=1)
        uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
        best = np.full(len(uniq), -np.inf)
        np.maximum.at(best, inv.ravel(), lm)
        return CellPvs(cell_id=cell_id, feature=uniq[:, 0].tolist(), face=uniq[:, 1].tolist(),
                       l_max=[float(v) for v in best])
    # face index of each triangle inside its feature's fine mesh (triangles are stored feature by feature)
    first = np.zeros(len(feature), dtype=np.int64)
    if len(feature):
        starts = np.flatnonzero(np.r_[True, feature[1:] != feature[:-1]])
        first = np.repeat(starts, np.diff(np.r_[starts, len(feature)]))
    lm = l_max(nav.tri[ids].astype(np.float64), c.min, c.max, lod_params)
    return CellPvs(cell_id=cell_id, feature=feature[ids].tolist(), face=(ids - first[ids]).tolist(),
                   l_max=[float(v) for v in lm])
