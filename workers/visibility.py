"""Vantage points: the cells from which a point (or a cell) is potentially visible.

The PVS answers "what can cell C see"; this module inverts it. :class:`Visibility` holds the inverse
PVS (triangle → the cells whose PVS holds it, a CSR transpose) and a ray-casting scene of the map's
triangles (Open3D / Embree).

**Sampling of a cell.** A cell sees a point p when one of its 27 samples (the 3 × 3 × 3 lattice at
10 %, 50 % and 90 % of each of its extents) has an unobstructed segment to p: a ray cast from the
sample towards p meets no triangle before p (within ``eps_m``, so a point on a surface counts as
seen). This is the exact test; :meth:`Visibility.brute_force` runs it from every cell.

**Candidates.** :meth:`Visibility.point` does not test every cell. ``rays`` directions from p
(a Fibonacci sphere) are cast. A cell X whose sample s sees p lies on the segment p → s, which
continues beyond s to a triangle T that s (so X) sees, and that p sees as well: X is in the
inverse PVS of a triangle p sees. The candidates are therefore the inverse PVS of the triangles
the rays from p hit first, the cells the free stretches of those rays cross (sight lines that
escape to the sky), and the neighbours of both (visibility is coherent). Each candidate then gets
the exact test.

**L(φ, d).** For each seeing cell: ``distance_m``, the least distance from a seeing sample to p,
and ``l_value``, the largest cos φ / d over its seeing samples, φ the angle between the sight line and
the normal of the triangle p lies on (within ``surface_m``); for a point between triangles φ = 0.

:meth:`Visibility.cell` answers "who can see cell C": the union of the point queries of C's 8
inset corners (at 10 % / 90 %) and its centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_FRACS = np.array([0.1, 0.5, 0.9])


def cell_samples(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(C, 27, 3) samples of boxes (C, 3): the 3 × 3 × 3 lattice at 10 %, 50 %, 90 % of each extent."""
    f = np.stack(np.meshgrid(_FRACS, _FRACS, _FRACS, indexing="ij"), axis=-1).reshape(-1, 3)
    lo = np.asarray(lo, float).reshape(-1, 3)
    hi = np.asarray(hi, float).reshape(-1, 3)
    return lo[:, None] + f[None] * (hi - lo)[:, None]


def sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit directions on a Fibonacci sphere."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    phi = i * math.pi * (3 - math.sqrt(5))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


@dataclass
class Seen:
    """A cell that sees the point: ``cell``, ``distance_m`` (least), ``l_value`` (largest L = cos φ / d),
    ``samples`` (how many of its 27 samples see it)."""

    cell: int
    distance_m: float
    l_value: float
    samples: int

    def to_json(self) -> dict:
        return {"cell": self.cell, "distance_m": round(self.distance_m, 6), "l_value": round(self.l_value, 6),
                "samples": self.samples}


