from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import Bounds, Vec3, WireModel
from schemas.jobs import JobPublic
from schemas.stream import CellContentReport

MapState = Literal["processing", "ready", "failed"]
Units = Literal["m", "ft", "us-ft"]
UNIT_SCALES: dict[str, float] = {"m": 1.0, "ft": 0.3048, "us-ft": 1200.0 / 3937.0}


class FaceCounts(WireModel):
    fine: int | None = None
    medium: int | None = None
    coarse: int | None = None


class CloudStorage(WireModel):
    points: int
    bytes: int = Field(description="the prepared cloud: float32 positions (+ RGB bytes)")


class LodStorage(WireModel):
    features: int = Field(description="planar features with a mesh at this LOD")
    vertices: int
    faces: int
    residual_faces: int = Field(description="faces of the non-planar (residual) pieces, included in faces")
    bytes: int = Field(description="one GLB holding every mesh of this LOD")
    gzip_bytes: int = Field(description="that GLB as served with Content-Encoding: gzip")
    planar_bytes: int = Field(description="the GLB of the planar features alone")
    reduction: float | None = Field(description="cloud bytes / GLB bytes")
    max_hausdorff_m: float = Field(description="largest Hausdorff distance of a feature to its fine surface")


class LodsStorage(WireModel):
    fine: LodStorage
    medium: LodStorage
    coarse: LodStorage


class ResidualStorage(WireModel):
    points: int = Field(description="points on no plane")
    meshed_points: int = Field(description="of those, inside a residual piece")
    dropped_points: int = Field(description="isolated points and clusters too small to mesh")
    pieces: int


class StorageReport(WireModel):
    """The cloud against the planar meshes of each LOD (the dissertation's Table 5.1)."""

    cloud: CloudStorage
    lods: LodsStorage
    residual: ResidualStorage | None = None


class NavReport(WireModel):
    """What the navigation stages built."""

    cells: int
    triangles: int = Field(description="fine triangles the PVS were computed over")
    rays: int = Field(description="rays cast for all PVS")
    kinds: dict[str, int] = Field(description="cells per kind")
    mean_pvs_faces: float
    content: CellContentReport | None = Field(None, description="the cell and delta GLBs (absent for maps "
                                                                "built before the content stage existed)")


class MapReport(WireModel):
    """What the map's build measured."""

    timings_s: dict[str, float] = Field(description="wall seconds per pipeline stage")
    points_on_planes: int = Field(description="points assigned to a planar feature")
    storage: StorageReport | None = None
    nav: NavReport | None = None


class MapCreated(WireModel):
    map_id: str
    job_id: str


class MapVersion(WireModel):
    """One version of a map (docs/updates.md): version 1 is its build, each later one an update."""

    version: int
    created_at: str
    job_id: str | None = Field(None, description="the job that built it")
    base: int | None = Field(None, description="the version the update started from (null for version 1)")
    totals: dict[str, int] | None = Field(None, description="features kept, moved, reshaped, removed, new against base")
    cells_changed: int | None = Field(None, description="cells whose content differs from base's")


class MapPublic(WireModel):
    id: str
    name: str
    state: MapState
    created_at: str
    source_format: str = Field(description="las, laz, ply, pcd, xyz, csv or npy")
    source_bytes: int
    units: Units = Field(description="units of the uploaded coordinates")
    unit_scale: float = Field(description="metres per input unit: local = input * unit_scale - origin")
    origin: Vec3
    bounds: Bounds = Field(description="axis-aligned bounds of the points in the map-local frame")
    points: int = Field(description="points kept from the upload")
    dropped_points: int = Field(0, description="points of the upload without a return (NaN in organised clouds)")
    planes: int | None = Field(None, description="planar features, once extracted")
    cells: int | None = Field(None, description="navigation cells, once decomposed")
    faces: FaceCounts = Field(default_factory=FaceCounts)
    tileset_url: str | None = Field(None, description="the map's 3D Tiles 1.1 tileset, once built (a token URL "
                                                      "when the server signs tile URLs: docs/scaling.md)")
    tileset_bytes: int | None = None
    report: MapReport | None = Field(None, description="what the build measured, once built")
    job: JobPublic | None = Field(None, description="the map's latest job")
    crs: str | None = Field(None, description="a georeferenced map's CRS: EPSG:n, or WKT2 for a CRS without "
                                              "an EPSG code; null for a map that is not georeferenced")
    crs_name: str | None = Field(None, description="the CRS's name, e.g. Amersfoort / RD New")
    origin_wgs84: list[float] | None = Field(
        None, min_length=3, max_length=3,
        description="[lon_deg, lat_deg, h] of the local frame's origin (WGS 84, h: metres above the ellipsoid)")
    vertical_unit_scale: float | None = Field(
        None, description="metres per input unit of z, when it differs from unit_scale (a CRS whose vertical "
                          "unit is not its horizontal one): local z = input z * vertical_unit_scale - origin z")
    ecef_transform: list[float] | None = Field(
        None, min_length=16, max_length=16,
        description="the tileset root's transform: 16 numbers, a column-major 4 x 4 matrix taking map-local "
                    "metres to ECEF (EPSG:4978), fitted to pyproj over the map's bounds")
    ecef_residual_m: float | None = Field(
        None, description="the largest distance between ecef_transform and pyproj over the map's bounds, m")
    version: int = Field(1, description="the version the map serves now (docs/updates.md)")
    versions: list[MapVersion] = Field(default_factory=list,
                                       description="every version of the map, oldest first (version 1: its build)")


class MapsPublic(WireModel):
    maps: list[MapPublic]
