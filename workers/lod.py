"""Level of detail per navigation cell: the metric L(φ, d) = cos φ / d and its maximum over a cell.

For a triangle T (unit normal n) and a viewpoint p, a point q of T is seen at distance d = |p − q|
and at angle φ between n and p − q, so L = cos φ / d = n·(p − q) / |p − q|². A cell is an
axis-aligned box C = [lo, hi] (map-local metres, z up); its value for T is

    L_max(T, C) = max over p ∈ C, q ∈ T of L,    capped at 1 / d_min_m,

computed exactly (to rounding) by :func:`l_max`, vectorised over triangles. Two-sided triangles
(the default: planar meshes are seen from both sides) use |cos φ|; one-sided ones count only the
front (n·(p − q) > 0) and give 0 when the whole cell is behind. :func:`quantize` turns L_max into a
level (fine, medium, coarse) and :func:`feature_lod` gives the per-feature rows of
``GET /api/maps/{map_id}/cells/{cell_id}/lod``. docs/lod.md has the derivation.

Method, in short: L ≥ c exactly on the ball of radius 1/(2c) tangent to T's plane at q, so
L_max = 1 / (2 r*) with r* the radius of the smallest such ball, tangent at a point of T, that
reaches the box. r*(t), the smallest radius for a tangency point t, is convex in t, its minimum over
the plane lies under the box's lowest point x0, so the minimum over T is at x0 (when x0 projects into
T) or on an edge of T facing x0, or at one of its ends. Each of those is a small closed-form problem:
an edge reduces to the box projected along it (a hexagon, circles tangent to a line), a vertex to
balls tangent at a point (box faces and their edges).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.cells import LOD_LEVELS, LodLevel
from schemas.errors import InputError
from tiles.tolerance import tol

LEVELS: tuple[LodLevel, ...] = LOD_LEVELS  # finest first; index = level code

# Geometric tolerance (``tol.length``, metres): a box closer than this to a triangle point counts as
# touching it, and points this close to an edge count as on it. Every use errs on the large side of L.


@dataclass(frozen=True)
class LodParams:
    """How L(φ, d) is evaluated and quantised. L in 1/m.

    fine_l, medium_l: L_max at or above ``fine_l`` is fine, at or above ``medium_l`` medium, else
        coarse. The defaults keep the angle t·L under which an LOD's outline error t shows (0.10 m
        medium, 0.50 m coarse, workers/meshes/) at or below 10-12.5 mrad (docs/lod.md).
    two_sided: L uses |cos φ| (triangles seen from both sides); False counts the front only.
    d_min_m: L is capped at 1 / d_min_m, the value of a surface seen head-on from d_min_m (a box
        touching the triangle gets the cap); 0 disables the cap (then such boxes give inf).
    """

    fine_l: float = 0.1
    medium_l: float = 0.025
    two_sided: bool = True
    d_min_m: float = 0.5

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fine_l) and np.isfinite(self.medium_l) and 0 < self.medium_l <= self.fine_l):
            raise InputError("LOD thresholds need 0 < medium_l <= fine_l (1/m)", code="invalid_lod_params",
                             details={"fine_l": self.fine_l, "medium_l": self.medium_l})
        if not (np.isfinite(self.d_min_m) and self.d_min_m >= 0):
            raise InputError("d_min_m must be a finite distance >= 0 (metres)", code="invalid_lod_params",
                             details={"d_min_m": self.d_min_m})

    @property
    def thresholds(self) -> tuple[float, float]:
        return (self.fine_l, self.medium_l)


# rows of Triangles.data (one column per triangle)
_N, _NV, _OK = 0, 3, 4  # unit normal (3), n·v0, validity flag
_V = (5, 8, 11)  # vertex k (3)
_EB = (14, 26, 38)  # per edge k: u (3), |u| (3), m (3), m·v_k, u·v_k, length
_U, _AU, _M, _MV, _UV, _LEN = 0, 3, 6, 9, 10, 11
_ROWS = 50


@dataclass(frozen=True)
class Triangles:
    """Per-triangle quantities :func:`l_max` needs, computed once for any number of cells.

    data: (50, N) float64, one column per triangle: the unit normal n (0 for a degenerate triangle),
    n·v0, a validity flag, the vertices and, per edge k (from vertex k to vertex k+1), its unit
    direction u_k, |u_k| per axis, its outward in-plane normal m_k = u_k × n, m_k·v_k, u_k·v_k and
    its length.
    """

    data: np.ndarray

    @property
    def count(self) -> int:
        return int(self.data.shape[1])

    def take(self, index: np.ndarray) -> Triangles:
        """The triangles ``index`` (e.g. a cell's PVS) of this set."""
        return Triangles(np.ascontiguousarray(self.data[:, np.asarray(index, dtype=np.intp)]))

    @classmethod
    def from_array(cls, triangles: np.ndarray) -> Triangles:
        """From (N, 3, 3) vertex coordinates (map-local metres). A triangle whose area is below
        ``tol.zero`` of its longest edge squared is degenerate (its L is 0)."""
        tri = np.asarray(triangles, dtype=np.float64)
        if tri.ndim != 3 or tri.shape[1:] != (3, 3):
            raise InputError(f"triangles must have shape (N, 3, 3), got {tri.shape}", code="invalid_triangles")
        if not np.isfinite(tri.sum()):
            raise InputError("triangles must have finite coordinates (below 1e300)", code="invalid_triangles")
        d = np.zeros((_ROWS, len(tri)))
        d[_V[0]:_V[2] + 3] = tri.reshape(-1, 9).T
        v = [d[_V[k]:_V[k] + 3] for k in range(3)]
        e = [v[(k + 1) % 3] - v[k] for k in range(3)]
        ln = [np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) for x in e]
        a, b = e[0], e[2]  # n ∝ e0 × (v2 - v0) = e2 × e0
        n = d[_N:_N + 3]
        np.subtract(b[1] * a[2], b[2] * a[1], out=n[0])
        np.subtract(b[2] * a[0], b[0] * a[2], out=n[1])
        np.subtract(b[0] * a[1], b[1] * a[0], out=n[2])
        area2 = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        longest = np.maximum(np.maximum(ln[0], ln[1]), ln[2])
        ok = area2 > tol.zero * longest * longest
        d[_OK] = ok
        n *= np.divide(ok, area2, out=np.zeros_like(area2), where=ok)
        d[_NV] = n[0] * v[0][0] + n[1] * v[0][1] + n[2] * v[0][2]
        for k in range(3):
            blk = d[_EB[k]:_EB[k] + 12]
            u = blk[_U:_U + 3]
            np.multiply(e[k], np.divide(ok, ln[k], out=np.zeros_like(ln[k]), where=ok), out=u)
            np.abs(u, out=blk[_AU:_AU + 3])
            m = blk[_M:_M + 3]
            np.subtract(u[1] * n[2], u[2] * n[1], out=m[0])
            np.subtract(u[2] * n[0], u[0] * n[2], out=m[1])
            np.subtract(u[0] * n[1], u[1] * n[0], out=m[2])
            blk[_MV] = m[0] * v[k][0] + m[1] * v[k][1] + m[2] * v[k][2]
            blk[_UV] = u[0] * v[k][0] + u[1] * v[k][1] + u[2] * v[k][2]
            np.multiply(ln[k], ok, out=blk[_LEN])
        return cls(d)


