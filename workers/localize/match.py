"""Matching a scan's planes to the map's: the dissertation's descriptor matcher and ours.

Both compare descriptors D = [n, d, I] (normal, offset, inlier count). Scan planes are in the sensor
frame, oriented so the sensor lies on their positive side (d > 0); a map plane is oriented the same
way for a candidate pose (the side of the plane the sensor is on).

**Descriptor matcher** (:func:`descriptor_match`, the dissertation's Equations 6.1–6.4). Each scan
plane is taken into the map frame with the prior pose, ``n_w = R₀ n_s``, ``d_w = d_s - n_w · t₀``,
and compared with every map plane:

- 6.1 angle: the angle between the normals, as lines, θ ≤ 5°;
- 6.2 offset: |d_w - d_m| ≤ 3 cm;
- 6.3 inliers: |I_s / max I_s - I_m / max I_m| ≤ 0.4 (the counts of a scan and of a map differ by
  orders of magnitude, so each is taken relative to the largest of its own set);
- 6.4 similarity: the mean of (1 - θ/5°), (1 - Δd/3 cm) and (1 - ΔI/0.4); the map plane of best
  similarity passing all three gates is the match. Matches are independent of each other.

**Consistent matcher** (:func:`consistent_match`, ours). Candidates are map planes compatible with
the prior (within ``gate_sigma`` of the prior's position uncertainty along the plane's normal, within
range, and, given a prior rotation, with a compatible normal and a support near where the scan saw
the plane). Pose hypotheses come from pairs of candidates whose scan normals are at least
``pair_min_angle_deg`` apart and make the same angle as their map normals: such a pair fixes the
rotation, and the translation along both normals. Each hypothesis is scored by the scan planes it
explains (normal within ``angle_deg``, offset within ``offset_m``, scan support inside the map
plane's support box; along the axes the pair leaves to the prior, within ``gate_sigma`` of the
hypothesis' uncertainty): the sum of √inliers of those planes. The ``refine_top`` best hypotheses
(ties broken by the Mahalanobis distance to the prior) are refined: their consistent matches give
a least-squares pose, again until the matches stop changing (at most ``refine_iterations``
times), and are scored again. The refined pose explaining the most wins; among equals, the one of
least weighted squared residual plus Mahalanobis distance to the prior (a pose a few centimetres
off that took a near-duplicate map plane loses to the one that fits). A set of matches is thus
accepted only when it agrees on one pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workers.localize.pose import PlanePose, pose_from_planes, rotation_angle
from workers.localize.scanplanes import ScanPlanes

#: offset noise of a matched plane: map and scan fit errors, σ² = SIGMA0² + SIGMA_PT² / inliers
SIGMA0_M = 0.02
SIGMA_PT_M = 0.3


@dataclass(frozen=True)
class MapPlanes:
    """The map's planes: normals (M, 3) unit, offsets (M,), inliers (M,), support boxes lo, hi (M, 3)
    (of each outline) and ids (M,), in the map-local frame."""

    normals: np.ndarray
    offsets: np.ndarray
    inliers: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    ids: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets)

    @classmethod
    def from_planes(cls, planes) -> MapPlanes:
        """From objects with ``id``, ``normal``, ``offset``, ``inliers``, ``boundary`` (workers.planes.Plane,
        schemas.planes.PlanePublic)."""
        planes = list(planes)
        if not planes:
            z = np.zeros((0, 3))
            return cls(z, np.zeros(0), np.zeros(0, np.int64), z, z, np.zeros(0, np.int64))
        b = [np.asarray(p.boundary, float).reshape(-1, 3) for p in planes]
        return cls(normals=np.array([p.normal for p in planes], float),
                   offsets=np.array([p.offset for p in planes], float),
                   inliers=np.array([p.inliers for p in planes], np.int64),
                   lo=np.array([r.min(axis=0) for r in b]), hi=np.array([r.max(axis=0) for r in b]),
                   ids=np.array([p.id for p in planes], np.int64))


@dataclass(frozen=True)
class Prior:
    """What is known before matching: position (3,) with covariance (3, 3); optionally the rotation
    (3, 3) with an isotropic standard deviation (rad)."""

    position: np.ndarray
    position_cov: np.ndarray
    rotation: np.ndarray | None = None
    rotation_sigma_rad: float = math.radians(2.0)


@dataclass(frozen=True)
class MatchParams:
    """Angles in degrees, lengths in metres (see the module docstring)."""

    angle_deg: float = 3.0
    offset_m: float = 0.25
    support_m: float = 2.0
    gate_sigma: float = 3.0
    gate_offset_m: float = 1.0
    gate_angle_deg: float = 4.0
    max_range_m: float = 100.0
    pair_min_angle_deg: float = 25.0
    pair_angle_tol_deg: float = 4.0
    max_hypotheses: int = 800
    refine_top: int = 8
    refine_iterations: int = 6
    rotation_prior_weight: float = 0.05
    min_matches: int = 2


@dataclass(frozen=True)
class Match:
    """scan (k,) scan-plane indices matched to map (k,) map-plane indices; n_m (k, 3), d_m (k,) the
    map planes oriented like the scan planes; d_s (k,) the scan planes' offsets; w (k,) offset
    weights (1/m²); pose: the least-squares
    pose with the prior (None when nothing matched); score and hypotheses tried (ours only)."""

    scan: np.ndarray
    map: np.ndarray
    n_m: np.ndarray
    d_m: np.ndarray
    d_s: np.ndarray
    w: np.ndarray
    pose: PlanePose | None
    score: float = 0.0
    hypotheses: int = 0

    def __len__(self) -> int:
        return len(self.scan)


def plane_weights(inliers: np.ndarray) -> np.ndarray:
    return 1.0 / (SIGMA0_M**2 + SIGMA_PT_M**2 / np.maximum(np.asarray(inliers, float), 1.0))


def _empty() -> Match:
    return Match(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0), None)


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)


def _finish(scan: ScanPlanes, mp: MapPlanes, si: np.ndarray, mj: np.ndarray, n_m: np.ndarray, d_m: np.ndarray,
            prior: Prior | None, params: MatchParams, score: float = 0.0, hyps: int = 0) -> Match:
    if not len(si):
        return Match(si, mj, n_m, d_m, np.zeros(0), np.zeros(0), None, score, hyps)
    w = plane_weights(scan.inliers[si])
    pose = pose_from_planes(scan.normals[si], scan.offsets[si], n_m, d_m, w,
                            prior_rotation=None if prior is None else prior.rotation,
                            prior_position=None if prior is None else prior.position,
                            prior_info=None if prior is None else np.linalg.inv(prior.position_cov),
                            rotation_prior_weight=params.rotation_prior_weight if prior is not None
                            and prior.rotation is not None else 0.0)
    return Match(si, mj, n_m, d_m, scan.offsets[si], w, pose, score, hyps)


# ----------------------------------------------------------------------------------------------
# the dissertation's descriptor matcher


@dataclass(frozen=True)
class DescriptorParams:
    """The gates of Equations 6.1–6.3: angle (degrees), offset (m), relative inlier count."""

    angle_deg: float = 5.0
    offset_m: float = 0.03
    inliers: float = 0.4


def descriptor_similarity(scan: ScanPlanes, mp: MapPlanes, rotation: np.ndarray, position: np.ndarray,
                          params: DescriptorParams = DescriptorParams()) -> tuple[np.ndarray, np.ndarray]:
    """(similarity (S, M), NaN where a gate fails; sign (S, M) that orients each map plane like the
    scan plane) of Equations 6.1–6.4 with the scan taken into the map frame by (rotation, position)."""
    n_w = scan.normals @ np.asarray(rotation, float).T
    d_w = scan.offsets - n_w @ np.asarray(position, float)
    dot = n_w @ mp.normals.T
    sign = np.where(dot < 0, -1.0, 1.0)
    theta = np.degrees(np.arccos(np.clip(np.abs(dot), 0.0, 1.0)))
    dd = np.abs(d_w[:, None] - sign * mp.offsets[None, :])
    ri_s = scan.inliers / max(float(scan.inliers.max(initial=0)), 1.0)
    ri_m = mp.inliers / max(float(mp.inliers.max(initial=0)), 1.0)
    di = np.abs(ri_s[:, None] - ri_m[None, :])
    ok = (theta <= params.angle_deg) & (dd <= params.offset_m) & (di <= params.inliers)
    sim = ((1 - theta / params.angle_deg) + (1 - dd / params.offset_m) + (1 - di / params.inliers)) / 3.0
    return np.where(ok, sim, np.nan), sign


def descriptor_match(scan: ScanPlanes, mp: MapPlanes, prior: Prior, params: DescriptorParams = DescriptorParams(),
                     match_params: MatchParams = MatchParams()) -> Match:
    """The dissertation's matcher: per scan plane, the map plane of best similarity (Eq. 6.4)."""
    if not len(scan) or not len(mp) or prior.rotation is None:
        return _empty()
    sim, sign = descriptor_similarity(scan, mp, prior.rotation, prior.position, params)
    has = ~np.isnan(sim).all(axis=1)
    si = np.flatnonzero(has)
    if not len(si):
        return _empty()
    mj = np.nanargmax(sim[si], axis=1)
    s = sign[si, mj]
    return _finish(scan, mp, si, mj, mp.normals[mj] * s[:, None], mp.offsets[mj] * s, prior, match_params,
                   score=float(np.nansum(sim[si, mj])))


