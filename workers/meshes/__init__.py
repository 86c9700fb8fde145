"""Planar meshes at three levels of detail, a residual mesh of the non-planar points, a storage report.

Every plane's outline (with holes) becomes a triangle mesh lying exactly on the plane
(workers/meshes/planar.py):

- **fine**: the outline as given (exact duplicate and collinear vertices removed, which changes
  nothing), triangulated by a constrained Delaunay triangulation without Steiner points
  (workers/meshes/triangulate.py);
- **medium** and **coarse**: each ring simplified by topology-preserving Douglas-Peucker at the
  LOD's tolerance t (holes whose inscribed circle has a radius of at most t are dropped first;
  fine vertices are put back wherever an edge would pass farther than t from the vertices it
  replaces), then triangulated the same way (workers/meshes/simplify.py). The tolerance starts at
  the LOD's nominal value and moves only to meet the LOD's face budget: medium keeps about 50-250
  faces, coarse under 50 (see docs/meshes.md).

Simplification and triangulation happen in the plane's own 2D frame and vertices are mapped back
with ``origin + a·u + b·v``, so every vertex is on the plane (to rounding), every triangle is
counter-clockwise seen from the normal's side (face normal = plane normal) and none can fold over.
The Hausdorff distance of each LOD to the fine surface is measured in that 2D frame (both surfaces
lie in the same plane, so the 3D distance between their points is the in-plane distance;
workers/meshes/metrics.py).

Points on no plane become convex pieces (see :func:`residual_meshes`, workers/meshes/residual.py):
convex hulls of dense, connected clusters cut into cells, bounded by k-DOPs at coarser LODs.
:func:`storage_report` (workers/meshes/storage.py) weighs the cloud against each LOD's GLB.
"""

from workers.meshes.metrics import max_distance, point_triangle_distance, region_hausdorff, ring_hausdorff
from workers.meshes.model import (
    LODS,
    RESIDUAL_FEATURE,
    FeatureMesh,
    MeshParams,
    OutlinePlane,
    PlaneLike,
    Residual,
)
from workers.meshes.planar import feature_meshes, plane_frame, plane_meshes, truth_planes
from workers.meshes.residual import merge_meshes, residual_mesh, residual_meshes
from workers.meshes.simplify import clean_ring, face_count, outline_polygon, restore_bound
from workers.meshes.storage import storage_report
from workers.meshes.triangulate import triangulate

__all__ = [
    "LODS", "RESIDUAL_FEATURE", "FeatureMesh", "MeshParams", "OutlinePlane", "PlaneLike", "Residual",
    "clean_ring", "face_count", "feature_meshes", "max_distance", "merge_meshes", "outline_polygon",
    "plane_frame", "plane_meshes", "point_triangle_distance", "region_hausdorff", "residual_mesh",
    "residual_meshes", "restore_bound", "ring_hausdorff", "storage_report", "triangulate", "truth_planes",
]
