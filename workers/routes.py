"""Routes on the cell graph: short, cheap to stream, localizable or safe, solved exactly.

The graph (:class:`CellGraph`): one node per navigation cell, one edge per pair of neighbours
(cells sharing a face of positive area, ``Cell.neighbors``). Each edge has a **portal**, the shared
face rectangle, and a **length**: from the first cell's centre to the portal's centre to the second
cell's centre (a path inside the two boxes). The start and goal points replace their cells' centres.

Objectives are edge costs on the same graph, each a length term times a factor >= 1 or plus a
non-negative term, so the straight-line distance to the goal (scaled by the length term's weight)
is an admissible, consistent A* heuristic:

- ``shortest``: the edge length;
- ``least_data``: the bytes a client streams on entering the next cell (the delta GLB from the
  previous cell, or that cell's whole GLB when there is no delta, by the same :class:`~workers.stream.Sizes`
  as ``stream-plan``; the start cell's GLB is the same for every route) plus ``bytes_per_m`` × length,
  so ties go to the shorter route;
- ``localizable``: length × (1 + ``localize_weight`` × u), u in [0, 1] the entered cell's
  shortfall of localizability: with λ the smallest eigenvalue of the cell's plane information
  ``Λ = Σ n nᵀ`` over the planes in its PVS (one unit per plane), u = max(0, 1 - λ / ``good_eigen``)
  (``good_eigen`` = 8 plane-equivalents along the weakest axis cost nothing extra; below
  ``min_eigen`` = 1 the axis counts as unobservable in the figures);
- ``safest``: length × (1 + ``safety_weight`` × max(0, 1 - d / ``safe_distance_m``)), d the
  distance from the entered cell's centre to the nearest triangle.

:func:`plan_route` runs A* (:func:`astar`; :func:`dijkstra` is the check), then pulls the string:
the shortest polyline from start to goal through the consecutive portals (each shrunk by
``portal_margin_m`` so the line crosses faces, not edges), a convex length minimisation under
box bounds solved by a projected Newton method (:func:`pull_string`) and polished by exact
per-waypoint moves (each waypoint to the minimiser of the distance to its two neighbours on its
portal rectangle). Consecutive waypoints lie on two faces of one box, so the polyline
stays inside the route's cells. The route's stream plan is :func:`workers.stream.plan_stream` of the
polyline's visits of those cells.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from schemas.errors import UnprocessableError
from workers.navcells import Cell, locate
from workers.stream import PathSplit, Sizes, Visit, plan_stream

OBJECTIVES = ("shortest", "least_data", "localizable", "safest")
BANDS = ("ground", "aerial")


class RouteError(UnprocessableError):
    """No route: ``code`` says why (``no_cell_at_point``, ``no_cell_in_band``, ``unreachable``,
    ``clearance_unavailable``, ``invalid_route``); ``details`` holds the figures."""


@dataclass(frozen=True)
class Vehicle:
    """band: ``ground`` uses only ground cells, ``aerial`` every cell; speed_mps for durations;
    clearance_m: the distance it must keep from every surface (the cells keep the map's own)."""

    band: str = "aerial"
    speed_mps: float = 5.0
    clearance_m: float = 0.0


@dataclass(frozen=True)
class RouteParams:
    bytes_per_m: float = 1.0
    localize_weight: float = 4.0
    min_eigen: float = 1.0
    good_eigen: float = 8.0
    safety_weight: float = 4.0
    safe_distance_m: float = 6.0
    portal_margin_m: float = 0.05


@dataclass
class CellGraph:
    """Cells as boxes with their portals. lo, hi: (C, 3); kinds: (C,) str; centre: (C, 3);
    edges: per cell {neighbour: (portal_lo (3,), portal_hi (3,), axis)}; ``clearance_map_m``: the
    clearance the cells keep (None when unknown); per-cell figures for the objectives."""

    lo: np.ndarray
    hi: np.ndarray
    kinds: np.ndarray
    edges: list[dict[int, tuple[np.ndarray, np.ndarray, int]]]
    clearance_map_m: float | None = None
    min_eigen: np.ndarray | None = None  # (C,) smallest eigenvalue of the plane information
    unobservable: np.ndarray | None = None  # (C,) count of eigenvalues below RouteParams.min_eigen
    surface_m: np.ndarray | None = None  # (C,) centre-to-nearest-triangle distance
    sizes: Sizes | None = None
    distance: SurfaceDistance | None = None  # the map's triangles, for a route's measured clearance
    centre: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.centre = 0.5 * (self.lo + self.hi)

    def __len__(self) -> int:
        return len(self.lo)


def portal(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The shared face of two touching boxes: (lo (3,), hi (3,), axis of its normal)."""
    plo, phi = np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
    axis = int(np.argmin(phi - plo))
    return plo, phi, axis


def build_graph(cells: Sequence[Cell], *, clearance_map_m: float | None = None) -> CellGraph:
    """The cell graph of ``cells`` (their ``neighbors`` lists) with every portal."""
    lo = np.array([c.min for c in cells], np.float64).reshape(-1, 3)
    hi = np.array([c.max for c in cells], np.float64).reshape(-1, 3)
    edges: list[dict] = [{} for _ in cells]
    for c in cells:
        for j in c.neighbors:
            if j > c.id:
                p = portal(lo[c.id], hi[c.id], lo[j], hi[j])
                edges[c.id][j] = p
                edges[j][c.id] = p
    g = CellGraph(lo=lo, hi=hi, kinds=np.array([c.kind for c in cells]), edges=edges,
                  clearance_map_m=clearance_map_m)
    _adjacency(g)  # once per graph, not on a route's clock
    return g


def plane_information(tri: np.ndarray, feature: np.ndarray, pvs: Sequence[np.ndarray],
                      min_eigen: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: the smallest eigenvalue of Λ = Σ n nᵀ over the planes (features >= 0) with a
    triangle in its PVS, and how many of Λ's eigenvalues are below ``min_eigen`` (unobservable axes).

    A plane's normal is the area-weighted mean of its triangles' normals (sign-free: n nᵀ)."""
    tri = np.asarray(tri, np.float64)
    feature = np.asarray(feature)
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    planes = np.flatnonzero(feature >= 0)
    nf = int(feature.max()) + 1 if len(planes) else 0
    outer = np.zeros((max(nf, 1), 3, 3))
    if nf:
        # area-weighted outer products: sign-free and equal to n nᵀ · area² for a flat plane
        a = np.linalg.norm(cr[planes], axis=1)
        u = cr[planes] / np.maximum(a, 1e-12)[:, None]
        np.add.at(outer, feature[planes], a[:, None, None] * np.einsum("ki,kj->kij", u, u))
        tot = np.trace(outer, axis1=1, axis2=2)
        outer = outer / np.maximum(tot, 1e-12)[:, None, None]
        # the unit normal of each plane: the top eigenvector of its averaged outer product
        _, vec = np.linalg.eigh(outer)
        n = vec[:, :, -1]
        outer = np.einsum("fi,fj->fij", n, n) * (tot > 0)[:, None, None]
    lam = np.zeros(len(pvs))
    unobs = np.zeros(len(pvs), np.int64)
    for i, p in enumerate(pvs):
        f = np.unique(feature[np.asarray(p, np.int64)]) if len(p) else np.zeros(0, np.int64)
        f = f[f >= 0]
        info = outer[f].sum(axis=0) if len(f) else np.zeros((3, 3))
        vals = np.linalg.eigvalsh(info)
        lam[i] = float(vals[0])
        unobs[i] = int((vals < min_eigen).sum())
    return lam, unobs


class SurfaceDistance:
    """Exact distance from points to the nearest of a set of triangles (Open3D's distance query)."""

    def __init__(self, tri: np.ndarray):
        import open3d as o3d

        self._o3d = o3d
        verts = np.asarray(tri, np.float32).reshape(-1, 3)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(verts),  # type: ignore[call-overload]
                                 o3d.core.Tensor(np.arange(len(verts), dtype=np.uint32).reshape(-1, 3)))  # type: ignore[call-overload]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        q = self._o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))  # type: ignore[call-overload]  # open3d's stubs omit the defaults of dtype and device
        return self.scene.compute_distance(q).numpy().astype(np.float64)


def surface_distance(tri: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) exact distance from each point to the nearest triangle."""
    return SurfaceDistance(tri)(points)


# --------------------------------------------------------------------------- costs and search


def _adjacency(g: CellGraph) -> tuple[list[tuple[float, ...]], list[list[tuple[int, tuple[float, ...], float]]]]:
    """(cell centres as tuples, per cell [(neighbour, portal centre, centre-to-portal-to-centre
    length)]): the query-independent part of every edge length, built once per graph."""
    cache = g.__dict__.get("_adj")
    if cache is not None and cache[0] is g.edges and cache[1] is g.centre:
        return cache[2], cache[3]
    centre = [tuple(float(v) for v in row) for row in g.centre]
    adj = []
    for c, e in enumerate(g.edges):
        row = []
        for nb, (plo, phi, _) in e.items():
            m = tuple(float(v) for v in 0.5 * (plo + phi))
            row.append((int(nb), m, math.dist(m, centre[c]) + math.dist(centre[nb], m)))
        adj.append(row)
    g.__dict__["_adj"] = (g.edges, g.centre, centre, adj)
    return centre, adj


def _edge_len(g: CellGraph, a: int, b: int, pa: np.ndarray, pb: np.ndarray) -> float:
    plo, phi, _ = g.edges[a][b]
    m = tuple(float(v) for v in 0.5 * (plo + phi))
    return math.dist(m, tuple(float(v) for v in pa)) + math.dist(tuple(float(v) for v in pb), m)


def cost_model(g: CellGraph, objective: str, params: RouteParams = RouteParams()
               ) -> tuple[Callable[[int, int, float], float], float]:
    """(edge cost (from, to, length) -> cost, heuristic weight per metre) of an objective."""
    if objective == "shortest":
        return (lambda a, b, length: length), 1.0
    if objective == "least_data":
        if g.sizes is None:
            raise RouteError("least_data needs the map's cell content sizes", code="invalid_route")
        sizes = g.sizes
        k = params.bytes_per_m

        def data(a: int, b: int, length: float) -> float:
            d = sizes.delta(a, b)
            return float(sizes.cell(b) if d is None else d) + k * length

        return data, k
    if objective == "localizable":
        if g.min_eigen is None:
            raise RouteError("localizable needs the cells' plane information", code="invalid_route")
        u = np.clip(1.0 - g.min_eigen / params.good_eigen, 0.0, 1.0)
        w = params.localize_weight
        return (lambda a, b, length: length * (1.0 + w * float(u[b]))), 1.0
    if objective == "safest":
        if g.surface_m is None:
            raise RouteError("safest needs the cells' distances to the surfaces", code="invalid_route")
        s = np.clip(1.0 - g.surface_m / params.safe_distance_m, 0.0, 1.0)
        w = params.safety_weight
        return (lambda a, b, length: length * (1.0 + w * float(s[b]))), 1.0
    raise RouteError(f"objective must be one of {OBJECTIVES}", code="invalid_route",
                     details={"objective": objective})


def _search(g: CellGraph, start: int, goals: set[int], start_p: np.ndarray, goal_p: dict[int, np.ndarray],
            cost: Callable[[int, int, float], float], h_weight: float, allowed: np.ndarray,
            astar_on: bool) -> tuple[float, list[int]] | None:
    """Best (cost, cell path) from ``start`` to any of ``goals``; the heuristic is h_weight × the
    distance to the nearest goal point (0 for Dijkstra). Edge lengths between cell centres come
    from the graph's cached adjacency; only edges at the start and goal points are measured anew."""
    centre, adj = _adjacency(g)
    special = {int(c): tuple(float(v) for v in p) for c, p in goal_p.items()}
    special[start] = tuple(float(v) for v in start_p)
    allowed_l = allowed.tolist()
    gp = [tuple(float(v) for v in p) for p in goal_p.values()]
    use_h = astar_on and bool(gp)
    hcache: dict[int, float] = {}
    tree = None
    if use_h and len(gp) > 8:
        from scipy.spatial import cKDTree

        tree = cKDTree(np.array(gp))

    def h(c: int, pc: tuple[float, ...]) -> float:
        if not use_h:
            return 0.0
        v = hcache.get(c)
        if v is None:
            if tree is not None:
                v = h_weight * float(tree.query(pc)[0])
            else:
                v = h_weight * min(math.dist(q, pc) for q in gp)
            hcache[c] = v
        return v

    best = {start: 0.0}
    prev: dict[int, int] = {}
    heap = [(h(start, special[start]), 0.0, start)]
    closed: set[int] = set()
    dist = math.dist
    while heap:
        f, d, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c in goals:
            path = [c]
            while path[-1] != start:
                path.append(prev[path[-1]])
            return d, path[::-1]
        closed.add(c)
        pc_special = special.get(c)
        for nb, m, base in adj[c]:
            if not allowed_l[nb] or nb in closed:
                continue
            pn_special = special.get(nb)
            if pc_special is None and pn_special is None:
                length = base
            else:
                length = dist(m, centre[c] if pc_special is None else pc_special) + \
                    dist(centre[nb] if pn_special is None else pn_special, m)
            nd = d + cost(c, nb, length)
            if nd < best.get(nb, math.inf) - 1e-12:
                best[nb] = nd
                prev[nb] = c
                heapq.heappush(heap, (nd + h(nb, centre[nb] if pn_special is None else pn_special), nd, nb))
    return None


def path_cost(g: CellGraph, path: Sequence[int], start_p: np.ndarray, goal_p: np.ndarray, objective: str,
              params: RouteParams = RouteParams()) -> float:
    """The graph cost of a given cell path (start point in its first cell, goal point in its last)."""
    cost, _ = cost_model(g, objective, params)
    pos = [np.asarray(start_p, float)] + [g.centre[c] for c in path[1:-1]] + [np.asarray(goal_p, float)]
    if len(path) == 1:
        return 0.0
    return float(sum(cost(a, b, _edge_len(g, a, b, pos[k], pos[k + 1]))
                     for k, (a, b) in enumerate(zip(path[:-1], path[1:], strict=True))))


def astar(g, start, goals, start_p, goal_p, cost, h_weight, allowed):
    """A* (see :func:`_search`)."""
    return _search(g, start, goals, start_p, goal_p, cost, h_weight, allowed, True)


def dijkstra(g, start, goals, start_p, goal_p, cost, allowed):
    """Dijkstra: the same search without a heuristic."""
    return _search(g, start, goals, start_p, goal_p, cost, 0.0, allowed, False)


def components(g: CellGraph, allowed: np.ndarray) -> np.ndarray:
    """(C,) component label of every allowed cell (-1 elsewhere)."""
    lab = np.full(len(g), -1, np.int64)
    k = 0
    for s in np.flatnonzero(allowed):
        if lab[s] >= 0:
            continue
        lab[s] = k
        stack = [int(s)]
        while stack:
            c = stack.pop()
            for nb in g.edges[c]:
                if allowed[nb] and lab[nb] < 0:
                    lab[nb] = k
                    stack.append(nb)
        k += 1
    return lab


# --------------------------------------------------------------------------- string pulling


def _best_on_segment(a: np.ndarray, b: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """The point x of segment p0p1 minimising |x-a| + |x-b|, in closed form: unfolded about the
    segment's line, a and b lie on opposite sides at distances ra, rb, and the straight line between
    them crosses it at ta + (tb - ta) · ra / (ra + rb); the function is convex, so clamp to the segment."""
    d = p1 - p0
    length = float(np.linalg.norm(d))
    if length <= 1e-15:
        return p0.copy()
    u = d / length
    ta, tb = float((a - p0) @ u), float((b - p0) @ u)
    ra = float(np.linalg.norm(a - p0 - ta * u))
    rb = float(np.linalg.norm(b - p0 - tb * u))
    t = 0.5 * (ta + tb) if ra + rb <= 1e-15 else ta + (tb - ta) * ra / (ra + rb)
    return p0 + min(max(t, 0.0), length) * u


def best_on_rect(a: np.ndarray, b: np.ndarray, plo: np.ndarray, phi: np.ndarray, axis: int) -> np.ndarray:
    """The point x of the axis-aligned rectangle [plo, phi] (flat along ``axis``) minimising
    |x - a| + |x - b|."""
    z = plo[axis]
    bb = b.copy()
    if (a[axis] - z) * (b[axis] - z) > 0:  # one side: reflect b
        bb[axis] = 2 * z - b[axis]
    den = bb[axis] - a[axis]
    if abs(den) > 1e-12:
        t = (z - a[axis]) / den
        x = a + t * (bb - a)
    else:  # both in the plane: the segment's closest point to the rectangle is a minimiser if inside
        x = a.copy()
    x[axis] = z
    o = [i for i in range(3) if i != axis]
    if all(plo[i] - 1e-12 <= x[i] <= phi[i] + 1e-12 for i in o):
        if abs(den) > 1e-12:
            return x
    # the minimum is on the boundary: the best of the four edges
    c = [np.array(plo, float), np.array(plo, float), np.array(plo, float), np.array(plo, float)]
    c[1][o[0]] = phi[o[0]]
    c[2][o[0]] = phi[o[0]]
    c[2][o[1]] = phi[o[1]]
    c[3][o[1]] = phi[o[1]]
    cand = [_best_on_segment(a, b, c[k], c[(k + 1) % 4]) for k in range(4)]
    if abs(den) <= 1e-12 and all(plo[i] <= x[i] <= phi[i] for i in o):
        cand.append(x)
    cost = [np.linalg.norm(q - a) + np.linalg.norm(q - b) for q in cand]
    return cand[int(np.argmin(cost))]


def _seg_min_v(a: np.ndarray, b: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Vectorised :func:`_best_on_segment` over rows."""
    d = p1 - p0
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-15)[:, None]
    ta = ((a - p0) * u).sum(axis=1)
    tb = ((b - p0) * u).sum(axis=1)
    ra = np.linalg.norm(a - p0 - ta[:, None] * u, axis=1)
    rb = np.linalg.norm(b - p0 - tb[:, None] * u, axis=1)
    den = ra + rb
    t = np.where(den > 1e-15, ta + (tb - ta) * ra / np.where(den > 1e-15, den, 1.0), 0.5 * (ta + tb))
    return p0 + np.clip(t, 0.0, length)[:, None] * u


def _rect_min_v(a: np.ndarray, b: np.ndarray, plo: np.ndarray, phi: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Vectorised :func:`best_on_rect` over rows (each its own rectangle and axis)."""
    n = len(a)
    r = np.arange(n)
    z = plo[r, axis]
    bb = b.copy()
    same = (a[r, axis] - z) * (b[r, axis] - z) > 0
    bb[r[same], axis[same]] = 2 * z[same] - b[r[same], axis[same]]
    den = bb[r, axis] - a[r, axis]
    ok = np.abs(den) > 1e-12
    t = np.where(ok, (z - a[r, axis]) / np.where(ok, den, 1.0), 0.0)
    x = a + t[:, None] * (bb - a)
    x[r, axis] = z
    inside = ok & ((x >= plo - 1e-12) & (x <= phi + 1e-12)).all(axis=1)
    o0 = (axis + 1) % 3
    o1 = (axis + 2) % 3
    c0 = plo.copy()
    c1 = plo.copy()
    c1[r, o0] = phi[r, o0]
    c2 = phi.copy()
    c3 = plo.copy()
    c3[r, o1] = phi[r, o1]
    corners = (c0, c1, c2, c3)
    cands = [x] + [_seg_min_v(a, b, corners[k], corners[(k + 1) % 4]) for k in range(4)]
    cost = np.stack([np.linalg.norm(q - a, axis=1) + np.linalg.norm(q - b, axis=1) for q in cands], axis=1)
    cost[~inside, 0] = np.inf
    best = np.argmin(cost, axis=1)
    return np.stack(cands, axis=1)[r, best]


_BLAS: list = []


def _blas_controller():
    """The process's threadpool controller, found once (finding the libraries reads the process's
    memory map, a few milliseconds)."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0]


def _pg_norm(x: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest component of the projected gradient (0 at a bound the gradient pushes against)."""
    pg = np.where(x <= lo + 1e-12, np.minimum(g, 0.0), np.where(x >= hi - 1e-12, np.maximum(g, 0.0), g))
    return float(np.abs(pg).max())


def _projected_newton(fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
                      unpack: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray, free: np.ndarray, tol: float, max_iter: int = 200) -> np.ndarray | None:
    """Bertsekas' projected Newton method on the smoothed length: the variables at a bound whose
    gradient points outwards are held, the others take a Newton step with the exact Hessian (each
    segment's (I - u uᵀ) / L, a band of width 3 in the waypoints' in-plane coordinates, solved in
    O(m)), projected onto the bounds with an Armijo backtracking. Returns the point where the
    projected gradient is below ``tol`` (as L-BFGS-B's ``gtol``), or None when it does not get there."""
    from scipy.linalg import solveh_banded

    m = len(free)
    n = 2 * m
    ka = np.arange(m)
    x = np.clip(x0, lo, hi)
    f, gr = fun(x)
    eye = np.eye(3)
    for _ in range(max_iter):
        at_lo = x <= lo + 1e-12
        at_hi = x >= hi - 1e-12
        if _pg_norm(x, gr, lo, hi) <= tol:
            return x
        active = (at_lo & (gr > 0)) | (at_hi & (gr < 0))
        pts = unpack(x)
        d = np.diff(pts, axis=0)
        ln = np.sqrt((d * d).sum(axis=1) + 1e-14)
        u = d / ln[:, None]
        h = (eye[None] - u[:, :, None] * u[:, None, :]) / ln[:, None, None]  # (m + 1, 3, 3)
        f0, f1 = free[:, 0], free[:, 1]
        hs = h[:-1] + h[1:]  # waypoint k: segments k and k + 1
        ab = np.zeros((4, n))
        ab[0, 0::2] = hs[ka, f0, f0]
        ab[0, 1::2] = hs[ka, f1, f1]
        ab[1, 0::2] = hs[ka, f1, f0]
        if m > 1:
            k = ka[:-1]
            hn = h[1:-1]  # the segment from waypoint k to k + 1
            ab[1, 1:-1:2] = -hn[k, f1[k], f0[k + 1]]
            ab[2, 0:-2:2] = -hn[k, f0[k], f0[k + 1]]
            ab[2, 1:-2:2] = -hn[k, f1[k], f1[k + 1]]
            ab[3, 0:-2:2] = -hn[k, f0[k], f1[k + 1]]
        act = np.flatnonzero(active)
        for i in range(1, 4):
            ab[i, act] = 0.0
            j = act - i
            ab[i, j[j >= 0]] = 0.0
        ab[0, act] = 1.0
        ab[0] += 1e-9 * (1.0 + float(ab[0].max()))
        rhs = np.where(active, 0.0, -gr)
        try:
            step = solveh_banded(ab, rhs, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return None
        t = 1.0
        while t > 1e-12:
            xn = np.clip(x + t * step, lo, hi)
            fn, gn = fun(xn)
            if fn <= f + 1e-4 * float(gr @ (xn - x)):
                break
            if fn <= f + 1e-13 * f and _pg_norm(xn, gn, lo, hi) < _pg_norm(x, gr, lo, hi):
                break  # the length is flat to rounding here: the gradient decides
            t *= 0.5
        else:
            return None
        if fn >= f and float(np.abs(xn - x).max()) <= 1e-15:
            return None
        x, f, gr = xn, fn, gn
    return None


def pull_string(start: np.ndarray, goal: np.ndarray, portals: Sequence[tuple[np.ndarray, np.ndarray, int]],
                tol: float = 1e-9, sweeps: int = 3, method: str = "newton") -> np.ndarray:
    """The shortest polyline start → portal 1 → ... → goal, one waypoint per portal rectangle.

    Each waypoint's two in-plane coordinates are bounded by its rectangle, so the problem is a
    convex length minimisation under box bounds on the length with every segment's norm smoothed
    by 1e-7 m (at most that much per segment from the exact length): solved by a projected Newton
    method with the exact banded Hessian (:func:`_projected_newton`, ``method="newton"``), or
    L-BFGS-B (``method="lbfgsb"``, also the fallback should Newton stall), to a projected gradient
    of ``tol``; then ``sweeps`` rounds of exact block moves (:func:`best_on_rect` on the odd, then the even
    waypoints) polish it. Returns (len(portals) + 2, 3)."""
    from scipy.optimize import minimize

    m = len(portals)
    start = np.asarray(start, float)
    goal = np.asarray(goal, float)
    if not m:
        return np.array([start, goal])
    plo = np.array([p[0] for p in portals], float)
    phi = np.array([p[1] for p in portals], float)
    axis = np.array([p[2] for p in portals], np.int64)
    r = np.arange(m)
    free = np.stack([(axis + 1) % 3, (axis + 2) % 3], axis=1)  # (m, 2) the in-plane axes
    rows = np.repeat(r, 2)
    cols = free.ravel()
    base = np.concatenate([start[None], 0.5 * (plo + phi), goal[None]])
    # first guess: the straight segment's crossing of each portal plane, clamped to the portal
    z = plo[r, axis]
    den = goal[axis] - start[axis]
    t = np.clip(np.where(np.abs(den) > 1e-12, (z - start[axis]) / np.where(np.abs(den) > 1e-12, den, 1.0), 0.5), 0, 1)
    base[1:-1] = np.clip(start + t[:, None] * (goal - start), plo, phi)
    eps2 = 1e-14

    def unpack(v: np.ndarray) -> np.ndarray:
        pts = base.copy()
        pts[1 + rows, cols] = v
        return pts

    def fun(v: np.ndarray) -> tuple[float, np.ndarray]:
        pts = unpack(v)
        d = np.diff(pts, axis=0)
        ln = np.sqrt((d * d).sum(axis=1) + eps2)
        u = d / ln[:, None]
        g = np.zeros_like(pts)
        g[:-1] -= u
        g[1:] += u
        return float(ln.sum()), g[1 + rows, cols]

    x0 = base[1 + rows, cols]
    vlo, vhi = plo[rows, cols], phi[rows, cols]
    x = _projected_newton(fun, unpack, x0, vlo, vhi, free, tol) if method == "newton" else None
    if x is None:
        bounds = list(zip(vlo, vhi, strict=True))
        # a solve this small is ten times slower with a BLAS thread pool fighting over the cores
        with _blas_controller().limit(limits=1, user_api="blas"):
            res = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": 2000, "ftol": 1e-15, "gtol": tol})
        x = res.x
    pts = unpack(np.clip(x, vlo, vhi))
    sets = [np.arange(0, m, 2), np.arange(1, m, 2)]
    for _ in range(sweeps):
        for k in sets:
            if len(k):
                pts[k + 1] = _rect_min_v(pts[k], pts[k + 2], plo[k], phi[k], axis[k])
    return pts


def _shrunk(p: tuple[np.ndarray, np.ndarray, int], margin: float) -> tuple[np.ndarray, np.ndarray, int]:
    plo, phi, axis = p
    plo, phi = plo.copy(), phi.copy()
    for i in range(3):
        if i == axis:
            continue
        m = min(margin, 0.25 * (phi[i] - plo[i]))
        plo[i] += m
        phi[i] -= m
    return plo, phi, axis


# --------------------------------------------------------------------------- planning


@dataclass
class Route:
    """cells: the cell ids in order; polyline: (K, 3); length_m, duration_s; cost: the objective's
    graph cost; stream: the stream plan (``plan_stream``) or None without sizes; figures: every
    objective's figures for this route."""

    objective: str
    cells: list[int]
    polyline: np.ndarray
    length_m: float
    duration_s: float
    cost: float
    stream: dict | None
    figures: dict

    def to_json(self) -> dict:
        return {"objective": self.objective, "cells": self.cells, "polyline": self.polyline.round(6).tolist(),
                "length_m": round(self.length_m, 6), "duration_s": round(self.duration_s, 6),
                "cost": round(self.cost, 6), "stream": self.stream, "figures": self.figures}


def allowed_cells(g: CellGraph, vehicle: Vehicle) -> np.ndarray:
    if vehicle.band not in BANDS:
        raise RouteError(f"vehicle band must be one of {BANDS}", code="invalid_route", details={"band": vehicle.band})
    if not (math.isfinite(vehicle.speed_mps) and vehicle.speed_mps > 0):
        raise RouteError("vehicle speed_mps must be a positive number", code="invalid_route")
    if g.clearance_map_m is not None and vehicle.clearance_m > g.clearance_map_m + 1e-9:
        raise RouteError(f"the map's cells keep {g.clearance_map_m} m from every surface, less than the vehicle's "
                         f"{vehicle.clearance_m} m: build the cells with a larger clearance_m",
                         code="clearance_unavailable",
                         details={"map_clearance_m": g.clearance_map_m, "vehicle_clearance_m": vehicle.clearance_m})
    return np.ones(len(g), bool) if vehicle.band == "aerial" else (g.kinds == "ground")


def _locate(g: CellGraph, p: np.ndarray) -> int | None:
    """:func:`workers.navcells.locate` on the graph's boxes (cell ids are their indices)."""
    if not len(g) or not np.isfinite(p).all():
        return None
    hit = np.flatnonzero(((p >= g.lo) & (p < g.hi)).all(axis=1))
    if not len(hit):
        hit = np.flatnonzero(((p >= g.lo) & (p <= g.hi)).all(axis=1))
    return int(hit[0]) if len(hit) else None


def _endpoint(g: CellGraph, cells: Sequence[Cell], point: np.ndarray | int, allowed: np.ndarray, role: str
              ) -> tuple[int, np.ndarray]:
    if isinstance(point, (int, np.integer)):
        c = int(point)
        if not 0 <= c < len(g):
            raise RouteError(f"the {role} cell {c} does not exist", code="no_cell_at_point",
                             details={role: c, "cells": len(g)})
        p = g.centre[c].copy()
    else:
        p = np.asarray(point, float).reshape(3)
        found = _locate(g, p) if len(cells) == len(g) else locate(list(cells), p)
        if found is None:
            raise RouteError(f"the {role} point is in no free cell (inside or too near geometry, or outside the map)",
                             code="no_cell_at_point", details={role: p.tolist()})
        c = found
    if not allowed[c]:
        raise RouteError(f"the {role} cell {c} is {g.kinds[c]}, outside the vehicle's band", code="no_cell_in_band",
                         details={role: c, "kind": str(g.kinds[c])})
    return c, p


def route_figures(g: CellGraph, cells: list[int], polyline: np.ndarray, speed_mps: float,
                  params: RouteParams, tri: np.ndarray | None = None) -> dict:
    """Every objective's figures for one route, so routes can be compared."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    out: dict = {"length_m": round(float(seg.sum()), 6), "duration_s": round(float(seg.sum()) / speed_mps, 6),
                 "cells": len(cells)}
    if g.min_eigen is not None:
        lam = g.min_eigen[cells]
        out["worst_min_eigen"] = round(float(lam.min()), 6)
        out["mean_min_eigen"] = round(float(lam.mean()), 6)
        out["unobservable_cells"] = int((g.unobservable[cells] > 0).sum()) if g.unobservable is not None else None
    if g.surface_m is not None:
        out["least_cell_surface_m"] = round(float(g.surface_m[cells].min()), 6)
    dist = g.distance if tri is None else SurfaceDistance(tri)
    if dist is not None:
        out["clearance_m"] = round(float(polyline_clearance(dist, polyline)), 6)
    return out


def polyline_clearance(dist: SurfaceDistance, polyline: np.ndarray, step_m: float = 0.25) -> float:
    """The least distance from the polyline, sampled every ``step_m``, to a triangle."""
    polyline = np.asarray(polyline, np.float64)
    d = np.diff(polyline, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(d, axis=1) / step_m).astype(np.int64), 1)
    seg = np.repeat(np.arange(len(d)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + 1  # 1..n within each segment
    pts = polyline[seg] + (k / n[seg])[:, None] * d[seg]
    return float(dist(np.concatenate([polyline[:1], pts])).min())


class _Clock:
    """Adds the process time since the last lap to ``timings[key]`` (nothing when timings is None)."""

    def __init__(self, timings: dict | None):
        import time

        self.timings = timings
        self._now = time.process_time
        self.t = self._now() if timings is not None else 0.0

    def lap(self, key: str | None) -> None:
        if self.timings is None:
            return
        t = self._now()
        if key is not None:
            self.timings[key] = self.timings.get(key, 0.0) + t - self.t
        self.t = t


def plan_route(g: CellGraph, cells: Sequence[Cell], start: np.ndarray | int, goal: np.ndarray | int | Sequence[int],
               objective: str = "shortest", vehicle: Vehicle = Vehicle(), params: RouteParams = RouteParams(),
               *, tri: np.ndarray | None = None, search: str = "astar", timings: dict | None = None) -> Route:
    """The best route by ``objective`` from ``start`` to ``goal``.

    start, goal: a point (3,) map-local metres or a cell id; goal may also be a list of cell ids
    (plan to the best of them, e.g. the cells that see a point; the polyline ends at its centre).
    tri: triangles for the route's measured clearance (default: the graph's ``distance``).
    timings: when a dict, the process time (s) of each phase is added to its keys ``search``,
    ``string``, ``stream`` and ``figures`` (the clearance check). Raises RouteError.
    """
    clock = _Clock(timings)
    if objective not in OBJECTIVES:
        raise RouteError(f"objective must be one of {OBJECTIVES}", code="invalid_route",
                         details={"objective": objective})
    allowed = allowed_cells(g, vehicle)
    s, sp = _endpoint(g, cells, start, allowed, "start")
    if isinstance(goal, (list, tuple)) or (isinstance(goal, np.ndarray) and goal.ndim == 1 and goal.dtype.kind in "iu"):
        goals = sorted({int(c) for c in goal if 0 <= int(c) < len(g) and allowed[int(c)]})
        if not goals:
            raise RouteError("no goal cell is in the vehicle's band", code="no_cell_in_band",
                             details={"goals": [int(c) for c in goal]})
        goal_p = {c: g.centre[c].copy() for c in goals}
        if s in goal_p:
            goal_p[s] = sp.copy()
    else:
        assert not isinstance(goal, Sequence)  # a list of cells was handled above
        c, p = _endpoint(g, cells, goal, allowed, "goal")
        goals, goal_p = [c], {c: p}
    cost, hw = cost_model(g, objective, params)
    clock.lap(None)
    if search == "astar":
        found = astar(g, s, set(goals), sp, goal_p, cost, hw, allowed)
    elif search == "dijkstra":
        found = dijkstra(g, s, set(goals), sp, goal_p, cost, allowed)
    else:
        raise RouteError("search must be astar or dijkstra", code="invalid_route")
    if found is None:
        lab = components(g, allowed)
        raise RouteError("the goal is in a part of free space the start cannot reach (separate components)",
                         code="unreachable",
                         details={"start_cell": s, "goal_cells": goals[:20], "start_component": int(lab[s]),
                                  "goal_components": sorted({int(lab[c]) for c in goals})[:20]})
    total, path = found
    clock.lap("search")
    end = goal_p[path[-1]]
    portals = [_shrunk(g.edges[a][b], params.portal_margin_m) for a, b in zip(path[:-1], path[1:], strict=True)]
    poly = pull_string(sp, end, portals)
    # drop repeated points (a start on a portal)
    keep = np.ones(len(poly), bool)
    keep[1:] = np.linalg.norm(np.diff(poly, axis=0), axis=1) > 1e-9
    poly_k = poly[keep]
    if len(poly_k) < 2:
        poly_k = np.array([poly[0], poly[-1]])
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s_at = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s_at[-1])
    clock.lap("string")
    stream = None
    if g.sizes is not None and length > 0:
        visits = [Visit(c, float(s_at[k]), float(s_at[k + 1])) for k, c in enumerate(path)]
        split = PathSplit(visits=visits, length_m=length, outside_m=0.0, skipped_points=0,
                          vertex_s=s_at)
        stream = plan_stream(split, g.sizes, vehicle.speed_mps)
    clock.lap("stream")
    figures = route_figures(g, path, poly_k if len(poly_k) >= 2 else poly, vehicle.speed_mps, params, tri)
    clock.lap("figures")
    return Route(objective=objective, cells=[int(c) for c in path], polyline=poly_k, length_m=length,
                 duration_s=length / vehicle.speed_mps, cost=float(total), stream=stream, figures=figures)


def nav_graph(nav, sizes: Sizes | None = None, clearance_map_m: float | None = None,
              params: RouteParams = RouteParams()) -> CellGraph:
    """The full cell graph of a :class:`workers.navmap.NavMap` with every objective's cell figures."""
    g = build_graph(nav.cells, clearance_map_m=clearance_map_m)
    pvs = [nav.pvs(c.id) for c in nav.cells]
    g.min_eigen, g.unobservable = plane_information(nav.tri, nav.feature, pvs, params.min_eigen)
    if len(nav.tri):
        g.distance = SurfaceDistance(nav.tri)
        g.surface_m = g.distance(g.centre)
    else:
        g.surface_m = np.full(len(g), np.inf)
    g.sizes = sizes
    return g


def load_graph(map_dir) -> tuple[CellGraph, object]:
    """(the cell graph with every objective's figures and the map's served content sizes, its NavMap)
    of a built map directory."""
    from pathlib import Path

    from workers.celltiles import content_dir, load_cell_content
    from workers.navmap import load_nav
    from workers.stream import IndexSizes

    map_dir = Path(map_dir)
    nav = load_nav(map_dir)
    try:
        sizes: Sizes | None = IndexSizes(load_cell_content(content_dir(map_dir)))
    except FileNotFoundError:
        sizes = None
    clearance = (nav.params.get("cells") or {}).get("clearance_m")
    return nav_graph(nav, sizes, float(clearance) if clearance is not None else None), nav
