from __future__ import annotations

from pydantic import Field

from schemas.common import Vec3, WireModel


class PlanePublic(WireModel):
    """A planar feature: ``normal · p + offset = 0`` in the map-local frame; descriptor D = [normal, offset, inliers]."""

    id: int
    normal: Vec3 = Field(description="unit normal (upward for non-vertical planes)")
    offset: float
    inliers: int = Field(description="points supporting the plane")
    area: float = Field(description="area of the support outline minus its holes, m²")
    rms: float = Field(description="RMS point-to-plane distance of the inliers, m")
    boundary: list[Vec3] = Field(description="outline of the plane's support, in order (counter-clockwise seen from the normal)")
    holes: list[list[Vec3]] = Field(default_factory=list, description="holes of the support, each a clockwise ring")


class PlanesPublic(WireModel):
    planes: list[PlanePublic]