def prepare(triangles: np.ndarray | Triangles) -> Triangles:
    """:class:`Triangles` for (N, 3, 3) vertex coordinates (a :class:`Triangles` passes through)."""
    return triangles if isinstance(triangles, Triangles) else Triangles.from_array(triangles)


def _box(lo: np.ndarray, hi: np.ndarray, n_tri: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.shape != hi.shape or lo.shape not in ((3,), (n_tri, 3)):
        raise InputError(f"lo and hi must both have shape (3,) or ({n_tri}, 3), got {lo.shape} and {hi.shape}",
                         code="invalid_box")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo > hi).any():
        raise InputError("a box needs finite corners with lo <= hi on every axis", code="invalid_box")
    return (lo[:, None], hi[:, None]) if lo.ndim == 1 else (np.ascontiguousarray(lo.T), np.ascontiguousarray(hi.T))


def l_max(triangles: np.ndarray | Triangles, lo: np.ndarray, hi: np.ndarray, params: LodParams | None = None, *,
          two_sided: bool | None = None, d_min_m: float | None = None) -> np.ndarray:
    """L_max = max over p in the box, q in the triangle of cos φ / d, per triangle, in 1/m.

    triangles: (N, 3, 3) vertex coordinates, or :func:`prepare` of them. lo, hi: the box corners,
    (3,) for one box, or (N, 3) for one box per triangle. ``two_sided`` and ``d_min_m`` override
    ``params`` (default :class:`LodParams`). Returns (N,) float64: exact to rounding, never below the
    true maximum by more than rounding, capped at 1 / d_min_m; 0 for degenerate triangles and, when
    one-sided, for boxes wholly behind the triangle's plane.
    """
    p = params if params is not None else LodParams()
    two = p.two_sided if two_sided is None else bool(two_sided)
    dmin = p.d_min_m if d_min_m is None else float(d_min_m)
    if not (np.isfinite(dmin) and dmin >= 0):
        raise InputError("d_min_m must be a finite distance >= 0 (metres)", code="invalid_lod_params")
    tr = prepare(triangles)
    lo3, hi3 = _box(lo, hi, tr.count)
    out = _l_max(tr.data, lo3, hi3, two)
    if dmin > 0:
        np.minimum(out, 1.0 / dmin, out=out)
    return out


