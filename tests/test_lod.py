"""The LOD metric (workers/lod.py): L_max = max over a box and a triangle of cos φ / d against a
brute-force maximum (dense and random samples of both, then SciPy's SLSQP from the best pairs) on
hundreds of seeded configurations, against values computed by hand, and through exact identities
(splitting the box or the triangle, symmetries); then quantisation and the per-feature rows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from schemas.cells import CellLod
from schemas.errors import InputError
from workers.lod import LEVELS, LodParams, Triangles, feature_lod, l_max, l_max_cells, prepare, quantize

# ----------------------------------------------------------------------------------------------
# the brute-force maximum

_G = np.linspace(0.0, 1.0, 6)
_BOX_GRID = np.stack(np.meshgrid(_G, _G, _G, indexing="ij"), -1).reshape(-1, 3)
_TRI_GRID = np.array([(a, b) for a in np.linspace(0, 1, 9) for b in np.linspace(0, 1, 9) if a + b <= 1 + 1e-12])


def _l(p: np.ndarray, q: np.ndarray, n: np.ndarray, two_sided: bool) -> np.ndarray:
    v = p - q
    with np.errstate(divide="ignore", invalid="ignore"):
        val = (v @ n) / (v * v).sum(-1)
    return np.nan_to_num(np.abs(val) if two_sided else val, nan=-np.inf)


def brute_force(tri: np.ndarray, lo: np.ndarray, hi: np.ndarray, two_sided: bool, rng: np.random.Generator,
                starts: int = 2, cap: float = math.inf) -> float:
    """A lower bound of L_max close to it: the best of 216 grid + 300 random viewpoints against 45
    grid + 150 random triangle points, then SLSQP over (p, barycentric a, b) from the best pairs
    (skipped when the samples already reach ``cap``)."""
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n)
    p = lo + np.concatenate([_BOX_GRID, rng.random((300, 3))]) * (hi - lo)
    ab = rng.random((150, 2))
    flip = ab.sum(1) > 1
    ab[flip] = 1 - ab[flip][:, ::-1]
    ab = np.concatenate([_TRI_GRID, ab])
    q = tri[0] + ab[:, :1] * e1 + ab[:, 1:] * e2
    # all pairs at once: n·(p - q) and |p - q|² from products (rounding is harmless for the start points)
    num = (p @ n)[:, None] - (q @ n)[None, :]
    d2 = np.maximum((p * p).sum(1)[:, None] + (q * q).sum(1)[None, :] - 2.0 * p @ q.T, 1e-300)
    vals = np.abs(num / d2) if two_sided else num / d2
    top = np.argpartition(vals.ravel(), -20)[-20:]
    order = top[np.argsort(vals.ravel()[top])[::-1]]
    best = max(float(vals.ravel()[order[0]]), 0.0)
    if best >= cap:
        return best
    bounds = [(lo[i], hi[i]) for i in range(3)] + [(0.0, 1.0), (0.0, 1.0)]
    cons = [{"type": "ineq", "fun": lambda x: 1.0 - x[3] - x[4], "jac": lambda x: np.array([0, 0, 0, -1.0, -1.0])}]
    seen: list[np.ndarray] = []
    for flat in order[:20]:
        i, j = divmod(int(flat), len(q))
        x0 = np.concatenate([p[i], ab[j]])
        if any(np.abs(x0 - s).max() < 1e-6 for s in seen) or not np.isfinite(vals[i, j]):
            continue
        seen.append(x0)
        sign = -1.0 if two_sided and (p[i] - q[j]) @ n < 0 else 1.0

        def f(x: np.ndarray, sign: float = sign) -> tuple[float, np.ndarray]:
            v = x[:3] - tri[0] - x[3] * e1 - x[4] * e2
            d2 = max(v @ v, 1e-300)
            lv = sign * (v @ n) / d2
            gp = sign * (n / d2 - 2.0 * (v @ n) * v / d2**2)
            return -lv, -np.concatenate([gp, [-gp @ e1, -gp @ e2]])

        with np.errstate(all="ignore"):
            res = minimize(f, x0, jac=True, method="SLSQP", bounds=bounds, constraints=cons,
                           options={"ftol": 1e-15, "maxiter": 300})
        x = np.clip(res.x, [b[0] for b in bounds], [b[1] for b in bounds])
        if x[3] + x[4] > 1:
            x[3:] /= x[3] + x[4]
        qx = tri[0] + x[3] * e1 + x[4] * e2
        best = max(best, float(_l(x[:3], qx, n, two_sided)))
        if len(seen) == starts:
            break
    return best


def _random_triangle(rng: np.random.Generator, size: float) -> np.ndarray:
    while True:
        t = rng.normal(size=(3, 3)) * size
        if np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0])) > 0.05 * size * size:
            return t


def _frame(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Centroid, unit normal, two in-plane unit axes and the circumradius bound of a triangle."""
    c = tri.mean(0)
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    n /= np.linalg.norm(n)
    a = tri[0] - c
    a /= np.linalg.norm(a)
    return c, n, a, np.cross(n, a), float(np.linalg.norm(tri - c, axis=1).max())


