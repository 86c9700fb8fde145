from __future__ import annotations

from typing import Literal, get_args

from pydantic import Field

from schemas.common import Integer, Vec3, WireModel

CellKind = Literal["ground", "aerial"]
LodLevel = Literal["fine", "medium", "coarse"]
#: the levels of detail, finest first: the one statement of their order (indices into it are level codes:
#: 0 fine, 1 medium, 2 coarse); a coarse-first order is this reversed
LOD_LEVELS: tuple[LodLevel, ...] = get_args(LodLevel)


class CellPublic(WireModel):
    """A navigation cell: an axis-aligned box of free space in the map-local frame."""

    id: int
    kind: CellKind = Field(description="ground: the band just above the ground surface; aerial: above it, up to the ceiling")
    min: Vec3
    max: Vec3
    neighbors: list[int] = Field(description="ids of the cells sharing a face of positive area with this one")
    pvs_faces: int = Field(description="fine triangles potentially visible from anywhere inside the cell")


class CellsPublic(WireModel):
    cells: list[CellPublic]


class CellLocated(WireModel):
    cell_id: int


class FeatureLod(WireModel):
    """A (feature, level of detail) item: a plane id (or ``-1 - i``: residual piece i) at one level.

    The feature is a plane id, or ``-1 - i`` for the i-th residual (non-planar) piece, as in the GLBs'
    node extras; on a map whose content is cut into pieces (``content.piece_m``), a piece id (at least
    2^24) for the piece of a plane in one grid square."""

    feature: Integer
    lod: LodLevel


class VisibleFeature(FeatureLod):
    """A feature visible from the cell, at the level the cell wants it."""

    l_max: float = Field(description="largest L(φ,d) = cos φ / d over the cell and the feature's visible triangles, 1/m")
    plane: int | None = Field(None, description="for a piece: the plane it is part of (as in its GLB node's extras)")
    piece: list[int] | None = Field(None, description="for a piece: its grid square [i, j] (x from i·piece_m, y from j·piece_m)")


class CellLod(WireModel):
    cell_id: int
    levels: list[LodLevel] = Field(description="the levels of detail, finest first")
    thresholds: list[float] = Field(description="l_max at or above thresholds[0] is fine, at or above thresholds[1] medium, else coarse (1/m)")
    features: list[VisibleFeature]


class CellPvs(WireModel):
    """The fine triangles potentially visible from the cell, each with its L(φ,d) maximum over the cell.

    Triangle ``i`` is face ``face[i]`` of feature ``feature[i]``'s fine mesh (the face order of the
    fine LOD in the tiles and, for a map not cut into pieces, of ``/tiles/{map_id}/cells/...`` content).
    On a map cut into pieces the features are planes and the faces those of the tiles; a face cut into
    several pieces is listed once, with the largest L of its parts.
    """

    cell_id: int
    feature: list[int]
    face: list[int]
    l_max: list[float]
