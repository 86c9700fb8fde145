"""What the inspector reads of a map directory: which directory a ``navtiles inspect`` target names,
and the navigation map, meshes and LOD parameters it shows (read once, when the inspector starts)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.mapstore import resolve_map_dir
from workers.lod import LodParams
from workers.navmap import NavMap, load_nav
from workers.pipeline import load_meshes

__all__ = ["InspectedMap", "load_map", "resolve_map_dir", "scene_bounds"]


@dataclass(frozen=True, eq=False)
class InspectedMap:
    """A map directory's layers as the inspector shows them (the point cloud is read apart: the scene
    keeps only its subsample).

    nav: the cells, PVS and per-cell LOD; meshes: LOD → feature → (vertices, faces); lod_params: the
    parameters the map's LOD was computed with; l_top: the top of the L colour scale, 1/m; kinds, lo,
    hi: each cell's kind and (N, 3) box corners.
    """

    dir: Path
    nav: NavMap
    meshes: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]
    lod_params: LodParams
    l_top: float
    kinds: list[str]
    lo: np.ndarray
    hi: np.ndarray


def load_map(map_dir: Path) -> InspectedMap:
    """Read a directory :func:`resolve_map_dir` accepts."""
    map_dir = Path(map_dir)
    nav = load_nav(map_dir)
    lod_doc = {k: v for k, v in (nav.params.get("lod") or {}).items() if k in LodParams.__dataclass_fields__}
    lod_params = LodParams(**lod_doc)
    return InspectedMap(
        dir=map_dir, nav=nav, meshes=load_meshes(map_dir), lod_params=lod_params,
        l_top=1.0 / lod_params.d_min_m if lod_params.d_min_m > 0 else 10.0,
        kinds=[str(c.kind) for c in nav.cells],
        lo=np.array([c.min for c in nav.cells], dtype=np.float64).reshape(-1, 3),
        hi=np.array([c.max for c in nav.cells], dtype=np.float64).reshape(-1, 3))


def scene_bounds(lo: np.ndarray, hi: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corners around the cell boxes ``lo``/``hi`` (N, 3) and the points ``xyz``; the unit
    box when there are neither."""
    parts_lo = [lo.min(0)] if len(lo) else []
    parts_hi = [hi.max(0)] if len(hi) else []
    if len(xyz):
        parts_lo.append(np.asarray(xyz.min(0), np.float64))
        parts_hi.append(np.asarray(xyz.max(0), np.float64))
    if not parts_lo:
        return np.zeros(3), np.ones(3)
    return np.min(parts_lo, axis=0), np.max(parts_hi, axis=0)
