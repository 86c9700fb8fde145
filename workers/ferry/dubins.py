"""Dubins paths: the shortest curves of bounded curvature between two poses, all six words.

A pose is ``(x, y, heading)`` in metres and radians (heading 0 along +x, counter-clockwise). A path
is a word of three segments, ``L`` (left turn at the turn radius), ``S`` (straight) and ``R`` (right
turn): LSL, RSR, LSR, RSL, RLR, LRL. The formulas are Shkel & Lumelsky's (2001) in the normalised
form of A. M. Walker's ``dubins`` library: the problem is scaled to a unit radius and rotated so that
the goal lies on the +x axis at distance ``d``; each word gives its three segment lengths ``(t, p, q)``
(radians for turns, unit lengths for the straight) or no solution.

Beside single paths (:func:`shortest_path`, :class:`DubinsPath` with its segments and a sampled
polyline) :func:`shortest_lengths` evaluates many pairs at once with numpy, which the tour planners
need for their cost matrices. A tour is a chain of segments (:class:`Segment`): the Dubins legs and
the loiter arcs (turns at another radius) between them, sampled by :func:`sample_segments`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiles.tolerance import tol

WORDS: tuple[str, ...] = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")
TWO_PI = 2.0 * math.pi


def mod2pi(a):
    """Angle(s) in [0, 2π)."""
    return np.mod(a, TWO_PI) if isinstance(a, np.ndarray) else a % TWO_PI


@dataclass(frozen=True)
class Segment:
    """One piece of a path: ``kind`` L, S or R, ``length`` in metres, ``radius`` of a turn (ignored for S).

    A segment of kind ``H`` is a hover (a quadrotor waiting in place): ``length`` 0 and ``duration_s``.
    A straight segment with a ``heading`` first turns in place to it (quadrotors only).
    """

    kind: str
    length: float
    radius: float = 0.0
    duration_s: float = 0.0
    heading: float | None = None

    def end_pose(self, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y, th = pose
        if self.heading is not None:
            th = self.heading
        if self.kind == "S":
            return (x + self.length * math.cos(th), y + self.length * math.sin(th), th)
        if self.kind == "H":
            return pose
        phi = self.length / self.radius
        if self.kind == "L":
            return (x + self.radius * (math.sin(th + phi) - math.sin(th)),
                    y - self.radius * (math.cos(th + phi) - math.cos(th)), mod2pi(th + phi))
        return (x - self.radius * (math.sin(th - phi) - math.sin(th)),
                y + self.radius * (math.cos(th - phi) - math.cos(th)), mod2pi(th - phi))


def _poses_along(pose: tuple[float, float, float], seg: Segment, s: np.ndarray) -> np.ndarray:
    """Poses (k, 3) at arc lengths ``s`` (k,) from the start of ``seg`` begun at ``pose``."""
    x, y, th = pose
    if seg.heading is not None:
        th = seg.heading
    if seg.kind == "S":
        return np.stack([x + s * math.cos(th), y + s * math.sin(th), np.full_like(s, th)], axis=1)
    if seg.kind == "H":
        return np.tile(np.array(pose, dtype=float), (len(s), 1))
    phi = s / seg.radius
    r = seg.radius
    if seg.kind == "L":
        return np.stack([x + r * (np.sin(th + phi) - math.sin(th)), y - r * (np.cos(th + phi) - math.cos(th)),
                         np.mod(th + phi, TWO_PI)], axis=1)
    return np.stack([x - r * (np.sin(th - phi) - math.sin(th)), y + r * (np.cos(th - phi) - math.cos(th)),
                     np.mod(th - phi, TWO_PI)], axis=1)


def chain_end(pose: tuple[float, float, float], segments: list[Segment]) -> tuple[float, float, float]:
    for seg in segments:
        pose = seg.end_pose(pose)
    return pose


def sample_segments(pose: tuple[float, float, float], segments: list[Segment], step: float) -> np.ndarray:
    """Poses (n, 3) every ``step`` metres of arc length along the chain, its first and last pose included.

    Samples are spaced uniformly over the whole chain (not per segment), so consecutive chords turn by
    at most ``step / radius`` of the tightest segment they touch. Hovers add no samples.
    """
    total = sum(s.length for s in segments)
    n = max(1, math.ceil(total / step - tol.snap))
    s_all = np.linspace(0.0, total, n + 1)
    out = []
    start = 0.0
    for seg in segments:
        if seg.length <= 0:
            continue
        end = start + seg.length
        mask = (s_all >= start) & (s_all < end) if end < total else (s_all >= start)
        if mask.any():
            out.append(_poses_along(pose, seg, s_all[mask] - start))
        pose = seg.end_pose(pose)
        start = end
    if not out:
        return np.array([pose], dtype=float)
    return np.concatenate(out)


def _words(d, alpha, beta):
    """(6, 3, n) segment lengths of the six words in WORDS' order (NaN where a word has no solution)."""
    sa, sb, ca, cb = np.sin(alpha), np.sin(beta), np.cos(alpha), np.cos(beta)
    c_ab = np.cos(alpha - beta)
    d2 = d * d
    out = np.full((6, 3) + np.shape(d), np.nan)
    with np.errstate(invalid="ignore"):
        # LSL
        p2 = 2 + d2 - 2 * c_ab + 2 * d * (sa - sb)
        tmp = np.arctan2(cb - ca, d + sa - sb)
        ok = p2 >= 0
        out[0] = np.where(ok, [mod2pi(tmp - alpha), np.sqrt(np.maximum(p2, 0)), mod2pi(beta - tmp)], np.nan)
        # RSR
        p2 = 2 + d2 - 2 * c_ab + 2 * d * (sb - sa)
        tmp = np.arctan2(ca - cb, d - sa + sb)
        ok = p2 >= 0
        out[1] = np.where(ok, [mod2pi(alpha - tmp), np.sqrt(np.maximum(p2, 0)), mod2pi(tmp - beta)], np.nan)
        # LSR
        p2 = -2 + d2 + 2 * c_ab + 2 * d * (sa + sb)
        p = np.sqrt(np.maximum(p2, 0))
        tmp = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
        ok = p2 >= 0
        out[2] = np.where(ok, [mod2pi(tmp - alpha), p, mod2pi(tmp - mod2pi(beta))], np.nan)
        # RSL
        p2 = -2 + d2 + 2 * c_ab - 2 * d * (sa + sb)
        p = np.sqrt(np.maximum(p2, 0))
        tmp = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
        ok = p2 >= 0
        out[3] = np.where(ok, [mod2pi(alpha - tmp), p, mod2pi(beta - tmp)], np.nan)
        # RLR
        c = (6 - d2 + 2 * c_ab + 2 * d * (sa - sb)) / 8
        phi = np.arctan2(ca - cb, d - sa + sb)
        p = mod2pi(TWO_PI - np.arccos(np.clip(c, -1, 1)))
        t = mod2pi(alpha - phi + mod2pi(p / 2))
        ok = np.abs(c) <= 1
        out[4] = np.where(ok, [t, p, mod2pi(alpha - beta - t + mod2pi(p))], np.nan)
        # LRL
        c = (6 - d2 + 2 * c_ab + 2 * d * (sb - sa)) / 8
        phi = np.arctan2(ca - cb, d + sa - sb)
        p = mod2pi(TWO_PI - np.arccos(np.clip(c, -1, 1)))
        t = mod2pi(-alpha - phi + p / 2)
        ok = np.abs(c) <= 1
        out[5] = np.where(ok, [t, p, mod2pi(mod2pi(beta) - alpha - t + mod2pi(p))], np.nan)
    return out