def _config(kind: str, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    rng = np.random.default_rng([17, seed, len(kind)])
    tri = _random_triangle(rng, rng.uniform(0.5, 6.0))
    c, n, a, b, rad = _frame(tri)
    size = rng.uniform(0.0, 4.0, 3) * (rng.random(3) > 0.15)
    ang = rng.uniform(0, 2 * math.pi)
    side = rng.choice([-1.0, 1.0])
    if kind == "front":  # the whole box on one side of the plane, anywhere over or near the triangle
        h = rng.uniform(0.3, 15.0)
        centre = c + side * (h + np.abs(n) @ size / 2) * n + rng.uniform(0, 2 * rad) * (math.cos(ang) * a + math.sin(ang) * b)
    elif kind == "straddle":  # the box crosses the plane beside the triangle (never touching it)
        off = rad + np.linalg.norm(size) / 2 + rng.uniform(0.2, 10.0)
        centre = c + off * (math.cos(ang) * a + math.sin(ang) * b) + rng.uniform(-0.4, 0.4) * np.abs(n) @ size * n
    elif kind == "grazing":  # just off the plane, far beside the triangle: cos φ small
        off = rad + np.linalg.norm(size) / 2 + rng.uniform(3.0, 40.0)
        h = np.abs(n) @ size / 2 + rng.uniform(0.01, 0.5)
        centre = c + off * (math.cos(ang) * a + math.sin(ang) * b) + side * h * n
    elif kind == "far":
        d = rng.normal(size=3)
        centre = c + rng.uniform(50.0, 500.0) * d / np.linalg.norm(d)
    else:
        raise AssertionError(kind)
    return tri, centre - size / 2, centre + size / 2, bool(rng.random() < 0.5)


def _axis_config(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Integer corners: edges parallel to the axes, box faces in the triangle's plane, shared coordinates."""
    rng = np.random.default_rng([23, seed])
    while True:
        tri = rng.integers(-3, 4, size=(3, 3)).astype(float)
        if rng.random() < 0.5:
            tri[:, rng.integers(3)] = rng.integers(-2, 3)  # a triangle in an axis plane
        if np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0])) > 0.5:
            break
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    while True:
        lo = rng.integers(-4, 4, size=3).astype(float)
        hi = lo + rng.integers(0, 3, size=3) * rng.choice([0.5, 1.0])
        corners = np.array(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij")).reshape(3, -1).T
        if np.abs((corners - tri[0]) @ n).max() > 0:  # not a box of viewpoints all in the plane
            return tri, lo, hi, bool(rng.random() < 0.5)


CAP = 20.0  # 1 / d_min of the brute-force comparisons: far above every L they reach, except touching


def _check(tri: np.ndarray, lo: np.ndarray, hi: np.ndarray, two_sided: bool, seed: int) -> tuple[float, float]:
    ours = float(l_max(tri[None], lo, hi, two_sided=two_sided, d_min_m=1.0 / CAP)[0])
    brute = min(brute_force(tri, lo, hi, two_sided, np.random.default_rng(seed), cap=CAP), CAP)
    assert ours >= brute - 1e-9, (ours, brute, tri.tolist(), lo.tolist(), hi.tolist(), two_sided)
    assert ours <= brute * (1 + 1e-6) + 1e-12, (ours, brute, tri.tolist(), lo.tolist(), hi.tolist(), two_sided)
    return ours, brute


@pytest.mark.parametrize("kind", ["front", "straddle", "grazing", "far"])
def test_matches_the_brute_force_maximum(kind):
    seen = []
    for seed in range(40):
        tri, lo, hi, two = _config(kind, seed)
        seen.append(_check(tri, lo, hi, two, seed)[0])
    assert max(seen) < CAP  # none of these configurations touches its triangle
    if kind == "grazing":
        assert max(seen) < 0.2


def test_matches_the_brute_force_maximum_on_axis_aligned_geometry():
    capped = 0
    for seed in range(60):
        tri, lo, hi, two = _axis_config(seed)
        ours, _ = _check(tri, lo, hi, two, seed)
        capped += ours == CAP
    assert 0 < capped < 30  # some boxes touch their triangle, most do not


def test_batches_agree_with_single_evaluations():
    rng = np.random.default_rng(5)
    tri = np.stack([_random_triangle(rng, 3.0) + rng.uniform(-20, 20, 3) for _ in range(300)])
    lo = rng.uniform(-5, 5, 3)
    hi = lo + rng.uniform(0, 6, 3)
    batch = l_max(tri, lo, hi, d_min_m=0.0)
    one = np.array([l_max(t[None], lo, hi, d_min_m=0.0)[0] for t in tri])
    np.testing.assert_array_equal(batch, one)
    # one box per triangle, and prepared triangles (whole or taken) give the same values
    per = l_max(tri, np.tile(lo, (300, 1)), np.tile(hi, (300, 1)), d_min_m=0.0)
    np.testing.assert_array_equal(per, batch)
    prep = prepare(tri)
    np.testing.assert_array_equal(l_max(prep, lo, hi, d_min_m=0.0), batch)
    idx = rng.permutation(300)[:100]
    np.testing.assert_array_equal(l_max(prep.take(idx), lo, hi, d_min_m=0.0), batch[idx])
    assert prepare(prep) is prep and prep.count == 300
    # many cells at once, small sets batched with one box per pair, large ones alone
    sets = [rng.choice(300, k, replace=False) for k in (0, 5, 40, 300, 17, 120)]
    los = rng.uniform(-5, 5, (6, 3))
    his = los + rng.uniform(0, 6, (6, 3))
    want = [l_max(tri[x], los[i], his[i]) for i, x in enumerate(sets)]
    for source in (tri, prep):
        got = l_max_cells(source, sets, los, his, batch=200)
        assert [len(g) for g in got] == [len(x) for x in sets]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
    with pytest.raises(InputError):
        l_max_cells(tri, [np.array([300])], los[:1], his[:1])
    # and the brute force agrees with a sample of them
    for i in range(0, 300, 60):
        assert batch[i] >= brute_force(tri[i], lo, hi, True, rng) - 1e-9


# ----------------------------------------------------------------------------------------------
# values computed by hand

BIG = np.array([[-100.0, -100.0, 0.0], [100.0, -100.0, 0.0], [0.0, 100.0, 0.0]])  # z = 0, normal +z


@pytest.mark.parametrize("d", [0.7, 3.0, 25.0])
def test_point_on_the_normal_of_a_large_triangle_sees_it_at_one_over_d(d):
    p = np.array([1.0, 2.0, d])
    assert l_max(BIG[None], p, p, two_sided=False, d_min_m=0)[0] == pytest.approx(1 / d, rel=1e-12)
    # from behind: nothing one-sided, the same two-sided
    assert l_max(BIG[None], -p, -p, two_sided=False, d_min_m=0)[0] == 0.0
    assert l_max(BIG[None], -p, -p, two_sided=True, d_min_m=0)[0] == pytest.approx(1 / d, rel=1e-12)
    # a box over the triangle: the lowest face counts
    box = l_max(BIG[None], p - [3, 3, 0], p + [3, 3, 10], d_min_m=0)[0]
    assert box == pytest.approx(1 / d, rel=1e-12)


def test_grazing_viewpoint_beside_the_triangle():
    # unit-height viewpoint 10 m beyond the edge y = -100 of BIG: nearest point on the edge,
    # cos φ / d = h / (h² + D²)
    p = np.array([0.0, -110.0, 1.0])
    assert l_max(BIG[None], p, p, d_min_m=0)[0] == pytest.approx(1 / 101, rel=1e-12)
    # a box of such viewpoints, z in [0.5, 2]: the best height is h = D when allowed, else the nearest
    box = l_max(BIG[None], [0.0, -120.0, 0.5], [0.0, -110.0, 2.0], d_min_m=0)[0]
    assert box == pytest.approx(2 / (4 + 100), rel=1e-12)
    tall = l_max(BIG[None], [0.0, -120.0, 0.5], [0.0, -110.0, 30.0], d_min_m=0)[0]
    assert tall == pytest.approx(1 / 20, rel=1e-12)  # h = D = 10: L = 1 / (2 D)
    # in the plane, beside the triangle: seen edge-on
    assert l_max(BIG[None], [0.0, -120.0, 0.0], [5.0, -110.0, 0.0], d_min_m=0)[0] == 0.0


def test_box_beside_a_vertical_edge_of_a_wall():
    # wall x = 0 (normal +x), edge x=0, y=10, z in [0, 10]; boxes beyond y = 10 at in-plane distance
    # rho0 from the edge, x in [a, b]: L = x / (x² + rho0²), maximised at x = clamp(rho0, a, b)
    wall = np.array([[0.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 10.0, 10.0]])
    for a, b, rho0 in [(0.5, 8.0, 3.0), (4.0, 8.0, 3.0), (0.2, 1.0, 3.0)]:
        x = min(max(rho0, a), b)
        got = l_max(wall[None], [a, 10 + rho0, 2.0], [b, 10 + rho0 + 5, 3.0], d_min_m=0)[0]
        assert got == pytest.approx(x / (x * x + rho0 * rho0), rel=1e-12)


def test_touching_boxes_get_the_cap_and_degenerate_triangles_zero():
    tri = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 4.0, 1.0]])
    around = (np.array([-1.0, -1.0, -1.0]), np.array([5.0, 5.0, 5.0]))  # contains the triangle
    corner = (np.array([4.0, -2.0, -2.0]), np.array([6.0, 0.0, 0.0]))  # touches vertex 1 only
    for lo, hi in (around, corner):
        assert l_max(tri[None], lo, hi)[0] == 2.0  # default d_min_m = 0.5
        assert l_max(tri[None], lo, hi, d_min_m=0.25)[0] == 4.0
        assert l_max(tri[None], lo, hi, LodParams(d_min_m=0.0))[0] == math.inf
    assert l_max(tri[None], corner[0], corner[1], two_sided=False)[0] == 2.0
    # the cap is the value, not a distance: a point 0.4 m over the triangle sees it at the cap too
    p = np.array([1.0, 1.0, 0.25 + 0.4])
    assert l_max(tri[None], p, p)[0] == 2.0
    flat = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    dup = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(l_max(np.stack([flat, dup]), around[0], around[1]), [0.0, 0.0])
    assert l_max(np.zeros((0, 3, 3)), around[0], around[1]).shape == (0,)