# ----------------------------------------------------------------------------------------------
# ours: geometrically consistent matches


@dataclass(frozen=True)
class _Candidates:
    si: np.ndarray
    mj: np.ndarray
    n_m: np.ndarray
    d_m: np.ndarray


def _candidates(scan: ScanPlanes, mp: MapPlanes, prior: Prior, p: MatchParams) -> _Candidates:
    t0 = np.asarray(prior.position, float)
    cov = np.asarray(prior.position_cov, float)
    side = mp.normals @ t0 + mp.offsets
    s = np.where(side < 0, -1.0, 1.0)
    n_o, d_o = mp.normals * s[:, None], mp.offsets * s
    dist0 = np.abs(side)
    sig = np.sqrt(np.einsum("mi,ij,mj->m", n_o, cov, n_o))
    pos_sig = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))
    reach = _box_distance(t0, mp.lo, mp.hi) <= p.max_range_m + p.gate_sigma * pos_sig
    ok = (np.abs(scan.offsets[:, None] - dist0[None, :]) <= p.gate_sigma * sig[None, :] + p.gate_offset_m)
    ok &= reach[None, :]
    if prior.rotation is not None:
        r0 = np.asarray(prior.rotation, float)
        n_pred = scan.normals @ r0.T
        ang = math.radians(p.gate_angle_deg) + p.gate_sigma * prior.rotation_sigma_rad
        ok &= n_pred @ n_o.T >= math.cos(ang)
        has_c = np.isfinite(scan.centroids).all(axis=1)
        if has_c.any():
            c_w = scan.centroids @ r0.T + t0
            slack = (p.support_m + p.gate_sigma * pos_sig
                     + np.linalg.norm(np.nan_to_num(scan.centroids), axis=1) * ang)
            dist = _box_distance(c_w[:, None, :], mp.lo[None], mp.hi[None])
            ok &= ~has_c[:, None] | (dist <= slack[:, None])
    si, mj = np.nonzero(ok)
    return _Candidates(si, mj, n_o[mj], d_o[mj])


