"""Map updates (docs/updates.md): a new scan of part of a map builds a new, immutable version of it;
what changed between two versions, as JSON and as GeoJSON footprints."""

from __future__ import annotations

from typing import Literal

from pydantic import ConfigDict, Field

from schemas.common import WireModel

Change = Literal["kept", "moved", "reshaped", "removed", "new"]
CHANGES: tuple[Change, ...] = ("kept", "moved", "reshaped", "removed", "new")


class UpdateCreated(WireModel):
    job_id: str = Field(description="the update's job: GET /api/jobs/{job_id}")
    version: int = Field(description="the version the update builds; the map switches to it when the job succeeds")


class FeatureChange(WireModel):
    """One feature (a plane id) between two versions."""

    id: int
    change: Change
    moved_m: float | None = Field(None, description="moved: how far, m (over several versions: the sum of each "
                                                     "step's move, an upper bound of the net move)")


class Registration(WireModel):
    """How the update's scan was registered onto the map before comparing."""

    residual_m: float | None = Field(None, description="RMS point-to-plane distance of the unchanged part after ICP")
    planes_matched: int | None = Field(None, description="plane correspondences of the coarse (plane) step")
    points_used: int | None = Field(None, description="points of the unchanged part ICP ran on")

    model_config = ConfigDict(extra="allow")


class CellCounts(WireModel):
    total: int = Field(description="cells of version ``to``")
    changed: int = Field(description="cells of ``to`` whose content differs from ``from``'s (new cells included)")
    added: int = Field(0, description="cells ``to`` has beyond ``from``'s count")
    removed: int = Field(0, description="cells ``from`` has beyond ``to``'s count")

    model_config = ConfigDict(extra="allow")


class ChangeTotals(WireModel):
    kept: int = 0
    moved: int = 0
    reshaped: int = 0
    removed: int = 0
    new: int = 0

    model_config = ConfigDict(extra="allow")


class FreeSpace(WireModel):
    gained_m3: float = Field(0.0, description="free space the change opened (e.g. a building removed)")
    lost_m3: float = Field(0.0, description="free space the change closed (e.g. a building added)")

    model_config = ConfigDict(extra="allow")


class ChangeStep(WireModel):
    """One update of a span: the registration of its scan."""

    from_: int = Field(alias="from", serialization_alias="from")
    to: int
    transform: list[list[float]] = Field(description="4 x 4 rows: the step's scan (map-local) onto the map")
    registration: Registration | None = None

    model_config = ConfigDict(populate_by_name=True)


class ChangeReport(WireModel):
    """What changed from version ``from`` to version ``to`` (one update's ``update.json``, or several
    composed: see ``steps``)."""

    from_: int = Field(alias="from", serialization_alias="from", description="the earlier version")
    to: int = Field(description="the later version")
    transform: list[list[float]] = Field(
        description="4 x 4 rows taking the update's points, in the map-local frame, onto the map (the registration "
                    "that comes before comparing); over several versions, the last update's")
    registration: Registration | None = None
    features: list[FeatureChange] = Field(description="one per feature of from ∪ to, ascending id (kept ones "
                                                      "included; a feature both added and removed inside the "
                                                      "span is left out)")
    cells_changed: list[int] = Field(description="cell ids of ``to`` whose content differs from ``from``")
    cells: CellCounts | None = None
    totals: ChangeTotals
    free_space: FreeSpace | None = None
    timings_s: dict[str, float] = Field(default_factory=dict, description="what building the version(s) took")
    steps: list[ChangeStep] = Field(default_factory=list,
                                    description="the updates the span is made of, in order (one for adjacent "
                                                "versions)")

    model_config = ConfigDict(populate_by_name=True, extra="allow")


class FootprintGeometry(WireModel):
    type: Literal["Polygon"]
    coordinates: list[list[list[float]]] = Field(
        description="one closed ring, counter-clockwise: [x, y] map-local metres, or [lon, lat] (degrees) for a "
                    "georeferenced map")


class ChangeProperties(WireModel):
    id: int
    change: Change
    moved_m: float | None = None


class ChangeFeature(WireModel):
    type: Literal["Feature"]
    id: int
    geometry: FootprintGeometry | None = Field(description="the plane's footprint: the XY of its outline (a wall's "
                                                           "segment buffered to a thin polygon); for a removed "
                                                           "feature its outline in ``from``; null without a plane")
    properties: ChangeProperties


class ChangeFeatureCollection(WireModel):
    """GeoJSON (RFC 7946) of a change report; ``from``, ``to`` and ``frame`` are foreign members."""

    type: Literal["FeatureCollection"]
    features: list[ChangeFeature]
    from_: int = Field(alias="from", serialization_alias="from")
    to: int
    frame: Literal["map_local", "wgs84"] = Field(description="wgs84 for a georeferenced map (RFC 7946's CRS), "
                                                            "else map_local metres")

    model_config = ConfigDict(populate_by_name=True)