def test_invalid_input_is_rejected():
    tri = BIG[None]
    with pytest.raises(InputError) as e:
        l_max(np.zeros((2, 3)), np.zeros(3), np.ones(3))
    assert e.value.code == "invalid_triangles"
    with pytest.raises(InputError):
        l_max(np.full((1, 3, 3), np.nan), np.zeros(3), np.ones(3))
    for lo, hi in [(np.ones(3), np.zeros(3)), (np.zeros(2), np.ones(2)), (np.zeros(3), np.array([1, np.inf, 1]))]:
        with pytest.raises(InputError) as e:
            l_max(tri, lo, hi)
        assert e.value.code == "invalid_box"
    with pytest.raises(InputError) as e:
        LodParams(fine_l=0.01, medium_l=0.1)
    assert e.value.code == "invalid_lod_params"
    with pytest.raises(InputError):
        l_max(tri, np.zeros(3), np.ones(3), d_min_m=-1.0)


# ----------------------------------------------------------------------------------------------
# exact identities

coord = st.floats(-8, 8, allow_nan=False).map(lambda x: round(x, 3))
vec = st.tuples(coord, coord, coord)
HYP = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _tri(vs) -> np.ndarray:
    t = np.array(vs, dtype=float)
    if np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0])) < 0.05:
        t[2] += [0.7, -1.1, 0.9]
    return t


