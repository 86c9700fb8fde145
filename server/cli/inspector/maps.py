"""What the inspector reads of a map directory: which directory a ``navtiles inspect`` target names,
and the navigation map, meshes and LOD parameters it shows (read once, when the inspector starts)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas.errors import ConflictError, InputError, NotFoundError
from workers.lod import LodParams
from workers.navmap import NavMap, has_nav, load_nav
from workers.pipeline import load_meshes


def resolve_map_dir(target: str | Path, maps_dir: Path) -> Path:
    """The map directory ``target`` names, checked to hold a built map with navigation cells.

    target: a directory (what ``navtiles build INPUT --out DIR`` wrote, or a server's map directory),
    else a map id looked up as ``maps_dir / target``. Raises NotFoundError ``map_not_found`` when it is
    neither, InputError ``not_a_map`` when the directory holds no built map, ConflictError
    ``cells_not_built`` when the map has no navigation cells.
    """
    path = Path(target)
    if path.is_dir():
        map_dir = path
    elif "/" not in str(target) and str(target) not in ("", ".", "..") and (maps_dir / str(target)).is_dir():
        map_dir = maps_dir / str(target)
    else:
        raise NotFoundError(
            f"{target} is neither a map directory nor a map id under {maps_dir}: give the --out directory "
            f"of `navtiles build`, or a map id with --data-dir pointing at the server's data directory",
            code="map_not_found", details={"target": str(target), "maps_dir": str(maps_dir)})
    missing = [rel for rel in ("cloud/meta.json", "meshes/meshes.npz") if not (map_dir / rel).is_file()]
    if missing:
        raise InputError(
            f"{map_dir} is not a built map (no {' or '.join(missing)}): build one with "
            f"`navtiles build INPUT --out {map_dir}`", code="not_a_map", details={"missing": missing})
    if not has_nav(map_dir):
        raise ConflictError(
            f"the map in {map_dir} has no navigation cells: build them with `navtiles build INPUT --out DIR` "
            f"without --no-cells (a server builds them unless NAVTILES_NAV=false)", code="cells_not_built")
    return map_dir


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
