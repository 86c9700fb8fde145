"""Mission routes on a map's navigation cells, and the cells that see a point (docs/routes.md)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query

from schemas.errors import ErrorBody, NotFoundError, UnprocessableError
from schemas.routes import (
    Route,
    RouteCell,
    RouteFigures,
    RouteMetrics,
    RoutePoint,
    RouteRequest,
    RouteVantage,
    SeeEvent,
    SeenCell,
    SeePoint,
    VisibilityPublic,
)
from schemas.sensors import GeoPosition
from schemas.stream import StreamPlan
from server.dependencies import DbDep, MapRow, StateDep
from server.events.rows import COLUMNS, event_from_row
from server.geoframe import answer_wgs84, local_position, require_georef
from server.mapstore import MapContent, georef_of
from server.tileurls import TileUrls, plan_urls
from tiles.cells import LEVELS
from workers.routes import Vehicle, plan_route
from workers.stream import IndexSizes, plan_stream, price_strategies, split_path
from workers.visibility import Seen

router = APIRouter(prefix="/api/maps/{map_id}", tags=["routes"])
_ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorBody}, 403: {"model": ErrorBody},
                                            404: {"model": ErrorBody}, 409: {"model": ErrorBody},
                                            422: {"model": ErrorBody}}
#: the bound of a map-local coordinate a client sends (as schemas.common.LocalCoordinate)
_BOUND = 1e7


def _xyz(p: RoutePoint | GeoPosition, row, field: str) -> np.ndarray:
    """A request's point in the map-local frame: {x, y, z} as is, {lat, lon, alt} converted (a georeferenced
    map only, else 422 ``map_not_georeferenced``)."""
    q = local_position(require_georef(row, field), p) if isinstance(p, GeoPosition) else p
    return np.array([q.x, q.y, q.z], float)


def _seen(s: Seen) -> SeenCell:
    l_value = round(s.l_value, 6)
    return SeenCell(cell=s.cell, id=s.cell, distance_m=round(s.distance_m, 6), l_value=l_value, samples=s.samples,
                    l=l_value)


def _event_point(conn, row, event_id: str) -> np.ndarray:
    """The map-local position of an event of this map (a WGS 84 one converted when the map is georeferenced);
    404 ``event_not_found``, 422 when it has none here."""
    map_id = row["id"]
    r = conn.execute(f"SELECT {COLUMNS} FROM events WHERE id = ?", (event_id,)).fetchone()
    if r is None:
        raise NotFoundError(f"there is no event {event_id!r}; GET /api/events lists them", code="event_not_found",
                            details={"event_id": event_id})
    e = event_from_row(r)
    pos = e.position
    if pos is None:
        raise UnprocessableError(f"event {event_id!r} has no position (neither its report's nor its sensor's)",
                                 code="event_without_position", details={"event_id": event_id})
    georef = georef_of(row)
    if isinstance(pos, GeoPosition):
        if georef is None:
            raise UnprocessableError(f"event {event_id!r} has a WGS 84 position, not one in the frame of map "
                                     f"{map_id!r} (which is not georeferenced)",
                                     code="event_not_map_local", details={"event_id": event_id})
        return _xyz(pos, row, "goal.see_event")
    if e.map_id != map_id:
        raise UnprocessableError(f"event {event_id!r} is in the frame of map {e.map_id!r}, not {map_id!r}",
                                 code="event_other_map", details={"event_id": event_id, "map_id": e.map_id})
    return np.array([pos.x, pos.y, pos.z], float)


def _stream(content: MapContent, first: int, polyline: np.ndarray, speed_mps: float, urls: TileUrls,
            map_id: str) -> StreamPlan:
    """stream-plan's answer for the polyline (lod auto, deltas exact, the GLBs' URLs, and the up-front
    alternatives priced: ``strategies``, ``cheapest``); for a route of no length (the start already sees
    the goal point) the first cell's GLB alone, with no alternatives."""
    sizes = IndexSizes(content.index)
    if float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).sum()) <= 0:
        initial = int(sizes.cell(first))
        plan = {"cells": [first], "initial_bytes": initial, "transitions": [], "total_bytes": initial,
                "duration_s": 0.0, "mean_bandwidth_bps": 0.0, "lod": "auto", "speed_mps": float(speed_mps),
                "length_m": 0.0, "outside_m": 0.0, "skipped_points": 0}
    else:
        split = split_path(content.lo, content.hi, polyline)
        plan = plan_stream(split, sizes, speed_mps)
        price_strategies(plan, split, content.auto_sizes(), LEVELS.index("fine"))
    return StreamPlan.model_validate(plan_urls(urls, map_id, plan))