def _wahba_batch(a_s: np.ndarray, a_m: np.ndarray, prior: np.ndarray | None, prior_w: float) -> np.ndarray:
    """(H, 3, 3) rotations from (H, k, 3) oriented normal pairs."""
    b = np.einsum("hki,hkj->hij", a_m, a_s)
    if prior is not None and prior_w > 0:
        b = b + prior_w * prior[None]
    u, _s, vt = np.linalg.svd(b)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    fix = np.ones((len(b), 3))
    fix[:, 2] = d
    return (u * fix[:, None, :]) @ vt


def consistent_match(scan: ScanPlanes, mp: MapPlanes, prior: Prior, params: MatchParams = MatchParams()) -> Match:
    """Ours: the largest set of matches that agree on one pose (see the module docstring)."""
    p = params
    if not len(scan) or not len(mp):
        return _empty()
    c = _candidates(scan, mp, prior, p)
    if not len(c.si):
        return _empty()
    t0 = np.asarray(prior.position, float)
    info0 = np.linalg.inv(np.asarray(prior.position_cov, float))
    r0 = None if prior.rotation is None else np.asarray(prior.rotation, float)
    w_s = np.sqrt(np.maximum(scan.inliers, 1).astype(float))
    w_off = plane_weights(scan.inliers)
    ns = scan.normals[c.si]
    # hypotheses from pairs of candidates of two scan planes with distinct normals, same angle in the map
    a, b = np.triu_indices(len(c.si), k=1)
    keep = (c.si[a] != c.si[b]) & (c.mj[a] != c.mj[b])
    a, b = a[keep], b[keep]
    cs = (ns[a] * ns[b]).sum(1)
    cm = (c.n_m[a] * c.n_m[b]).sum(1)
    keep = (np.abs(cs) <= math.cos(math.radians(p.pair_min_angle_deg)))
    keep &= np.abs(np.arccos(np.clip(cs, -1, 1)) - np.arccos(np.clip(cm, -1, 1))) <= math.radians(p.pair_angle_tol_deg)
    a, b = a[keep], b[keep]
    if len(a) > p.max_hypotheses:
        top = np.argsort(-(w_s[c.si[a]] * w_s[c.si[b]]), kind="stable")[: p.max_hypotheses]
        a, b = a[top], b[top]
    rots, trans, covs = [], [], []
    if len(a):
        pw = p.rotation_prior_weight if r0 is not None else 0.0
        r = _wahba_batch(np.stack([ns[a], ns[b]], 1), np.stack([c.n_m[a], c.n_m[b]], 1), r0, pw)
        if r0 is not None:
            cosang = (np.einsum("hij,ij->h", r, r0) - 1) / 2
            lim = math.radians(p.gate_angle_deg) + p.gate_sigma * prior.rotation_sigma_rad
            ok = cosang >= math.cos(lim)
            r, a, b = r[ok], a[ok], b[ok]
        rows = np.stack([c.n_m[a], c.n_m[b]], 1)
        wts = np.stack([w_off[c.si[a]], w_off[c.si[b]]], 1)
        rhs = np.stack([scan.offsets[c.si[a]] - c.d_m[a], scan.offsets[c.si[b]] - c.d_m[b]], 1)
        lam = np.einsum("hk,hki,hkj->hij", wts, rows, rows) + info0[None]
        eta = np.einsum("hk,hki,hk->hi", wts, rows, rhs) + (info0 @ t0)[None]
        rots.append(r)
        trans.append(np.linalg.solve(lam, eta[..., None])[..., 0])
        covs.append(np.linalg.inv(lam))
    if r0 is not None:
        # single candidates with the prior rotation, and the prior itself
        k = np.arange(len(c.si))
        rows, wts = c.n_m[k], w_off[c.si[k]]
        lam = wts[:, None, None] * np.einsum("ki,kj->kij", rows, rows) + info0[None]
        eta = (wts * (scan.offsets[c.si[k]] - c.d_m[k]))[:, None] * rows + (info0 @ t0)[None]
        rots.append(np.broadcast_to(r0, (len(k) + 1, 3, 3)))
        trans.append(np.concatenate([np.linalg.solve(lam, eta[..., None])[..., 0], t0[None]]))
        covs.append(np.concatenate([np.linalg.inv(lam), np.linalg.inv(info0)[None]]))
    if not rots:
        return _empty()
    rot_h, t_h, cov_h = np.concatenate(rots), np.concatenate(trans), np.concatenate(covs)
    cons, res = _consistency(scan, mp, c, rot_h, t_h, cov_h, p)
    onehot = np.zeros((len(c.si), len(scan)))
    onehot[np.arange(len(c.si)), c.si] = 1.0
    explained = (cons.astype(float) @ onehot) > 0
    score = explained @ w_s
    dt = t_h - t0
    mahal = np.einsum("hi,ij,hj->h", dt, info0, dt)
    best = float(score.max())
    if best <= 0:
        return _empty()
    # the best hypotheses, refined (matches → least squares, three times) and scored again: a pair
    # leaves an axis to the prior, and only the refined pose shows which matches it really explains
    order = np.lexsort((mahal, -score))[: p.refine_top]
    best_match, best_key = _empty(), (-1.0, 0.0)
    for h in order:
        rot, t, cov = rot_h[h], t_h[h], cov_h[h]
        match, chosen = _empty(), None
        for _ in range(p.refine_iterations):
            cons, res = _consistency(scan, mp, c, rot[None], t[None], cov[None], p)
            si, k = _best_per_scan(c, cons[0], np.abs(res[0]))
            if len(si) < 1 or (chosen is not None and np.array_equal(k, chosen)):
                break  # nothing consistent, or the matches are those the pose came from
            chosen = k
            match = _finish(scan, mp, si, c.mj[k], c.n_m[k], c.d_m[k], prior, p,
                            score=float(w_s[si].sum()), hyps=len(t_h))
            assert match.pose is not None  # si is not empty: _finish solved a pose
            rot, t = match.pose.rotation, match.pose.position
            cov = np.linalg.inv(match.pose.info + info0)
        if match.pose is None:
            continue
        # equal support: the least-squares cost of the matches with the prior decides, so a pose
        # a few centimetres off that took a near-duplicate map plane loses to the one that fits
        d = match.pose.position - t0
        res = match.n_m @ match.pose.position - (match.d_s - match.d_m)
        key = (round(match.score, 9), -float(match.w @ res**2 + d @ info0 @ d))
        if key > best_key:
            best_match, best_key = match, key
    match = best_match
    if len(match) < p.min_matches:
        return Match(match.scan[:0], match.map[:0], match.n_m[:0], match.d_m[:0], match.d_s[:0], match.w[:0],
                     None, match.score, len(t_h))
    return match


