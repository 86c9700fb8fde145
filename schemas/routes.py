"""Mission routes on a map's navigation cells and the cells that see a point (docs/routes.md)."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import Field

from schemas.cells import CellKind
from schemas.common import Integer, LocalCoordinate, Number, Vec3, WireModel
from schemas.sensors import GeoPosition
from schemas.stream import StreamPlan

RouteObjective = Literal["shortest", "least_data", "localizable", "safest"]
ROUTE_OBJECTIVES: tuple[RouteObjective, ...] = get_args(RouteObjective)


class RoutePoint(WireModel):
    """A point in the map-local frame, metres (z up)."""

    x: LocalCoordinate
    y: LocalCoordinate
    z: LocalCoordinate


class RouteCell(WireModel):
    """A navigation cell by its id: the route starts or ends at its centre."""

    cell: Integer = Field(ge=0, description="a cell id (GET /api/maps/{map_id}/cells)")


class SeePoint(WireModel):
    """Goal: the nearest cell, by the objective, from which the point is potentially visible."""

    see: RoutePoint | GeoPosition = Field(description="{x, y, z} map-local, or {lat, lon, alt} WGS 84 on a "
                                                     "georeferenced map")


class SeeEvent(WireModel):
    """Goal: the nearest cell, by the objective, that sees where an event of this map happened."""

    see_event: str = Field(min_length=1, max_length=200, description="an event id (GET /api/events) with a "
                                                                     "map-local position in this map, or a WGS 84 "
                                                                     "one when the map is georeferenced")


RouteStart = RoutePoint | GeoPosition | RouteCell
RouteGoal = RoutePoint | GeoPosition | RouteCell | SeePoint | SeeEvent
"""A point is ``{x, y, z}`` in the map-local frame or ``{lat, lon, alt}`` in WGS 84 (degrees, metres above
the ellipsoid; georeferenced maps only, else 422 ``map_not_georeferenced``), as sensor positions are."""


class RouteVehicle(WireModel):
    """What flies or drives the route."""

    band: CellKind = Field("aerial", description="the cells it may use: ground, only ground cells; aerial, "
                                                "every cell")
    speed_mps: Number = Field(5.0, gt=0, le=500, description="speed along the route, m/s")
    clearance_m: Number = Field(0.0, ge=0, le=1000,
                                description="distance to keep from every surface, m: at most the clearance "
                                            "the map's cells were cut with (more is 422 clearance_unavailable)")


class RouteRequest(WireModel):
    """From a start to a goal by one objective."""

    start: RouteStart = Field(description="a point {x, y, z} (or {lat, lon, alt}) or a cell {cell}")
    goal: RouteGoal = Field(description="a point {x, y, z} (or {lat, lon, alt}), a cell {cell}, a point to see "
                                        "{see: {x, y, z} or {lat, lon, alt}} or an event to see {see_event: id}")
    vehicle: RouteVehicle = Field(default_factory=RouteVehicle)
    objective: RouteObjective = Field("shortest", description="the edge cost minimised (docs/routes.md)")


class RouteFigures(WireModel):
    """Every objective's figures for one route, so routes by different objectives compare."""

    length_m: float = Field(description="polyline length, m")
    duration_s: float = Field(description="length_m / the vehicle's speed_mps, s")
    bytes: int = Field(description="what a client streams along it (the stream plan's total_bytes, gzip)")
    worst_lambda_min: float = Field(description="the least, over the route's cells, of the smallest eigenvalue of "
                                                "the plane information Σ n nᵀ of the planes in the cell's PVS")
    mean_lambda_min: float = Field(description="its mean over the route's cells")
    unobservable_cells: int = Field(description="route cells with an axis their visible planes do not fix "
                                                "(an eigenvalue below 1)")
    least_clearance_m: float | None = Field(description="the least distance from the polyline (sampled every "
                                                        "0.25 m) to a triangle of the map; null without triangles")


class RouteMetrics(WireModel):
    """The figures CONTRACT.md names for a route (a subset of ``figures``, under the contract's names)."""

    length_m: float = Field(description="path length, m")
    bytes: int = Field(description="what a client streams along it (gzip)")
    min_localizability: float = Field(description="figures.worst_lambda_min: the least plane information "
                                                  "eigenvalue over the route's cells")
    min_clearance_m: float | None = Field(description="figures.least_clearance_m")


class RouteVantage(WireModel):
    """For a see goal: the point seen and the route's last cell, which sees it."""

    point: Vec3 = Field(description="the point seen, map-local metres")
    cell: int = Field(description="the seeing cell (the route's last)")
    distance_m: float = Field(description="least distance from a seeing sample of the cell to the point")
    l_value: float = Field(description="largest L = cos φ / d over the cell's seeing samples")
    samples: int = Field(description="how many of the cell's 27 samples see the point")
    event_id: str | None = Field(None, description="the event seen (see_event goals)")
    point_wgs84: Vec3 | None = Field(None, description="the point seen as [lon, lat, alt] when the map is "
                                                        "georeferenced")


class Route(WireModel):
    """The best route by ``objective`` from the start to the goal."""

    objective: RouteObjective
    cells: list[int] = Field(description="the cells crossed, in order")
    polyline: list[Vec3] = Field(description="the string-pulled path through the cells' shared faces, map-local m")
    length_m: float
    duration_s: float
    cost: float = Field(description="the objective's graph cost of the cell path")
    stream: StreamPlan = Field(description="what streaming the map along the polyline costs (stream-plan's "
                                           "answer for it: lod auto, deltas exact)")
    figures: RouteFigures
    path: list[Vec3] = Field(description="the same points as ``polyline`` (CONTRACT.md's name)")
    bytes: int = Field(description="figures.bytes: what a client streams along the route (gzip)")
    metrics: RouteMetrics = Field(description="CONTRACT.md's figures of the route")
    vantage: RouteVantage | None = Field(None, description="for see and see_event goals")
    path_wgs84: list[Vec3] | None = Field(None, description="the polyline as [lon, lat, alt] (degrees, metres "
                                                             "above the WGS 84 ellipsoid) when the map is "
                                                             "georeferenced; null otherwise")


class SeenCell(WireModel):
    """A cell from which the point is potentially visible."""

    cell: int
    id: int = Field(description="the same as ``cell`` (CONTRACT.md's name)")
    distance_m: float = Field(description="least distance from a seeing sample of the cell, m")
    l_value: float = Field(description="largest L = cos φ / d over its seeing samples (φ against the normal of "
                                       "the triangle the point lies on; φ = 0 for a point in the air)")
    samples: int = Field(description="how many of the cell's 27 samples (3 × 3 × 3 at 10, 50, 90 %) see it")
    l: float = Field(description="the same as ``l_value`` (CONTRACT.md's name)")  # noqa: E741


class VisibilityPublic(WireModel):
    """The cells that potentially see a point, or a cell (``cell``: who can see it)."""

    point: Vec3 | None = Field(description="the point queried; null for a cell query")
    cell: int | None = Field(None, description="the cell queried (its 8 inset corners and centre); null for a point")
    cells: list[SeenCell] = Field(description="the seeing cells, by id")
