"""What plane extraction is told and what it returns: the parameters, a plane, the set of planes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LABEL_NONE = -1


@dataclass(frozen=True)
class PlaneParams:
    """How planes are found. Lengths in metres, angles in degrees.

    sigma_m: sensor noise σ along the surface normal.
    threshold_m: point-to-plane inlier distance; None means 4σ (0.2 m for σ = 5 cm).
    min_points: fewest inliers a plane may have.
    min_area_m2: smallest outline area a plane may have.
    angle_deg: largest normal angle between neighbouring voxels grown into one region, and between a
        voxel and a plane for the voxel to count as that plane's support.
    merge_angle_deg: largest normal angle between a hypothesis and the plane of a larger one it may join
        (it joins when its points fit that plane within half the threshold, RMS).
    voxel_m: voxel edge; None picks it from the density (about ``voxel_points`` points in the 3×3×3
        neighbourhood of a surface voxel, where its local plane is fitted).
    voxel_points: the wanted points per voxel neighbourhood when ``voxel_m`` is None.
    max_voxels: when ``voxel_m`` is None, the voxel edge also grows until the surface needs at most
        about this many voxels (dense clouds: speed, at no loss while the edge stays small).
    voxel_range_m: the (smallest, largest) voxel edge chosen automatically.
    split_gap_m: coplanar supports separated by a gap at least this wide become separate planes
        (the raster cell is at most half of it; with sparser points the cell follows the spacing).
    ransac_samples: hypotheses tried per extracted plane when a region has to be split by RANSAC.
    min_object_m2: planes whose structure (the connected points off the terrain planes around them)
        has a footprint below this are dropped as vehicles or street furniture; 0 keeps everything.
    max_object_height_m: only structures no taller than this above the terrain can be dropped so.
    seed: seed of the RANSAC sampler.
    """

    sigma_m: float = 0.05
    threshold_m: float | None = None
    min_points: int = 30
    min_area_m2: float = 1.0
    angle_deg: float = 10.0
    merge_angle_deg: float = 10.0
    voxel_m: float | None = None
    voxel_points: float = 30.0
    max_voxels: int = 250_000
    voxel_range_m: tuple[float, float] = (0.25, 1.0)
    split_gap_m: float = 1.0
    ransac_samples: int = 64
    min_object_m2: float = 40.0
    max_object_height_m: float = 4.0
    seed: int = 0

    @property
    def threshold(self) -> float:
        return 4.0 * self.sigma_m if self.threshold_m is None else float(self.threshold_m)


@dataclass(frozen=True)
class Plane:
    """One planar feature. ``normal · p + offset = 0``, ``|normal| = 1`` (upward for non-vertical planes).

    inliers: number of points; point_indices: (inliers,) int64 indices into the input cloud.
    boundary: (K, 3) outer outline on the plane, counter-clockwise seen from the normal side.
    holes: (H, 3) rings on the plane, clockwise. area: outline area minus holes (m²).
    rms: RMS point-to-plane distance of the inliers (m).
    """

    id: int
    normal: np.ndarray
    offset: float
    inliers: int
    area: float
    boundary: np.ndarray
    holes: list[np.ndarray]
    rms: float
    point_indices: np.ndarray


@dataclass(frozen=True)
class PlaneSet:
    """planes sorted by inliers (ids 0..P-1); labels (N,) int32 plane id or -1; timings: seconds per stage."""

    planes: list[Plane]
    labels: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    voxel_m: float = 0.0


@dataclass
class Piece:
    """One connected, refitted and outlined support of a plane (map-working frame, before numbering)."""

    idx: np.ndarray  # (M,) point indices
    normal: np.ndarray
    offset: float
    rms: float
    area: float
    boundary: np.ndarray
    holes: list[np.ndarray]