def _lm(tri: np.ndarray, lo, hi, two_sided: bool = True) -> float:
    return float(l_max(np.asarray(tri)[None], np.asarray(lo, float), np.asarray(hi, float), two_sided=two_sided,
                       d_min_m=0.01)[0])


@HYP
@given(st.tuples(vec, vec, vec), vec, st.tuples(*[st.floats(0, 6, allow_nan=False)] * 3), st.integers(0, 2),
       st.floats(0, 1), st.booleans())
def test_the_maximum_over_a_box_is_the_larger_of_its_halves(vs, lo, size, axis, frac, two_sided):
    tri = _tri(vs)
    lo = np.array(lo)
    hi = lo + np.array(size)
    cut = lo[axis] + frac * (hi[axis] - lo[axis])
    hi1, lo2 = hi.copy(), lo.copy()
    hi1[axis] = lo2[axis] = cut
    whole = _lm(tri, lo, hi, two_sided)
    halves = max(_lm(tri, lo, hi1, two_sided), _lm(tri, lo2, hi, two_sided))
    assert whole == pytest.approx(halves, rel=1e-9, abs=1e-12)


@HYP
@given(st.tuples(vec, vec, vec), vec, st.tuples(*[st.floats(0, 6, allow_nan=False)] * 3), st.integers(0, 2),
       st.floats(0.01, 0.99), st.booleans())
