"""Planar features of a point cloud: unit normal, offset, inliers, concave outline with holes, area, RMS.

The algorithm (documented with its parameters in docs/planes.md):

1. **Voxels.** Points are binned into cubic voxels (edge tied to the point density); each voxel's
   points are fitted by PCA from bincount moments. A voxel is *planar* when its smallest standard
   deviation is within half the point-to-plane threshold and its points spread in two directions.
2. **Regions.** Planar voxels are grown into regions over the 26-neighbour graph: two neighbours
   join when their normals agree within ``angle_deg`` and each centroid lies within the threshold of
   the other's plane.
3. **Hypotheses.** A region whose voxels all agree with its least-squares plane is one hypothesis;
   otherwise (curved terrain, chained facets) RANSAC over the region's oriented voxel centroids
   extracts planes one by one until too little support is left.
4. **Merging.** Hypotheses of the same infinite plane are merged wherever they are: from the largest
   down, a hypothesis joins a larger one whose plane fits its points within half the threshold (RMS)
   and whose normal is within ``merge_angle_deg``; done again on the points after growing.
5. **Growing.** Each plane grows from its voxels over the 26-neighbour graph (two rings at once,
   then ring by ring): a voxel where at least half the points lie within the threshold (4σ) is claimed
   by the plane and passes the growth on; claimed voxels are closed to other planes, and planar
   voxels whose normal disagrees are never entered. The plane is refitted by least squares to the
   points within the threshold of every voxel it examined, and they are tested again. A point
   claimed by several planes goes to the nearest.
6. **Splitting.** Each plane's inliers are rasterised in its 2D frame at a cell tied to the point
   spacing (at most ``split_gap_m / 2``); every 8-connected component becomes a separate plane,
   refitted, filtered to the threshold, outlined (workers/outline.py) and kept when it has
   ``min_points`` inliers and ``min_area_m2`` of outline.
7. **Small objects.** Optionally, planes whose whole structure (the connected non-terrain points
   around them) has a footprint below ``min_object_m2`` are dropped as vehicles and street furniture.

Stages 1-6 are in workers/planes/regions.py, stage 7 in workers/planes/terrain.py, the shared moment
and fit helpers in workers/planes/fit.py and the entry point in workers/planes/extract.py.
Everything is vectorised over voxels and points; Python loops run over regions and planes only.
Deterministic for a given input and ``seed``.
"""

from workers.planes.extract import extract_planes
from workers.planes.model import LABEL_NONE, Plane, PlaneParams, PlaneSet

__all__ = ["LABEL_NONE", "Plane", "PlaneParams", "PlaneSet", "extract_planes"]