class Visibility:
    """Inverse PVS and exact ray tests over a map's cells.

    lo, hi: (C, 3) cell boxes; neighbors: per cell its neighbour ids; tri: (T, 3, 3) triangles;
    pvs_offsets (C + 1,), pvs_triangles: the ragged PVS (as in :class:`workers.navmap.NavMap`).
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray, neighbors, tri: np.ndarray, pvs_offsets: np.ndarray,
                 pvs_triangles: np.ndarray, *, rays: int = 8192, eps_m: float = 1e-3, surface_m: float = 0.05):
        import open3d as o3d
        from scipy import sparse

        self.lo = np.asarray(lo, float).reshape(-1, 3)
        self.hi = np.asarray(hi, float).reshape(-1, 3)
        self.neighbors = [np.asarray(n, np.int64) for n in neighbors]
        self.tri = np.asarray(tri, np.float64).reshape(-1, 3, 3)
        self.rays, self.eps, self.surface_m = int(rays), float(eps_m), float(surface_m)
        n_cells = len(self.lo)
        off = np.asarray(pvs_offsets, np.int64)
        rows = np.repeat(np.arange(n_cells), np.diff(off))
        cols = np.asarray(pvs_triangles, np.int64)
        # triangle -> cells
        self.inverse = sparse.csr_matrix((np.ones(len(cols), bool), (cols, rows)),
                                         shape=(max(len(self.tri), 1), n_cells))
        self.samples = cell_samples(self.lo, self.hi)
        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        verts = self.tri.reshape(-1, 3).astype(np.float32)
        if len(verts):
            self.scene.add_triangles(o3d.core.Tensor(verts),  # type: ignore[call-overload]
                                     o3d.core.Tensor(np.arange(len(verts), dtype=np.uint32).reshape(-1, 3)))  # type: ignore[call-overload]
        e1 = self.tri[:, 1] - self.tri[:, 0]
        e2 = self.tri[:, 2] - self.tri[:, 0]
        nrm = np.cross(e1, e2)
        self.normals = nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
        self._boxes = None  # the cells' faces as a ray-casting scene, made on the first query

    @classmethod
    def of_nav(cls, nav, **kw) -> Visibility:
        lo = np.array([c.min for c in nav.cells]).reshape(-1, 3)
        hi = np.array([c.max for c in nav.cells]).reshape(-1, 3)
        return cls(lo, hi, [c.neighbors for c in nav.cells], nav.tri, nav.pvs_offsets, nav.pvs_triangles, **kw)

    # ------------------------------------------------------------------ ray casting

    def _cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        ans = self.scene.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]
        return ans["t_hit"].numpy().astype(np.float64), ans["primitive_ids"].numpy().astype(np.int64)

    def _surface_normal(self, p: np.ndarray) -> np.ndarray | None:
        if not len(self.tri):
            return None
        q = self._o3d.core.Tensor(p.reshape(1, 3).astype(np.float32))  # type: ignore[call-overload]
        ans = self.scene.compute_closest_points(q)
        pt = ans["points"].numpy()[0].astype(np.float64)
        if np.linalg.norm(pt - p) > self.surface_m:
            return None
        return self.normals[int(ans["primitive_ids"].numpy()[0])]

    def exact(self, p: np.ndarray, cells: np.ndarray) -> list[Seen]:
        """The exact test (module doc) of ``cells`` against point p."""
        p = np.asarray(p, float).reshape(3)
        cells = np.asarray(cells, np.int64)
        if not len(cells):
            return []
        s = self.samples[cells].reshape(-1, 3)
        v = p - s
        d = np.linalg.norm(v, axis=1)
        ok = d > 1e-9
        dirs = np.zeros_like(v)
        dirs[ok] = v[ok] / d[ok, None]
        t, _ = self._cast(s, dirs) if len(self.tri) else (np.full(len(s), np.inf), None)
        sees = (~ok) | (t >= d - self.eps)
        n = self._surface_normal(p)
        cos = np.ones(len(s)) if n is None else np.abs(dirs @ n)
        lval = np.where(d > 1e-9, cos / np.maximum(d, 1e-9), np.inf)
        sees = sees.reshape(len(cells), -1)
        d = d.reshape(len(cells), -1)
        lval = lval.reshape(len(cells), -1)
        out = []
        for k, c in enumerate(cells):
            m = sees[k]
            if m.any():
                out.append(Seen(int(c), float(d[k][m].min()), float(lval[k][m].max()), int(m.sum())))
        return out

    def brute_force(self, p: np.ndarray) -> list[Seen]:
        """The exact test from every cell."""
        return self.exact(p, np.arange(len(self.lo)))

    def candidates(self, p: np.ndarray) -> np.ndarray:
        """Cells that may see p (module doc), ascending."""
        p = np.asarray(p, float).reshape(3)
        dirs = sphere_directions(self.rays)
        if len(self.tri):
            t, prim = self._cast(np.broadcast_to(p, dirs.shape).copy(), dirs)
        else:
            t, prim = np.full(len(dirs), np.inf), np.full(len(dirs), -1)
        hit = np.unique(prim[np.isfinite(t)])
        cand = np.zeros(len(self.lo), bool)
        if len(hit):
            cand[self.inverse[hit].indices] = True
        # cells crossed by the free stretch of each ray: those holding p, and those whose surface a ray
        # meets before its first triangle (the boxes' faces as a second ray-casting scene)
        cand[self._holding(p)] = True
        tmax = np.where(np.isfinite(t), t, np.inf)
        cand[self._boxes_crossed(p, dirs, tmax)] = True
        core = np.flatnonzero(cand)
        for c in core:
            cand[self.neighbors[c]] = True
        return np.flatnonzero(cand)

    def _holding(self, p: np.ndarray) -> np.ndarray:
        return np.flatnonzero(((self.lo <= p) & (p <= self.hi)).all(axis=1))

    def _box_scene(self):
        if self._boxes is None:
            # 12 triangles per box, two per face
            corners = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], float)
            faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                              [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.uint32)
            verts = (self.lo[:, None] + corners[None] * (self.hi - self.lo)[:, None]).reshape(-1, 3)
            tris = (faces[None] + 8 * np.arange(len(self.lo), dtype=np.uint32)[:, None, None]).reshape(-1, 3)
            scene = self._o3d.t.geometry.RaycastingScene()
            if len(verts):
                scene.add_triangles(self._o3d.core.Tensor(verts.astype(np.float32)), self._o3d.core.Tensor(tris))
            self._boxes = scene
        return self._boxes

    def _boxes_crossed(self, p: np.ndarray, dirs: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """The cells whose surface a ray from p along ``dirs`` meets at t <= ``tmax`` (per ray)."""
        if not len(self.lo):
            return np.zeros(0, np.int64)
        rays = np.concatenate([np.broadcast_to(p, dirs.shape), dirs], axis=1).astype(np.float32)
        ans = self._box_scene().list_intersections(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]  # open3d's stubs omit the defaults of dtype and device
        splits = ans["ray_splits"].numpy().astype(np.int64)
        t = ans["t_hit"].numpy().astype(np.float64)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        ray = np.repeat(np.arange(len(dirs)), np.diff(splits))
        return np.unique(prim[t <= tmax[ray] + self.eps] // 12)

    def point(self, p: np.ndarray) -> list[Seen]:
        """The cells that see point p, by cell id, with distance and L(φ, d)."""
        return self.exact(p, self.candidates(p))

    def cell(self, cell: int) -> list[Seen]:
        """The cells from which ``cell`` is visible (module doc), the cell itself excluded; per
        cell the least distance and the largest L over the queried points."""
        lo, hi = self.lo[cell], self.hi[cell]
        f = np.array([[a, b, c] for a in (0.1, 0.9) for b in (0.1, 0.9) for c in (0.1, 0.9)] + [[0.5, 0.5, 0.5]])
        best: dict[int, Seen] = {}
        for q in lo + f * (hi - lo):
            for s in self.point(q):
                if s.cell == cell:
                    continue
                b = best.get(s.cell)
                if b is None:
                    best[s.cell] = Seen(s.cell, s.distance_m, s.l_value, s.samples)
                else:
                    b.distance_m = min(b.distance_m, s.distance_m)
                    b.l_value = max(b.l_value, s.l_value)
                    b.samples = max(b.samples, s.samples)
        return [best[c] for c in sorted(best)]