@router.post("/routes", response_model=Route, responses=_ERRORS)
def plan(body: RouteRequest, row: MapRow, state: StateDep, db: DbDep) -> Route:
    """The best route by ``objective`` (A* on the cell graph, docs/routes.md) from ``start`` to ``goal``.

    The polyline is string-pulled through the shared faces of consecutive cells; ``stream`` is what
    ``stream-plan`` answers for it; ``figures`` hold every objective's figures. A ``see`` or
    ``see_event`` goal plans to the nearest cell, by the objective, from which the point is potentially
    visible (GET visibility's cells). 422 with the reason: ``no_cell_at_point``, ``no_cell_in_band``,
    ``unreachable`` (separate components), ``clearance_unavailable``, ``not_visible`` (no cell sees the
    point); 404 ``event_not_found``; 422 ``event_without_position``, ``event_not_map_local``,
    ``event_other_map``.
    """
    graph, nav, content = state.store.route_graph(row)
    vehicle = Vehicle(band=body.vehicle.band, speed_mps=body.vehicle.speed_mps, clearance_m=body.vehicle.clearance_m)
    start: np.ndarray | int = (_xyz(body.start, row, "start") if isinstance(body.start, RoutePoint | GeoPosition)
                               else body.start.cell)
    goal: np.ndarray | int | list[int]
    seen: dict[int, Seen] = {}
    target: np.ndarray | None = None
    event_id: str | None = None
    if isinstance(body.goal, RoutePoint | GeoPosition):
        goal = _xyz(body.goal, row, "goal")
    elif isinstance(body.goal, RouteCell):
        goal = body.goal.cell
    else:
        if isinstance(body.goal, SeePoint):
            target = _xyz(body.goal.see, row, "goal.see")
        else:
            assert isinstance(body.goal, SeeEvent)
            event_id = body.goal.see_event
            target = _event_point(db, row, event_id)
        seen = {s.cell: s for s in state.store.visibility(row).point(target)}
        if not seen:
            raise UnprocessableError("no cell of the map sees the point (inside geometry, or enclosed)",
                                     code="not_visible", details={"point": target.tolist()})
        goal = sorted(seen)
    r = plan_route(graph, nav.cells, start, goal, body.objective, vehicle)
    polyline = r.polyline.round(6)  # as answered: the stream is stream-plan's for exactly these points
    stream = _stream(content, r.cells[0], polyline, vehicle.speed_mps, state.tile_urls, row["id"])
    f = r.figures
    figures = RouteFigures(length_m=f["length_m"], duration_s=f["duration_s"], bytes=stream.total_bytes,
                           worst_lambda_min=f["worst_min_eigen"], mean_lambda_min=f["mean_min_eigen"],
                           unobservable_cells=f["unobservable_cells"], least_clearance_m=f.get("clearance_m"))
    georef = georef_of(row)
    vantage = None
    if target is not None:
        s = seen[r.cells[-1]]
        vantage = RouteVantage(point=target.tolist(), cell=s.cell, distance_m=round(s.distance_m, 6),
                               l_value=round(s.l_value, 6), samples=s.samples, event_id=event_id,
                               point_wgs84=seen_wgs84[0] if (seen_wgs84 := answer_wgs84(georef, target)) else None)
    metrics = RouteMetrics(length_m=figures.length_m, bytes=figures.bytes, min_localizability=figures.worst_lambda_min,
                           min_clearance_m=figures.least_clearance_m)
    return Route(objective=body.objective, cells=r.cells, polyline=polyline.tolist(),
                 length_m=round(r.length_m, 6), duration_s=round(r.duration_s, 6), cost=round(r.cost, 6),
                 stream=stream, figures=figures, path=polyline.tolist(), bytes=figures.bytes, metrics=metrics,
                 vantage=vantage,
                 path_wgs84=answer_wgs84(georef, polyline))


_Coordinate = Annotated[float | None, Query(ge=-_BOUND, le=_BOUND, description="map-local metres")]


@router.get("/visibility", response_model=VisibilityPublic, responses=_ERRORS)
def visibility(row: MapRow, state: StateDep, x: _Coordinate = None, y: _Coordinate = None, z: _Coordinate = None,
               cell: Annotated[int | None, Query(ge=0, description="instead of x, y, z: who can see this cell")] = None
               ) -> VisibilityPublic:
    """The cells from which the point (``x``, ``y``, ``z``) is potentially visible, with the distance and the
    L(φ, d) at which each sees it (the inverse PVS, then an exact ray test from each candidate's 27
    samples); or, with ``cell``, the cells from which that cell is visible (its 8 inset corners and its
    centre). 422 ``invalid_visibility_query`` unless exactly one of a point (all three) or a cell is given;
    404 ``cell_not_found``."""
    point = (x, y, z)
    given = [v is not None for v in point]
    if (any(given) and not all(given)) or all(given) == (cell is not None):
        raise UnprocessableError("give a point (x, y and z) or a cell, not both", code="invalid_visibility_query",
                                 details={"x": x, "y": y, "z": z, "cell": cell})
    vis = state.store.visibility(row)
    if cell is not None:
        if cell >= len(vis.lo):
            raise NotFoundError(f"cell {cell} does not exist: the map has cells 0..{len(vis.lo) - 1}",
                                code="cell_not_found", details={"cell_id": cell})
        return VisibilityPublic(point=None, cell=cell, cells=[_seen(s) for s in vis.cell(cell)])
    p = np.array(point, float)
    return VisibilityPublic(point=p.tolist(), cells=[_seen(s) for s in vis.point(p)])