def _normalise(q0, q1, r):
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    dx = q1[..., 0] - q0[..., 0]
    dy = q1[..., 1] - q0[..., 1]
    d = np.hypot(dx, dy) / r
    theta = np.where(d > 0, mod2pi(np.arctan2(dy, dx)), 0.0)
    return d, mod2pi(q0[..., 2] - theta), mod2pi(q1[..., 2] - theta)


def word_lengths(q0, q1, r: float) -> np.ndarray:
    """(6,) or (6, n) lengths in metres of the six words from ``q0`` to ``q1`` (inf where none exists)."""
    d, alpha, beta = _normalise(q0, q1, r)
    w = _words(d, alpha, beta)
    total = np.nansum(w, axis=1) * r
    return np.where(np.isnan(w).any(axis=1), np.inf, total)


def shortest_lengths(q0, q1, r: float) -> np.ndarray:
    """Shortest Dubins lengths (n,) from poses ``q0`` (n, 3) to ``q1`` (n, 3) (broadcasting) at turn radius r."""
    return word_lengths(q0, q1, r).min(axis=0)


@dataclass(frozen=True)
class DubinsPath:
    """One Dubins path: its start pose, turn radius, word and segment lengths in metres."""

    start: tuple[float, float, float]
    radius: float
    word: str
    lengths: tuple[float, float, float]

    @property
    def length(self) -> float:
        return float(sum(self.lengths))

    def segments(self) -> list[Segment]:
        return [Segment(k, float(s), self.radius) for k, s in zip(self.word, self.lengths, strict=True) if s > 0]

    def end(self) -> tuple[float, float, float]:
        return chain_end(self.start, self.segments())

    def sample(self, step: float) -> np.ndarray:
        """Poses (n, 3) every ``step`` metres, start and end included."""
        return sample_segments(self.start, self.segments(), step)