def _consistency(scan: ScanPlanes, mp: MapPlanes, c: _Candidates, rot: np.ndarray, t: np.ndarray,
                 cov: np.ndarray, p: MatchParams) -> tuple[np.ndarray, np.ndarray]:
    """(consistent (H, K) bool, offset residual (H, K)) of every candidate under every hypothesis.

    A hypothesis from two planes leaves the position along the third axis to the prior: there a
    candidate's offset may differ by ``gate_sigma`` times the hypothesis' uncertainty along its normal
    (cov (H, 3, 3)), so a pair of facades does not rule out the ground and the refinement finds both.
    """
    n_pred = np.einsum("hij,kj->hki", rot, scan.normals[c.si])
    cosang = np.einsum("hki,ki->hk", n_pred, c.n_m)
    res = scan.offsets[c.si][None] - (t @ c.n_m.T + c.d_m[None])
    sig = np.sqrt(np.maximum(np.einsum("ki,hij,kj->hk", c.n_m, cov, c.n_m), 0.0))
    ok = (cosang >= math.cos(math.radians(p.angle_deg))) & (np.abs(res) <= p.offset_m + p.gate_sigma * sig)
    cen = scan.centroids[c.si]
    has = np.isfinite(cen).all(axis=1)
    if has.any():
        c_w = np.einsum("hij,kj->hki", rot, np.nan_to_num(cen)) + t[:, None, :]
        dist = _box_distance(c_w, mp.lo[c.mj][None], mp.hi[c.mj][None])
        ok &= ~has[None] | (dist <= p.support_m)
    return ok, res


def _best_per_scan(c: _Candidates, ok: np.ndarray, err: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(scan indices, candidate index) of each scan plane's consistent candidate of least residual."""
    k = np.flatnonzero(ok)
    if not len(k):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = k[np.lexsort((err[k], c.si[k]))]
    first = np.r_[True, c.si[order][1:] != c.si[order][:-1]]
    k = order[first]
    return c.si[k], k


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(rotation_angle(a, b))