def l_max_cells(triangles: np.ndarray | Triangles, pvs: Sequence[np.ndarray], lo: np.ndarray, hi: np.ndarray,
                params: LodParams | None = None, *, two_sided: bool | None = None, d_min_m: float | None = None,
                batch: int = 1 << 14) -> list[np.ndarray]:
    """:func:`l_max` for many cells: per cell c, the triangles ``pvs[c]`` (indices into ``triangles``)
    against the box ``lo[c], hi[c]`` ((C, 3) each). The same values as one :func:`l_max` call per cell,
    computed in batches of about ``batch`` (cell, triangle) pairs, so small sets do not pay numpy's
    per-call cost (about 1 ms) each."""
    raw = None if isinstance(triangles, Triangles) else np.asarray(triangles, dtype=np.float64)
    tr = prepare(triangles) if raw is None else None
    count = len(raw) if raw is not None else tr.count if tr is not None else 0  # one of the two is set
    if raw is not None and (raw.ndim != 3 or raw.shape[1:] != (3, 3)):
        raise InputError(f"triangles must have shape (N, 3, 3), got {raw.shape}", code="invalid_triangles")
    lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
    if len(lo) != len(pvs) or len(hi) != len(pvs):
        raise InputError(f"one box per cell: {len(pvs)} cells, {len(lo)} lo and {len(hi)} hi corners",
                         code="invalid_box")
    sets = [np.asarray(x, dtype=np.intp).ravel() for x in pvs]
    if any(len(x) and (x.min() < 0 or x.max() >= count) for x in sets):
        raise InputError(f"triangle indices must lie in 0..{count - 1}", code="invalid_pvs")
    out: list[np.ndarray] = []
    solo = max(batch // 2, 1)  # a set this large is evaluated alone, against its single box
    start = 0
    while start < len(sets):
        stop, pairs = start + 1, len(sets[start])
        if pairs < solo:  # gather the following small sets up to ``batch`` pairs
            while stop < len(sets) and len(sets[stop]) < solo and pairs + len(sets[stop]) <= batch:
                pairs += len(sets[stop])
                stop += 1
        idx = np.concatenate(sets[start:stop]) if stop > start + 1 else sets[start]
        if tr is not None:
            sub = tr.take(idx)
        else:
            assert raw is not None  # either prepared triangles or the raw array
            sub = Triangles.from_array(raw[idx])
        if stop == start + 1:
            vals = l_max(sub, lo[start], hi[start], params, two_sided=two_sided, d_min_m=d_min_m)
        else:
            sizes = [len(x) for x in sets[start:stop]]
            vals = l_max(sub, np.repeat(lo[start:stop], sizes, axis=0), np.repeat(hi[start:stop], sizes, axis=0),
                         params, two_sided=two_sided, d_min_m=d_min_m)
        out.extend(np.split(vals, np.cumsum([len(x) for x in sets[start:stop]])[:-1]))
        start = stop
    return out


def _cols(box: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return box if box.shape[1] == 1 else box[:, idx]


def _l_max(d: np.ndarray, lo: np.ndarray, hi: np.ndarray, two_sided: bool) -> np.ndarray:
    """Uncapped L_max per triangle (inf where the box touches the triangle)."""
    n_tri = d.shape[1]
    if n_tri == 0:
        return np.zeros(0)
    c = 0.5 * (lo + hi)
    e = 0.5 * (hi - lo)
    n = d[_N:_N + 3]
    hc = n[0] * c[0] + n[1] * c[1] + n[2] * c[2] - d[_NV]
    he = np.abs(n[0]) * e[0] + np.abs(n[1]) * e[1] + np.abs(n[2]) * e[2]
    ok = d[_OK] > 0
    front = ok & (hc + he > -tol.length)
    # problems ("slots"): every triangle seen from the side of its plane the box reaches (the front
    # when it reaches both), then the back of those whose plane the box crosses
    if two_sided:
        back = ok & (hc - he < tol.length)
        sg: np.ndarray | float = np.where(front, 1.0, -1.0)
        valid = front | back
        both = np.flatnonzero(front & back)
    else:
        sg, valid, both = 1.0, front, np.zeros(0, dtype=np.intp)
    r, edges, need = _stage(d, sg, hc, he, lo, hi)
    if not valid.all():  # no edge or vertex problems for triangles without a side the box reaches
        edges = [x[valid[x]] for x in edges]
        need &= valid
    col = np.arange(n_tri)
    sign = np.broadcast_to(np.asarray(sg, dtype=np.float64), (n_tri,))
    if len(both):
        lo2, hi2 = _cols(lo, both), _cols(hi, both)
        r2, edges2, need2 = _stage(d[:, both], -1.0, hc[both], he[both], lo2, hi2)
        r = np.concatenate([r, r2])
        edges = [np.concatenate([a, b + n_tri]) for a, b in zip(edges, edges2, strict=True)]
        need = np.concatenate([need, need2], axis=1)
        col = np.concatenate([col, both])
        sign = np.concatenate([sign, -np.ones(len(both))])
    # edges of the triangles facing x0 whose line-minimum may lie on the edge
    if sum(len(x) for x in edges):
        slot = np.concatenate(edges)
        k = np.concatenate([np.full(len(x), i) for i, x in enumerate(edges)])
        cols = [col[x] for x in edges]
        cs = np.concatenate(cols)
        blk = np.concatenate([np.take(d[_EB[i]:_EB[i] + 12], x, axis=1) for i, x in enumerate(cols)], axis=1)
        vtx = np.concatenate([np.take(d[_V[i]:_V[i] + 3], x, axis=1) for i, x in enumerate(cols)], axis=1)
        sgs = sign[slot]
        n_s = np.take(d[_N:_N + 3], cs, axis=1) * sgs
        big_r, pos, length = _edge(n_s, vtx, blk, sgs, _cols(lo, cs), _cols(hi, cs))
        acc = (pos >= -tol.length) & (pos <= length + tol.length)
        np.minimum.at(r, slot[acc], big_r[acc])
        rej = ~acc
        before = rej & (pos < 0)
        past = rej & (pos > 0)
        need[k[before], slot[before]] = True
        need[(k[past] + 1) % 3, slot[past]] = True
    # vertices: the ends of those edges where the minimum along the edge's line falls beyond the edge
    slots = [np.flatnonzero(need[i]) for i in range(3)]
    if sum(len(x) for x in slots):
        slot = np.concatenate(slots)
        cols = [col[x] for x in slots]
        cs = np.concatenate(cols)
        vtx = np.concatenate([np.take(d[_V[i]:_V[i] + 3], x, axis=1) for i, x in enumerate(cols)], axis=1)
        n_s = np.take(d[_N:_N + 3], cs, axis=1) * sign[slot]
        np.minimum.at(r, slot, _vertex(n_s, vtx, _cols(lo, cs), _cols(hi, cs)))
    with np.errstate(divide="ignore"):
        lval = 0.5 / r
    out = np.where(valid, lval[:n_tri], 0.0)
    if len(both):
        out[both] = np.maximum(out[both], lval[n_tri:])
    return out


def _stage(d: np.ndarray, sg: np.ndarray | float, hc: np.ndarray, he: np.ndarray, lo: np.ndarray,
           hi: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Per triangle (column of d) seen from side sg (±1) of its normal, the start of r* (the radius of
    the smallest ball tangent to the plane at a point of the triangle, on that side, that reaches the
    box): r (P,) from x0 when it projects into the triangle (inf otherwise, 0 when the box touches
    the triangle), per edge k the columns whose edge k needs the edge problem, and need (3, P) the
    vertex problems already known to be needed."""
    c = 0.5 * (lo + hi)
    e = 0.5 * (hi - lo)
    n_s = d[_N:_N + 3] * sg
    h_lo = sg * hc - he
    h_hi = sg * hc + he
    # x0: the box's lowest point above the plane, or a point of the box on the plane when it crosses it
    tau = np.divide(h_lo, h_lo - h_hi, out=np.zeros_like(h_lo), where=(h_lo < 0) & (h_hi > h_lo))
    tau2 = 2.0 * np.minimum(tau, 1.0)
    x0 = []
    for i in range(3):
        s = np.copysign(e[i], n_s[i])
        x0.append(c[i] - s + tau2 * s)
    outside = []
    for k in range(3):
        blk = d[_EB[k]:_EB[k] + 12]
        outside.append(blk[_M] * x0[0] + blk[_M + 1] * x0[1] + blk[_M + 2] * x0[2] - blk[_MV] > tol.length)
    inside = ~(outside[0] | outside[1] | outside[2])
    r = np.full(len(h_lo), np.inf)
    r[inside] = 0.5 * np.maximum(h_lo[inside], 0.0)
    need = np.zeros((3, len(h_lo)), dtype=bool)
    edges = []
    for k in range(3):
        # the box's extent along the edge: wholly before its start or past its end, the edge's best
        # point is that end (the edge problem is skipped)
        blk = d[_EB[k]:_EB[k] + 12]
        ug = blk[_U] * c[0] + blk[_U + 1] * c[1] + blk[_U + 2] * c[2] - blk[_UV]
        ue = blk[_AU] * e[0] + blk[_AU + 1] * e[1] + blk[_AU + 2] * e[2]
        before = outside[k] & (ug + ue < -tol.length)
        past = outside[k] & (ug - ue > blk[_LEN] + tol.length)
        need[k] |= before
        need[(k + 1) % 3] |= past
        edges.append(np.flatnonzero(outside[k] & ~before & ~past))
    return r, edges, need


# for axis i: the other two axes j and, for each, (sign, index of the u component) with
# c_ij = sg · sign · u[index], where c_i = -sg (u × e_i) is the normal of axis-i box edges seen along u
_OTHERS = {0: ((1, -1.0, 2), (2, 1.0, 1)), 1: ((0, 1.0, 2), (2, -1.0, 0)), 2: ((0, -1.0, 1), (1, 1.0, 0))}


def _edge(n: np.ndarray, v: np.ndarray, blk: np.ndarray, sg: np.ndarray | float, lo: np.ndarray, hi: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smallest ball tangent to the plane (normal n, the side's) on the LINE of an edge (start v, the
    edge's rows blk of Triangles.data) that reaches the box: (r, pos, length) with pos the position
    along the edge of a tangency point achieving r."""
    u, au, m, length = blk[_U:_U + 3], blk[_AU:_AU + 3], blk[_M:_M + 3], blk[_LEN]
    c = 0.5 * (lo + hi)
    e = 0.5 * (hi - lo)
    g0, g1, g2 = c[0] - v[0], c[1] - v[1], c[2] - v[2]
    # seen along u, the box is a hexagon in the (w, h) = (m·x, n·x) plane; its edges along axis i
    # have the normal c_i there, at offset cen_i ± ext_i from the edge's line
    cen = (sg * (u[1] * g2 - u[2] * g1), sg * (u[2] * g0 - u[0] * g2), sg * (u[0] * g1 - u[1] * g0))
    ext = (au[2] * e[1] + au[1] * e[2], au[2] * e[0] + au[0] * e[2], au[1] * e[0] + au[0] * e[1])
    mg = m[0] * g0 + m[1] * g1 + m[2] * g2
    ng = n[0] * g0 + n[1] * g1 + n[2] * g2
    ug = u[0] * g0 + u[1] * g1 + u[2] * g2
    uu = (u[0] * u[0], u[1] * u[1], u[2] * u[2])
    crosses = np.ones(len(mg), dtype=bool)
    best_r = np.full(len(mg), np.inf)
    best_e = np.zeros(len(mg))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(3):
            (j1, s1, c1), (j2, s2, c2) = _OTHERS[i]
            lo_s = cen[i] - ext[i]
            hi_s = cen[i] + ext[i]
            crosses &= (lo_s <= tol.length) & (hi_s >= -tol.length)
            sigma = 1.0 - 2.0 * (lo_s > 0)  # the side of the hexagon facing the edge's line
            inv = 1.0 / np.sqrt(np.maximum(uu[j1] + uu[j2], tol.tiny))  # 1 / |c_i|
            mu = m[i] * inv
            nu = n[i] * inv
            s_n = (sigma * cen[i] + ext[i]) * inv  # signed offset of that side (<= 0 when it faces the line)
            r_t = s_n / np.minimum(sigma * mu - 1.0, -tol.zero)  # circle tangent to the side's line
            w_c = r_t * sigma * nu
            # the box edge along axis i on that side: other coordinates at the corner maximising sigma c_i
            ss = sigma * sg
            a1 = np.copysign(e[j1], s1 * u[c1]) * ss
            a2 = np.copysign(e[j2], s2 * u[c2]) * ss
            p_w = mg + m[j1] * a1 + m[j2] * a2
            p_h = ng + n[j1] * a1 + n[j2] * a2
            p_e = ug + u[j1] * a1 + u[j2] * a2
            t = ((w_c - p_w) * mu - (s_n + p_h) * nu) * inv
            t = np.minimum(np.maximum(t, -e[i]), e[i])
            w = p_w + t * m[i]
            h = p_h + t * n[i]
            ri = (w * w + h * h) / (2.0 * np.maximum(h, 0.0))
            better = ri < best_r
            best_r = np.where(better, ri, best_r)
            best_e = np.where(better, p_e + t * u[i], best_e)
    if crosses.any():
        sub = np.flatnonzero(crosses)
        a, z = _slab(v[:, sub], u[:, sub], _cols(lo, sub), _cols(hi, sub))
        best_r[sub] = 0.0
        best_e[sub] = np.minimum(np.maximum(0.5 * length[sub], a), z)
    return best_r, best_e, length


def _slab(v: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The parameter interval [a, z] of the line v + t u inside the box (grown by tol.length)."""
    a = np.full(v.shape[1], -np.inf)
    z = np.full(v.shape[1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(3):
            t1 = (lo[i] - tol.length - v[i]) / u[i]
            t2 = (hi[i] + tol.length - v[i]) / u[i]
            flat = u[i] == 0
            a = np.maximum(a, np.where(flat, -np.inf, np.minimum(t1, t2)))
            z = np.minimum(z, np.where(flat, np.inf, np.maximum(t1, t2)))
    return a, z


def _vertex(n: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Smallest ball tangent to the plane (normal n, the side's) at the vertex v that reaches the box."""
    dl = [lo[i] - v[i] for i in range(3)]
    dh = [hi[i] - v[i] for i in range(3)]
    # per axis, the offset from v to the nearest box face (0 inside the slab) and the radius of the
    # ball tangent at v that reaches that face's plane
    delta = [np.maximum(dl[i], 0.0) + np.minimum(dh[i], 0.0) for i in range(3)]
    nd0 = [n[i] * delta[i] for i in range(3)]
    d2 = [delta[i] * delta[i] for i in range(3)]
    with np.errstate(over="ignore"):  # a ball that never reaches a face: inf
        radius = [d2[i] / np.maximum(np.abs(delta[i]) + nd0[i], tol.tiny) for i in range(3)]
    inbox = (d2[0] + d2[1] + d2[2]) <= tol.length * tol.length
    nk2 = [n[i] * n[i] for i in range(3)]
    r = np.full(len(v[0]), np.inf)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(3):
            for jj in range(3):
                if jj == i:
                    continue
                k = 3 - i - jj
                # on face i, the line along axis k at the face tangency's coordinate jj, clamped to the box
                dj = np.minimum(np.maximum(radius[i] * n[jj], dl[jj]), dh[jj])
                nd = nd0[i] + n[jj] * dj
                dd = d2[i] + dj * dj
                t = n[k] * dd / (nd + np.sqrt(nd * nd + nk2[k] * dd))
                t = np.minimum(np.maximum(t, dl[k]), dh[k])
                h = nd + n[k] * t
                r = np.fmin(r, (dd + t * t) / (2.0 * np.maximum(h, 0.0)))
    r[inbox] = 0.0
    return r


def quantize(l_values: np.ndarray, thresholds: LodParams | tuple[float, float] | None = None) -> np.ndarray:
    """Level codes (uint8 indices into :data:`LEVELS`: 0 fine, 1 medium, 2 coarse) of L values (1/m).

    thresholds: (fine_l, medium_l), or a :class:`LodParams` (default thresholds when None): fine when
    L >= fine_l, medium when L >= medium_l, coarse otherwise (NaN is coarse).
    """
    if thresholds is None:
        thresholds = LodParams()
    t_fine, t_medium = thresholds.thresholds if isinstance(thresholds, LodParams) else thresholds
    if not (0 < t_medium <= t_fine):
        raise InputError("LOD thresholds need 0 < medium <= fine (1/m)", code="invalid_lod_params",
                         details={"thresholds": [t_fine, t_medium]})
    lv = np.asarray(l_values, dtype=np.float64)
    return np.where(lv >= t_fine, 0, np.where(lv >= t_medium, 1, 2)).astype(np.uint8)


@dataclass(frozen=True)
class FeatureLods:
    """Per feature of a cell: ascending feature ids (F,), their L_max (F,) in 1/m and level codes (F,)."""

    feature: np.ndarray
    l_max: np.ndarray
    lod: np.ndarray
    thresholds: tuple[float, float]

    def rows(self) -> list[dict]:
        """``[{"feature", "lod", "l_max"}, ...]``, the ``features`` of the cell LOD answer."""
        return [{"feature": int(f), "lod": LEVELS[int(c)], "l_max": float(x)}
                for f, c, x in zip(self.feature, self.lod, self.l_max, strict=True)]

    def to_json(self, cell_id: int) -> dict:
        """The body of ``GET /api/maps/{map_id}/cells/{cell_id}/lod``."""
        return {"cell_id": int(cell_id), "levels": list(LEVELS), "thresholds": list(self.thresholds),
                "features": self.rows()}


def feature_lod(l_values: np.ndarray, feature: np.ndarray,
                thresholds: LodParams | tuple[float, float] | None = None) -> FeatureLods:
    """Per feature, the largest L_max over its triangles and its level.

    l_values: (N,) L_max per triangle (e.g. of a cell's PVS); feature: (N,) feature id per triangle.
    """
    lv = np.asarray(l_values, dtype=np.float64)
    ft = np.asarray(feature)
    if lv.ndim != 1 or ft.shape != lv.shape:
        raise InputError(f"l_max and feature must be (N,) arrays of one length, got {lv.shape} and {ft.shape}",
                         code="invalid_feature_lod")
    if thresholds is None:
        thresholds = LodParams()
    th = thresholds.thresholds if isinstance(thresholds, LodParams) else (float(thresholds[0]), float(thresholds[1]))
    feats, inv = np.unique(ft, return_inverse=True)
    best = np.full(len(feats), -np.inf)
    np.maximum.at(best, inv.ravel(), lv)
    return FeatureLods(feature=feats, l_max=best, lod=quantize(best, th), thresholds=th)
