"""What the mesh stages read and write: the LOD names, the parameters, a plane's outline, the meshes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from schemas.cells import LOD_LEVELS
from schemas.errors import InputError

LODS = LOD_LEVELS  # the mesh LODs, finest first (one definition: schemas.cells)
RESIDUAL_FEATURE = -1


class PlaneLike(Protocol):
    """What :func:`plane_meshes` reads of a plane (e.g. ``workers.planes.Plane``)."""

    @property
    def id(self) -> int: ...

    @property
    def normal(self) -> np.ndarray: ...

    @property
    def offset(self) -> float: ...

    @property
    def boundary(self) -> np.ndarray: ...

    @property
    def holes(self) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class OutlinePlane:
    """A plane given by its outline: the fields of :class:`PlaneLike` (e.g. from the demo city's truth)."""

    id: int
    normal: np.ndarray
    offset: float
    boundary: np.ndarray
    holes: list[np.ndarray]
    area: float = 0.0


@dataclass(frozen=True)
class MeshParams:
    """How meshes are simplified and measured. Lengths in metres.

    medium_tol_m, coarse_tol_m: nominal Douglas-Peucker tolerance of each LOD (its error bound).
    medium_faces: the medium LOD's face range; the tolerance is lowered (never below 0) until a
        feature keeps at least ``min(lower, fine faces)`` faces, or raised until it has at most ``upper``.
    coarse_max_faces: the coarse LOD's face budget (the tolerance is raised until it is met).
    max_tol_factor: a budget may raise a tolerance up to this multiple of its nominal value.
    search_steps: bisection steps of that tolerance search.
    sample_step_frac, min_sample_step_m: the Hausdorff distances sample boundaries every
        ``max(min_sample_step_m, sample_step_frac · tolerance)``.
    residual_voxel_m: voxel edge used to cluster the non-planar points; doubled (up to
        ``residual_max_voxel_m``) while the median point lies in a voxel with fewer than
        ``2 · residual_min_voxel_points`` points (sparse aerial surveys).
    residual_min_voxel_points: a voxel with fewer points is empty (isolated outliers vanish).
    residual_min_cluster_points: a 26-connected cluster of voxels with fewer points is dropped.
    residual_piece_m: clusters are cut into square cells of this size (xy) before taking hulls, so
        no hull bridges more than one cell.
    """

    medium_tol_m: float = 0.10
    coarse_tol_m: float = 0.50
    medium_faces: tuple[int, int] = (50, 250)
    coarse_max_faces: int = 49
    max_tol_factor: float = 4.0
    search_steps: int = 10
    sample_step_frac: float = 0.25
    min_sample_step_m: float = 0.005
    residual_voxel_m: float = 1.0
    residual_max_voxel_m: float = 4.0
    residual_min_voxel_points: int = 3
    residual_min_cluster_points: int = 20
    residual_piece_m: float = 8.0


@dataclass(frozen=True)
class FeatureMesh:
    """One feature at one LOD.

    vertices: (V, 3) float64 map-local metres; faces: (F, 3) int32 vertex indices, counter-clockwise
    seen from the plane normal's side. hausdorff_m: symmetric Hausdorff distance of this surface to
    the feature's fine surface (0 for fine). outline_error_m: largest Hausdorff distance between a
    ring of this LOD and the fine ring it simplifies. tolerance_m: the simplification tolerance used,
    a bound on both. For the residual (feature -1) the distances are between convex bodies.
    """

    feature: int
    lod: str
    vertices: np.ndarray
    faces: np.ndarray
    hausdorff_m: float
    outline_error_m: float
    tolerance_m: float = 0.0


@dataclass(frozen=True)
class Residual:
    """The non-planar points as convex pieces.

    pieces: one ``{lod: FeatureMesh}`` per piece (feature ``-1 - i`` for piece i). points: points given;
    meshed_points: points inside a piece; dropped_points: the rest (isolated points, clusters
    under ``residual_min_cluster_points``, flat pieces without volume).
    """

    pieces: list[dict[str, FeatureMesh]]
    points: int
    meshed_points: int
    dropped_points: int


def check_params(p: MeshParams) -> None:
    lo, hi = p.medium_faces
    problems = {}
    if not (0 < p.medium_tol_m <= p.coarse_tol_m):
        problems["tolerances"] = "need 0 < medium_tol_m <= coarse_tol_m"
    if not (1 <= lo <= hi) or p.coarse_max_faces < 1:
        problems["faces"] = "need 1 <= medium_faces[0] <= medium_faces[1] and coarse_max_faces >= 1"
    if p.max_tol_factor < 1 or p.search_steps < 1:
        problems["search"] = "need max_tol_factor >= 1 and search_steps >= 1"
    if p.sample_step_frac <= 0:
        problems["sampling"] = "sample_step_frac must be positive"
    if p.min_sample_step_m <= 0 or not (0 < p.residual_voxel_m <= p.residual_max_voxel_m <= p.residual_piece_m):
        problems["residual"] = ("need min_sample_step_m > 0 and "
                                "0 < residual_voxel_m <= residual_max_voxel_m <= residual_piece_m")
    if p.residual_min_voxel_points < 1 or p.residual_min_cluster_points < 4:
        problems["residual_counts"] = "need residual_min_voxel_points >= 1 and residual_min_cluster_points >= 4"
    if problems:
        raise InputError("mesh parameters are inconsistent; fix the named fields", code="invalid_mesh_params",
                         details=problems)
