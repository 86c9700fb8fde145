"""Vectorised building blocks of plane extraction: ranges and sorted uniques of int arrays, point
moments and the least-squares planes fitted from them."""

from __future__ import annotations

import numpy as np

from tiles.tolerance import tol


def concat_ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenate ``arange(s, s + n)`` for every (start, length) pair (K,) -> (sum(lengths),)."""
    lengths = lengths.astype(np.int64, copy=False)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    nz = lengths > 0
    starts, lengths = starts[nz].astype(np.int64), lengths[nz]
    ends = np.cumsum(lengths)
    steps = np.ones(total, dtype=np.int64)
    steps[0] = starts[0]
    steps[ends[:-1]] = starts[1:] - (starts[:-1] + lengths[:-1] - 1)
    return np.cumsum(steps)


def sorted_unique(a: np.ndarray) -> np.ndarray:
    """Sorted distinct values of an int array (M,), by sorting (numpy's hash-based unique can be slow
    on structured keys)."""
    a = np.sort(a, kind="stable")
    if a.size == 0:
        return a
    return a[np.concatenate([[True], a[1:] != a[:-1]])]


def unique_inverse(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted distinct values (U,), the index (M,) of each element's value, and the counts (U,)."""
    order = np.argsort(a, kind="stable")
    sa = a[order]
    first = np.concatenate([[True], sa[1:] != sa[:-1]]) if a.size else np.zeros(0, dtype=bool)
    ids = np.cumsum(first) - 1
    inverse = np.zeros(a.size, dtype=np.int64)
    inverse[order] = ids
    starts = np.flatnonzero(first)
    counts = np.diff(np.concatenate([starts, [a.size]]))
    return sa[starts], inverse, counts


# Moments of point groups are (G, 10) float64 arrays with the columns
# n, Σx, Σy, Σz, Σxx, Σxy, Σxz, Σyy, Σyz, Σzz (coordinates of the shifted working frame).
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def point_moments(xyz: np.ndarray, group: np.ndarray | None, count: int) -> np.ndarray:
    """Moments (count, 10) of (M, 3) points per group id (M,) in [0, count); all in one group when None."""
    m = np.zeros((count, 10))
    if group is None:
        m[0, 0] = xyz.shape[0]
        m[0, 1:4] = xyz.sum(axis=0)
        prod = xyz.T @ xyz
        m[0, 4:] = [prod[a, b] for a, b in _PAIRS]
        return m
    m[:, 0] = np.bincount(group, minlength=count)
    for a in range(3):
        m[:, 1 + a] = np.bincount(group, weights=xyz[:, a], minlength=count)
    for k, (a, b) in enumerate(_PAIRS):
        m[:, 4 + k] = np.bincount(group, weights=xyz[:, a] * xyz[:, b], minlength=count)
    return m


def sum_moments(m: np.ndarray, group: np.ndarray, count: int) -> np.ndarray:
    """Moments (count, 10) of groups of groups: row k of ``m`` (K, 10) goes to group ``group[k]``."""
    out = np.zeros((count, 10))
    for c in range(10):
        out[:, c] = np.bincount(group, weights=m[:, c], minlength=count)
    return out


def fit_moments(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes of moment rows (G, 10): normals (G, 3), offsets (G,), centroids (G, 3) and
    ascending covariance eigenvalues (G, 3)."""
    n = np.maximum(m[:, 0], tol.tiny)
    mu = m[:, 1:4] / n[:, None]
    cov = np.zeros((m.shape[0], 3, 3))
    for k, (a, b) in enumerate(_PAIRS):
        cov[:, a, b] = cov[:, b, a] = m[:, 4 + k] / n - mu[:, a] * mu[:, b]
    if cov.shape[0] <= 64:  # few matrices: LAPACK has less overhead than the vectorised solution
        w, vec = np.linalg.eigh(cov)
        normal = vec[:, :, 0]
    else:
        w, normal = _eig_sym3(cov)
    return normal, -(normal * mu).sum(axis=1), mu, np.maximum(w, 0.0)


def _eig_sym3(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (G, 3) ascending and the unit eigenvector (G, 3) of the smallest one, of symmetric
    (G, 3, 3) matrices, in closed form (trigonometric solution; the vector from cross products of the
    rows of A - λI). Accurate when the smallest eigenvalue is separated from the others, the only case
    a plane fit relies on; for isotropic matrices some unit vector is returned."""
    a00, a11, a22 = a[:, 0, 0], a[:, 1, 1], a[:, 2, 2]
    a01, a02, a12 = a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02))
    r = np.clip(det / (2.0 * safe ** 3), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    hi = q + 2.0 * p * np.cos(phi)
    lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    w = np.stack([lo, 3.0 * q - hi - lo, hi], axis=1)
    d00, d11, d22 = a00 - lo, a11 - lo, a22 - lo
    # cross products of the row pairs of A - λI: (r0 × r1, r0 × r2, r1 × r2), each (G, 3)
    c = np.stack([
        np.stack([a01 * a12 - a02 * d11, a02 * a01 - d00 * a12, d00 * d11 - a01 * a01], axis=1),
        np.stack([a01 * d22 - a02 * a12, a02 * a02 - d00 * d22, d00 * a12 - a01 * a02], axis=1),
        np.stack([d11 * d22 - a12 * a12, a12 * a02 - a01 * d22, a01 * a12 - d11 * a02], axis=1),
    ], axis=1)  # (G, 3, 3)
    norms = np.einsum("gkj,gkj->gk", c, c)
    best = np.argmax(norms, axis=1)
    vec = c[np.arange(a.shape[0]), best]
    length = np.sqrt(norms[np.arange(a.shape[0]), best])
    vec = np.where(length[:, None] > 0, vec / np.where(length > 0, length, 1.0)[:, None], np.array([0.0, 0.0, 1.0]))
    return w, vec


def rms_to_planes(m: np.ndarray, normal: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """RMS distance of the points of each moment row (G, 10) to the planes ``normal`` (G, 3), ``offset`` (G,)."""
    n = np.maximum(m[:, 0], tol.tiny)
    second = np.zeros(m.shape[0])
    for k, (a, b) in enumerate(_PAIRS):
        second += (1.0 if a == b else 2.0) * normal[:, a] * normal[:, b] * m[:, 4 + k]
    lin = (normal * m[:, 1:4]).sum(axis=1)
    msd = (second + 2.0 * offset * lin) / n + offset * offset
    return np.sqrt(np.maximum(msd, 0.0))


def orient_planes(normal: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical signs: n_z > 0 unless the plane is near-vertical, then the larger of n_x, n_y positive."""
    n = np.atleast_2d(normal)
    key = np.where(np.abs(n[:, 2]) > 0.05, n[:, 2],
                   np.where(np.abs(n[:, 0]) >= np.abs(n[:, 1]), n[:, 0], n[:, 1]))
    sign = np.where(key < 0, -1.0, 1.0)
    return n * sign[:, None], np.asarray(offset) * sign