def test_the_maximum_over_a_triangle_is_the_larger_of_its_parts(vs, lo, size, edge, frac, two_sided):
    tri = _tri(vs)
    lo = np.array(lo)
    hi = lo + np.array(size)
    a, b, c = tri[edge], tri[(edge + 1) % 3], tri[(edge + 2) % 3]
    m = a + frac * (b - a)
    whole = _lm(tri, lo, hi, two_sided)
    parts = max(_lm(np.stack([a, m, c]), lo, hi, two_sided), _lm(np.stack([m, b, c]), lo, hi, two_sided))
    assert whole == pytest.approx(parts, rel=1e-9, abs=1e-12)


@HYP
@given(st.tuples(vec, vec, vec), vec, st.tuples(*[st.floats(0, 6, allow_nan=False)] * 3),
       st.tuples(st.integers(-50, 50), st.integers(-50, 50), st.integers(-50, 50)))
def test_symmetries(vs, lo, size, shift):
    tri = _tri(vs)
    lo = np.array(lo)
    hi = lo + np.array(size)
    one = _lm(tri, lo, hi, False)
    other = _lm(tri[::-1], lo, hi, False)  # the other side of the plane
    assert _lm(tri, lo, hi, True) == pytest.approx(max(one, other), rel=1e-12)
    assert _lm(tri[[1, 2, 0]], lo, hi, False) == pytest.approx(one, rel=1e-9, abs=1e-12)
    s = np.array(shift, float)
    assert _lm(tri + s, lo + s, hi + s, False) == pytest.approx(one, rel=1e-7, abs=1e-12)
    # twice the size, half the value (the cap scales too: d_min 0.01 becomes 0.02)
    twice = float(l_max(2 * tri[None], 2 * lo, 2 * hi, two_sided=False, d_min_m=0.02)[0])
    assert twice == pytest.approx(one / 2, rel=1e-9, abs=1e-12)
    # a larger box never sees less
    assert _lm(tri, lo - 1, hi + 0.5, False) >= one