def path(q0, q1, r: float, word: str) -> DubinsPath | None:
    """The path of one given word, or None when that word cannot join the poses."""
    d, alpha, beta = _normalise(q0, q1, r)
    w = _words(np.atleast_1d(d), np.atleast_1d(alpha), np.atleast_1d(beta))[WORDS.index(word), :, 0]
    if np.isnan(w).any():
        return None
    x0, y0, h0 = (float(v) for v in q0)
    a, b, c = (float(v) * r for v in w)
    return DubinsPath((x0, y0, h0), r, word, (a, b, c))


def shortest_path(q0, q1, r: float) -> DubinsPath:
    """The shortest of the six words from ``q0`` to ``q1`` at turn radius ``r`` (metres)."""
    if r <= 0:
        raise ValueError("the turn radius must be positive")
    lengths = word_lengths(q0, q1, r)
    k = int(np.argmin(lengths))
    found = path(q0, q1, r, WORDS[k])
    assert found is not None
    return found


_KAPPA = np.array([[{"L": 1.0, "S": 0.0, "R": -1.0}[c] for c in w] for w in WORDS])


def _advance(x, y, th, kappa, length, r):
    """Positions after ``length`` metres of a segment of curvature sign ``kappa`` (arrays broadcast)."""
    turn = kappa != 0
    k = np.where(turn, kappa, 1.0)
    st, ct = np.sin(th), np.cos(th)
    end = th + kappa * (length / r)
    s2, c2 = np.sin(end), np.cos(end)
    nx = np.where(turn, x + k * r * (s2 - st), x + length * ct)
    ny = np.where(turn, y - k * r * (c2 - ct), y + length * st)
    return nx, ny, end


def shortest_points(q0, q1, r: float, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of the shortest paths from ``q0`` (n, 3) to ``q1`` (n, 3): (lengths (n,), positions (n, m, 2))
    at the given ``fractions`` (m,) of each path's length."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    q0, q1 = np.broadcast_arrays(q0, q1)
    d, alpha, beta = _normalise(q0, q1, r)
    w = _words(d, alpha, beta)  # (6, 3, n)
    tot = np.where(np.isnan(w).any(axis=1), np.inf, np.nansum(w, axis=1))  # (6, n)
    k = np.argmin(tot, axis=0)
    n = np.arange(q0.shape[0])
    seg = w[k, :, n] * r  # (n, 3)
    kap = _KAPPA[k]  # (n, 3)
    length = seg.sum(axis=1)
    x0, y0, t0 = q0[:, 0:1], q0[:, 1:2], q0[:, 2:3]
    x1, y1, t1 = _advance(x0, y0, t0, kap[:, 0:1], seg[:, 0:1], r)
    x2, y2, t2 = _advance(x1, y1, t1, kap[:, 1:2], seg[:, 1:2], r)
    s = np.asarray(fractions)[None, :] * length[:, None]
    l1, l12 = seg[:, 0:1], seg[:, 0:1] + seg[:, 1:2]
    which = (s >= l1).astype(np.intp) + (s >= l12)  # the segment each sample lies on

    def pick(a, b, c):
        return np.take_along_axis(np.hstack([np.broadcast_to(a, l1.shape), b, c]), which, axis=1)

    local = s - pick(0.0, l1, l12)
    kappa = np.take_along_axis(kap, which, 1)
    th = pick(t0, t1, t2)
    st, ct = pick(np.sin(t0), np.sin(t1), np.sin(t2)), pick(np.cos(t0), np.cos(t1), np.cos(t2))
    turn = kappa != 0
    end = th + kappa * (local / r)
    kr = np.where(turn, kappa, 1.0) * r
    px = pick(x0, x1, x2) + np.where(turn, kr * (np.sin(end) - st), local * ct)
    py = pick(y0, y1, y2) + np.where(turn, -kr * (np.cos(end) - ct), local * st)
    return length, np.stack([px, py], axis=-1)