# ----------------------------------------------------------------------------------------------
# quantisation and per-feature rows


def test_quantize_on_the_default_thresholds():
    lv = np.array([5.0, 0.1, 0.0999, 0.025, 0.0249, 0.0, np.nan])
    np.testing.assert_array_equal(quantize(lv), [0, 0, 1, 1, 2, 2, 2])
    assert [LEVELS[c] for c in quantize(lv)[:5]] == ["fine", "fine", "medium", "medium", "coarse"]
    assert quantize(lv).dtype == np.uint8
    np.testing.assert_array_equal(quantize(lv, (1.0, 0.01)), quantize(lv, LodParams(fine_l=1.0, medium_l=0.01)))
    np.testing.assert_array_equal(quantize(lv, (1.0, 0.01)), [0, 1, 1, 1, 1, 2, 2])
    with pytest.raises(InputError):
        quantize(lv, (0.01, 0.1))


def test_feature_lod_rows_fit_the_cell_lod_answer():
    lv = np.array([0.01, 0.3, 0.02, 0.05, 0.001, 0.0])
    feature = np.array([4, 4, -1, 7, 7, -1])
    fl = feature_lod(lv, feature)
    np.testing.assert_array_equal(fl.feature, [-1, 4, 7])
    np.testing.assert_allclose(fl.l_max, [0.02, 0.3, 0.05])
    assert fl.rows() == [{"feature": -1, "lod": "coarse", "l_max": 0.02}, {"feature": 4, "lod": "fine", "l_max": 0.3},
                         {"feature": 7, "lod": "medium", "l_max": 0.05}]
    body = fl.to_json(12)
    assert body["cell_id"] == 12 and body["levels"] == list(LEVELS)
    assert body["thresholds"] == [0.1, 0.025]
    CellLod.model_validate(body)
    assert feature_lod(np.zeros(0), np.zeros(0, int)).rows() == []
    with pytest.raises(InputError):
        feature_lod(lv, feature[:3])


def test_per_feature_values_of_a_cell_from_a_triangle_soup():
    # a 10 m wall split in two features, a cell 5 m in front of feature 0 and 20 m from feature 1
    tri = np.array([[[0, 0, 0], [0, 10, 0], [0, 0, 10]], [[0, 10, 0], [0, 10, 10], [0, 0, 10]],
                    [[0, 40, 0], [0, 50, 0], [0, 40, 10]]], dtype=float)
    feature = np.array([0, 0, 1])
    lo, hi = np.array([5.0, 2.0, 2.0]), np.array([9.0, 6.0, 6.0])
    fl = feature_lod(l_max(Triangles.from_array(tri), lo, hi), feature)
    assert fl.l_max[0] == pytest.approx(1 / 5)
    assert fl.l_max[1] == pytest.approx(9 / (81 + 34**2))  # nearest wall point (0, 40, z): D = 34, h = 9 the nearest to D
    assert [LEVELS[c] for c in fl.lod] == ["fine", "coarse"]
