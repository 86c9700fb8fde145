"""Tour planners for data ferrying, behind one function: :func:`plan_tour`.

Every planner turns (start pose, sensors, vehicle) into a chain of segments; :func:`plan_tour` then
simulates it (:func:`workers.ferry.tours.simulate`) for the visits it reports and adds the lower bound.

Fixed-wing planners (constant speed, turns of at least the turn radius):

- ``random``, ``greedy``, ``data_driven``: the dissertation's loiter scheme. The aircraft flies a
  Dubins path to a tangent entry of the sensor's loiter circle (centred on the sensor, at its
  communication radius), loiters until the data is received, then leaves the circle at the egress
  point that minimises the extra arc plus the Dubins length to the next sensor's circle (egress
  replanning). They differ in the order only: a seeded random permutation; the nearest remaining
  sensor by Dubins length from where the data was completed; or the data-driven order: an assignment
  (Hungarian method, ``scipy.optimize.linear_sum_assignment``) of a successor to every sensor where
  going from ``i`` to ``j`` costs the Dubins length from ``i``'s data-determined egress (where a loiter
  entered at the best of 8 tangent poses completes ``i``'s data) to ``j``'s circle, its cycles patched
  into one tour by the cheapest exchange of two successors (Karp's patching).
- ``optimized``: a Dubins TSP with neighbourhoods that also collects while passing through a disk. Each
  sensor offers visits: loiters entered tangentially at sampled angles in either direction, and
  straight passes through the disk at sampled entry points and headings, usable when the chord holds
  the receiving time. The order comes from a generalized TSP over a coarse set of those visits
  (Noon–Bean transform to an asymmetric TSP, solved by LKH through ``elkai``; up to GTSP_MAX_SENSORS
  sensors) and, as the alternative, from an LKH tour of the sensors' centres. For each order, dynamic
  programming over the fine set of visits (entry and egress poses) gives the best chain, and a last
  pass replays it, counting time in range on the way in: a sensor finished before its loiter is left
  at once, a loiter is cut by the time already received, and every egress is chosen again. The
  shortest of the candidate chains wins.

Quadrotors (straight lines, hover): the baselines fly to the nearest point of the disk and hover; the
optimized tour moves inside each disk while receiving (towards the next disk) and hovers for the rest.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from tiles.tolerance import tol
from workers.ferry.dubins import (
    TWO_PI,
    Segment,
    chain_end,
    sample_segments,
    shortest_lengths,
    shortest_path,
    shortest_points,
)
from workers.ferry.tours import (
    Loiter,
    Sensor,
    Tour,
    Vehicle,
    lower_bound_s,
    pose_at,
    received_by,
    segment_duration,
    simulate,
    timed_samples,
)

PLANNERS: tuple[str, ...] = ("random", "greedy", "data_driven", "optimized")

EDGE_MARGIN_M = 0.25
"""Planned geometry stays this far inside every range disk (the simulation uses the true radius)."""
TIME_MARGIN_S = 0.1
"""Planned receiving time beyond data/rate (absorbs the simulation's time step)."""
ANGLES = 24
"""Sampled angles per loiter circle (entries and egress points)."""
COARSE_ANGLES = 2
"""Entry angles per sensor in the generalized TSP that picks the optimized order."""
PASS_DEVIATIONS = (-0.7, 0.0, 0.7)
"""Headings of straight passes relative to the disk's inward normal (radians)."""
PASS_ANGLES = 12
"""Entry points per disk of straight passes."""
CREDIT_STEP_M = 0.5
GTSP_MAX_SENSORS = 40
"""Beyond this many sensors the optimized order skips the generalized TSP (LKH time grows fast)."""


class PlanningError(ValueError):
    """The problem cannot be planned as given (e.g. a range disk too small for a fixed-wing loiter)."""


@dataclass(frozen=True)
class _Disk:
    sensor: Sensor
    c: np.ndarray  # (2,)
    R: float  # planned radius (comm radius − margin), also the loiter radius of a fixed-wing
    need_s: float  # receiving time to plan for

    def need_m(self, v: float) -> float:
        return self.need_s * v


def _disks(sensors: list[Sensor]) -> list[_Disk]:
    return [_Disk(s, np.array([s.x, s.y], dtype=float), s.comm_radius_m - EDGE_MARGIN_M,
                  (s.receive_s + TIME_MARGIN_S) if s.data_bytes > 0 else 0.0) for s in sensors]


def check_problem(sensors: list[Sensor], vehicle: Vehicle) -> None:
    """PlanningError when the vehicle cannot collect from some sensor with the scheme of this module."""
    if vehicle.speed_mps <= 0:
        raise PlanningError("the vehicle's speed must be positive")
    if vehicle.kind == "fixed_wing":
        if vehicle.turn_radius_m <= 0:
            raise PlanningError("a fixed-wing vehicle needs a positive turn radius")
        small = [s.id for s in sensors if s.comm_radius_m - EDGE_MARGIN_M < vehicle.turn_radius_m]
        if small:
            raise PlanningError(
                f"a fixed-wing vehicle cannot stay in range of {', '.join(small[:5])}: its communication "
                f"radius is below the turn radius ({vehicle.turn_radius_m} m) + {EDGE_MARGIN_M} m")
    else:
        small = [s.id for s in sensors if s.comm_radius_m <= EDGE_MARGIN_M]
        if small:
            raise PlanningError(f"the communication radius of {', '.join(small[:5])} is below {EDGE_MARGIN_M} m")


# --- geometry of loiter circles and chains --------------------------------------------------------------

def _circle_poses(disk: _Disk, phi: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Tangent poses (k, 3) on the loiter circle at angles ``phi``, counter-clockwise (+1) or clockwise (−1)."""
    return np.stack([disk.c[0] + disk.R * np.cos(phi), disk.c[1] + disk.R * np.sin(phi),
                     np.mod(phi + direction * math.pi / 2, TWO_PI)], axis=1)


def _loiter_entries(disk: _Disk, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(poses (2k, 3), angles (2k,), directions (2k,)) of the tangent entries at k angles, both ways."""
    phi = np.tile(np.arange(k) * TWO_PI / k, 2)
    direction = np.repeat([1.0, -1.0], k)
    return _circle_poses(disk, phi, direction), phi, direction


def _arc_lengths(R: float, phi_from, direction, phi_to, at_least):
    """Length of the shortest loiter arc from ``phi_from`` to ``phi_to`` (in ``direction``) not below ``at_least``."""
    arc = np.mod(direction * (np.asarray(phi_to) - np.asarray(phi_from)), TWO_PI) * R
    short = np.maximum(0.0, np.asarray(at_least) - arc)
    return arc + np.ceil(short / (TWO_PI * R) - tol.zero) * TWO_PI * R


def _arc(R: float, direction: float, length: float) -> list[Segment]:
    return [Segment("L" if direction > 0 else "R", float(length), R)] if length > tol.length else []


def _cut(pose, segments: list[Segment], s: float) -> tuple[list[Segment], tuple[float, float, float]]:
    """The first ``s`` metres of a chain and the pose there."""
    out: list[Segment] = []
    for seg in segments:
        if s <= tol.zero:
            break
        take = min(seg.length, s)
        part = replace(seg, length=take)
        out.append(part)
        pose = part.end_pose(pose)
        s -= take
    return out, pose


def _progress(pose, segments: list[Segment], disk: _Disk, need_m: float) -> tuple[float, float | None]:
    """Metres flown in ``disk`` along the chain, and the arc length where they reach ``need_m`` (or None).

    Sampled every CREDIT_STEP_M; a step counts when both its ends are in the planned disk (so all of it is
    in range), which errs on the short side."""
    total = sum(s.length for s in segments)
    if total <= 0:
        return 0.0, None
    pts = sample_segments(pose, segments, CREDIT_STEP_M)
    ds = total / max(1, len(pts) - 1)
    ins = np.hypot(pts[:, 0] - disk.c[0], pts[:, 1] - disk.c[1]) <= disk.R
    both = ins[:-1] & ins[1:]
    got = np.cumsum(both) * ds
    if need_m <= 0:
        hit = np.flatnonzero(ins)
        return 0.0, (float(hit[0]) * ds if hit.size else None)
    hit = np.flatnonzero(got >= need_m)
    if hit.size:
        return float(need_m), float((hit[0] + 1) * ds)
    return float(got[-1]) if got.size else 0.0, None


# --- fixed wing: the loiter scheme with egress replanning -------------------------------------------------

NextRule = Callable[[tuple[float, float, float], list[int]], int]


def _loiter_chain(start, disks: list[_Disk], vehicle: Vehicle, next_rule: NextRule
                  ) -> tuple[list[Segment], list[int]]:
    r, v = vehicle.turn_radius_m, vehicle.speed_mps
    entries = [_loiter_entries(d, ANGLES) for d in disks]
    remaining = list(range(len(disks)))
    pose = _pose(start)
    since_pose = pose
    pending: list[Segment] = []  # segments flown since the previous sensor's data was complete
    out: list[Segment] = []
    order: list[int] = []
    j = next_rule(pose, remaining)
    while True:
        disk = disks[j]
        poses, phis, dirs = entries[j]
        e = int(np.argmin(shortest_lengths(np.array(pose), poses, r)))
        leg = shortest_path(pose, poses[e], r).segments()
        got, _ = _progress(since_pose, pending + leg, disk, disk.need_m(v))
        out += leg
        remaining.remove(j)
        order.append(j)
        need = max(0.0, disk.need_m(v) - got)
        direction, phi_e = dirs[e], phis[e]
        done_phi = phi_e + direction * need / disk.R
        done_pose = _pose(_circle_poses(disk, np.array([done_phi]), np.array([direction]))[0])
        out += _arc(disk.R, direction, need)
        if not remaining:
            break
        nxt = next_rule(done_pose, remaining)
        psi = np.concatenate([np.arange(ANGLES) * TWO_PI / ANGLES, [done_phi]])
        arcs = _arc_lengths(disk.R, phi_e, direction, psi, need)
        exits = _circle_poses(disk, psi, np.full(len(psi), direction))
        npos = entries[nxt][0]
        dub = shortest_lengths(exits[:, None, :], npos[None, :, :], r).min(axis=1)
        k = int(np.argmin(arcs + dub))
        extra = _arc(disk.R, direction, arcs[k] - need)
        out += extra
        since_pose, pending = done_pose, extra
        pose = _pose(exits[k])
        j = nxt
    return out, order


def _fixed_order_rule(order: list[int]) -> NextRule:
    it = iter(order)
    return lambda _pose, _remaining: next(it)


def _greedy_rule(disks: list[_Disk], vehicle: Vehicle) -> NextRule:
    entries = [_loiter_entries(d, ANGLES)[0] for d in disks]

    def rule(pose, remaining: list[int]) -> int:
        if vehicle.kind == "quadrotor":
            p = np.array(pose[:2], dtype=float)
            gaps = [float(np.hypot(*(disks[m].c - p))) - disks[m].R for m in remaining]
            return remaining[int(np.argmin(gaps))]
        stack = np.concatenate([entries[m] for m in remaining])
        lengths = shortest_lengths(np.array(pose), stack, vehicle.turn_radius_m).reshape(len(remaining), -1)
        return remaining[int(np.argmin(lengths.min(axis=1)))]

    return rule


# --- the data-driven order: assignment and patching --------------------------------------------------------

def _egress_costs(start, disks: list[_Disk], vehicle: Vehicle) -> np.ndarray:
    """(n+1, n+1) travel costs (metres): node 0 is the start; from sensor ``i``'s data-determined egress
    to sensor ``j``'s range; returning to the start is free (the tour is an open path)."""
    n = len(disks)
    cost = np.zeros((n + 1, n + 1))
    if vehicle.kind == "quadrotor":
        c = np.array([start[:2]] + [d.c for d in disks])
        R = np.array([0.0] + [d.R for d in disks])
        cost = np.maximum(0.0, np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1]) - R[None, :])
        cost[:, 0] = 0.0
        return cost
    r, v = vehicle.turn_radius_m, vehicle.speed_mps
    ent = [_loiter_entries(d, COARSE_ANGLES * 2) for d in disks]
    exits = []
    for d, (_poses, phi, direction) in zip(disks, ent, strict=True):
        done = phi + direction * d.need_m(v) / d.R
        exits.append(_circle_poses(d, done, direction))
    starts = [np.array([start])] + exits
    targets = np.concatenate([e[0] for e in ent])  # (n * m, 3)
    m = len(ent[0][0])
    for i in range(n + 1):
        lengths = shortest_lengths(starts[i][:, None, :], targets[None, :, :], r)  # (k, n * m)
        cost[i, 1:] = lengths.reshape(len(starts[i]), n, m).min(axis=(0, 2))
    np.fill_diagonal(cost, 0.0)
    return cost


def assignment_order(cost: np.ndarray) -> list[int]:
    """An open tour from node 0 through all nodes: the optimal assignment of successors (Hungarian
    method) with its cycles patched by the cheapest exchange of two successors. Returns nodes 1..n in order."""
    n = len(cost)
    c = cost.astype(float).copy()
    big = (np.abs(c).max() + 1.0) * n * 10.0
    np.fill_diagonal(c, big)
    rows, cols = linear_sum_assignment(c)
    succ = np.zeros(n, dtype=int)
    succ[rows] = cols
    while True:
        label = np.full(n, -1)
        cycles = 0
        for s in range(n):
            if label[s] < 0:
                k = s
                while label[k] < 0:
                    label[k] = cycles
                    k = succ[k]
                cycles += 1
        if cycles == 1:
            break
        # exchange successors of a and b in different cycles: a -> succ[b], b -> succ[a]
        swap = c[:, succ]  # swap[a, b] = c[a, succ[b]]
        delta = swap + swap.T - c[np.arange(n), succ][:, None] - c[np.arange(n), succ][None, :]
        delta[label[:, None] == label[None, :]] = np.inf
        a, b = np.unravel_index(int(np.argmin(delta)), delta.shape)
        succ[a], succ[b] = succ[b], succ[a]
    order, k = [], succ[0]
    while k != 0:
        order.append(int(k))
        k = succ[k]
    return order


# --- the optimized order: a generalized TSP (Noon–Bean + LKH) ------------------------------------------------

def _lkh(matrix: np.ndarray, runs: int = 1) -> list[int]:
    """An LKH tour (node list from 0, closed) of an integer cost matrix; keeps entries small (elkai's LKH
    multiplies them by its precision and aborts the process on overflow)."""
    import elkai

    if len(matrix) < 3:
        return list(range(len(matrix))) + [0]
    tour = elkai.DistanceMatrix(matrix.astype(int).tolist()).solve_tsp(runs=runs)
    k = tour.index(0)
    tour = tour[:-1]
    return tour[k:] + tour[:k] + [0]


def _scaled(cost: np.ndarray, top: int = 1000) -> np.ndarray:
    m = float(cost.max())
    return np.round(cost * (top / m)).astype(np.int64) if m > 0 else np.zeros(cost.shape, dtype=np.int64)


def gtsp_order(start, disks: list[_Disk], vehicle: Vehicle) -> list[int]:
    """Sensor order from a generalized TSP over coarse visits (a loiter entered at COARSE_ANGLES tangent
    poses either way and left where the data is complete; straight passes where the chord suffices),
    transformed to an asymmetric TSP by Noon and Bean and solved by LKH."""
    r, v = vehicle.turn_radius_m, vehicle.speed_mps
    entry, exit_, cluster = [np.array(start, dtype=float)], [np.array(start, dtype=float)], [0]
    for i, d in enumerate(disks):
        poses, phi, direction = _loiter_entries(d, COARSE_ANGLES)
        done = _circle_poses(d, phi + direction * d.need_m(v) / d.R, direction)
        entry += list(poses)
        exit_ += list(done)
        cluster += [i + 1] * len(poses)
        if d.need_m(v) < 2 * d.R - 1.0:
            th = np.arange(COARSE_ANGLES) * TWO_PI / COARSE_ANGLES
            p = np.stack([d.c[0] + d.R * np.cos(th), d.c[1] + d.R * np.sin(th), np.mod(th + math.pi, TWO_PI)], 1)
            q = p.copy()
            q[:, 0] += d.need_m(v) * np.cos(p[:, 2])
            q[:, 1] += d.need_m(v) * np.sin(p[:, 2])
            entry += list(p)
            exit_ += list(q)
            cluster += [i + 1] * len(p)
    E, X, cl = np.array(entry), np.array(exit_), np.array(cluster)
    N = len(E)
    cost = np.zeros((N, N))
    for k, d in enumerate(disks):
        cols = np.flatnonzero(cl == k + 1)
        L, C = _lengths_and_credit(X, E[cols], d, r)
        cost[:, cols] = np.maximum(0.0, L - C)  # travel not spent receiving from the next sensor
    c = _scaled(cost)
    # Noon–Bean: nodes of a cluster in a zero-cost cycle; leaving from u costs what leaving from its
    # successor in that cycle would, plus M
    succ = np.arange(N)
    for k in np.unique(cl):
        idx = np.flatnonzero(cl == k)
        succ[idx] = np.roll(idx, -1)
    n_clusters = len(disks) + 1
    M = int(c.max()) * 2 + 1
    t = c[succ, :] + M
    same = cl[:, None] == cl[None, :]
    forbid = 30 * (int(c.max()) + M) + 1
    t[same] = forbid
    t[np.arange(N), succ] = 0
    np.fill_diagonal(t, 0)
    tour = _lkh(t, runs=1)[:-1]
    # the cluster order by first visit (a tour that splits a cluster still yields an order)
    seen: list[int] = []
    for node in tour:
        k = int(cl[node])
        if k != 0 and k not in seen:
            seen.append(k)
    assert len(seen) == n_clusters - 1
    return [k - 1 for k in seen]


def centre_order(start, disks: list[_Disk]) -> list[int]:
    """Sensor order of an LKH open tour over the start and the sensors' centres (Euclidean)."""
    c = np.array([start[:2]] + [d.c for d in disks])
    cost = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
    cost[:, 0] = 0.0
    if len(c) < 4:
        return list(range(len(disks)))
    tour = _lkh(_scaled(cost, 100_000), runs=1)
    return [k - 1 for k in tour[1:-1]]


# --- the optimized chain for a given order: dynamic programming over visits, then the replay --------------

def _pose(v) -> tuple[float, float, float]:
    """(x, y, heading) as floats."""
    x, y, h = v
    return float(x), float(y), float(h)


@dataclass(frozen=True)
class _Stage:
    entry: tuple[float, float, float]
    kind: str  # "loiter" or "pass"
    direction: float  # loiter direction (+1 ccw, −1 cw)
    phi: float  # entry angle on the loiter circle


CREDIT_FRACTIONS = np.linspace(0.0, 1.0, 9)


def _lengths_and_credit(X: np.ndarray, E: np.ndarray, disk: _Disk, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(|X|, |E|) Dubins lengths from poses X to poses E, and the metres of each path in ``disk``
    (estimated from 9 points along it: a stretch between two points in the disk counts). Paths from poses
    farther than 2 turn radii from the disk get no credit (they may cross it on the way, which is then
    left uncounted: the estimate errs on the short side)."""
    L = np.zeros((len(X), len(E)))
    C = np.zeros_like(L)
    close = np.hypot(X[:, 0] - disk.c[0], X[:, 1] - disk.c[1]) <= disk.R + 2 * r
    near, far = np.flatnonzero(close), np.flatnonzero(~close)
    if far.size:
        L[far] = shortest_lengths(X[far][:, None, :], E[None, :, :], r)
    if near.size:
        q0 = np.broadcast_to(X[near][:, None, :], (len(near), len(E), 3)).reshape(-1, 3)
        q1 = np.broadcast_to(E[None, :, :], (len(near), len(E), 3)).reshape(-1, 3)
        length, pts = shortest_points(q0, q1, r, CREDIT_FRACTIONS)
        ins = np.hypot(pts[..., 0] - disk.c[0], pts[..., 1] - disk.c[1]) <= disk.R
        share = (ins[:, :-1] & ins[:, 1:]).sum(axis=1) / (len(CREDIT_FRACTIONS) - 1)
        L[near] = length.reshape(len(near), len(E))
        C[near] = (share * length).reshape(len(near), len(E))
    return L, C


def _dp_stages(start, disks: list[_Disk], order: list[int], vehicle: Vehicle) -> tuple[list[_Stage], float]:
    """The best visit of each sensor along ``order`` (entry pose and manoeuvre), and its length in metres."""
    r, v = vehicle.turn_radius_m, vehicle.speed_mps
    X = np.array([start], dtype=float)
    D = np.zeros(1)
    backs = []
    for pos, j in enumerate(order):
        d = disks[j]
        need = d.need_m(v)
        last = pos == len(order) - 1
        lp, lphi, ldir = _loiter_entries(d, ANGLES)
        stages = [_Stage(_pose(p), "loiter", float(di), float(ph)) for p, ph, di in zip(lp, lphi, ldir, strict=True)]
        ent = [lp]
        pass_exits = []
        th = np.arange(PASS_ANGLES) * TWO_PI / PASS_ANGLES
        for dev in PASS_DEVIATIONS:
            if need <= 2 * d.R * math.cos(dev) - 1.0:
                p = np.stack([d.c[0] + d.R * np.cos(th), d.c[1] + d.R * np.sin(th),
                              np.mod(th + math.pi + dev, TWO_PI)], 1)
                q = p.copy()
                q[:, 0] += need * np.cos(p[:, 2])
                q[:, 1] += need * np.sin(p[:, 2])
                ent.append(p)
                pass_exits.append(q)
                stages += [_Stage(_pose(a), "pass", 0.0, 0.0) for a in p]
        E = np.concatenate(ent)
        L, C = _lengths_and_credit(X, E, d, r)
        from_x = np.argmin(D[:, None] + L - C, axis=0)
        cols = np.arange(len(E))
        cin = D[from_x] + L[from_x, cols]
        need_e = np.maximum(0.0, need - C[from_x, cols])  # what is left to receive at each entry
        nl = len(lp)
        # exits: completion of every loiter entry, the grid of egress angles (not for the last sensor), passes
        done_phi = lphi + ldir * need_e[:nl] / d.R
        xs = [_circle_poses(d, done_phi, ldir)]
        costs = [cin[:nl] + need_e[:nl]]
        via = [np.arange(nl)]
        if not last:
            grid = np.arange(ANGLES) * TWO_PI / ANGLES
            for direction in (1.0, -1.0):
                idx = np.flatnonzero(ldir == direction)
                arcs = _arc_lengths(d.R, lphi[idx][:, None], direction, grid[None, :], need_e[idx][:, None])
                tot = cin[idx][:, None] + arcs
                best = np.argmin(tot, axis=0)
                xs.append(_circle_poses(d, grid, np.full(len(grid), direction)))
                costs.append(tot[best, np.arange(len(grid))])
                via.append(idx[best])
        if pass_exits:
            pe = E[nl:]
            q = pe.copy()
            q[:, 0] += need_e[nl:] * np.cos(pe[:, 2])
            q[:, 1] += need_e[nl:] * np.sin(pe[:, 2])
            xs.append(q)
            costs.append(cin[nl:] + need_e[nl:])
            via.append(np.arange(nl, len(E)))
        X = np.concatenate(xs)
        D = np.concatenate(costs)
        via_e = np.concatenate(via)
        backs.append((stages, from_x, via_e))
    # backtrack: exit -> entry -> previous exit
    k = int(np.argmin(D))
    total = float(D[k])
    chosen: list[_Stage] = []
    for stages, from_x, via_e in reversed(backs):
        e = int(via_e[k])
        chosen.append(stages[e])
        k = int(from_x[e])
    return chosen[::-1], total


def _replay(start, disks: list[_Disk], order: list[int], stages: list[_Stage], vehicle: Vehicle
            ) -> tuple[list[Segment], list[int]]:
    """Fly the planned entries in order, counting time in range on the way in: a sensor finished before its
    entry is left at once, a loiter or pass lasts only for the rest, and each egress is chosen again for the
    next entry. Returns the segments and the sensors whose loiter circle is flown."""
    r, v = vehicle.turn_radius_m, vehicle.speed_mps
    pose = _pose(start)
    since_pose = pose
    pending: list[Segment] = []
    out: list[Segment] = []
    loitered: list[int] = []
    for pos, (j, st) in enumerate(zip(order, stages, strict=True)):
        d = disks[j]
        leg = shortest_path(pose, st.entry, r).segments()
        chain = pending + leg
        got, done_at = _progress(since_pose, chain, d, d.need_m(v))
        if done_at is not None:
            part, pose = _cut(since_pose, chain, done_at)
            out += part
            since_pose, pending = pose, []
            continue
        out += chain
        pose = st.entry
        need = max(0.0, d.need_m(v) - got)
        last = pos == len(order) - 1
        if st.kind == "pass":
            seg = [Segment("S", need)] if need > tol.length else []
            out += seg
            pose = chain_end(pose, seg)
            since_pose, pending = pose, []
            continue
        loitered.append(j)
        done_phi = st.phi + st.direction * need / d.R
        out += _arc(d.R, st.direction, need)
        done_pose = _pose(_circle_poses(d, np.array([done_phi]), np.array([st.direction]))[0])
        if last:
            pose = done_pose
            break
        psi = np.concatenate([np.arange(ANGLES) * TWO_PI / ANGLES, [done_phi]])
        arcs = _arc_lengths(d.R, st.phi, st.direction, psi, need)
        exits = _circle_poses(d, psi, np.full(len(psi), st.direction))
        dub, credit = _lengths_and_credit(exits, np.array([stages[pos + 1].entry]), disks[order[pos + 1]], r)
        k = int(np.argmin(arcs + dub[:, 0] - credit[:, 0]))
        # the extra arc to the egress is flown with the next leg (it may be cut if the next sensor finishes)
        since_pose, pending = done_pose, _arc(d.R, st.direction, arcs[k] - need)
        pose = _pose(exits[k])
    return out, loitered


def _optimized_fixed_wing(start, disks, vehicle) -> tuple[list[Segment], list[int], list[int]]:
    orders = []
    if len(disks) <= GTSP_MAX_SENSORS:
        orders.append(gtsp_order(start, disks, vehicle))
    orders.append(centre_order(start, disks))
    best = None
    seen = set()
    for order in orders:
        if tuple(order) in seen:
            continue
        seen.add(tuple(order))
        stages, _ = _dp_stages(start, disks, order, vehicle)
        segs, loitered = _replay(start, disks, order, stages, vehicle)
        length = sum(s.length for s in segs)
        if best is None or length < best[0]:
            best = (length, segs, order, loitered)
    assert best is not None
    return best[1], best[2], best[3]


# --- quadrotor ---------------------------------------------------------------------------------------------

def _straight(p, q) -> list[Segment]:
    dx, dy = q[0] - p[0], q[1] - p[1]
    dist = math.hypot(dx, dy)
    return [Segment("S", dist, heading=math.atan2(dy, dx))] if dist > tol.length else []


def _nearest_in_disk(p: np.ndarray, d: _Disk) -> np.ndarray:
    off = p - d.c
    dist = float(np.hypot(*off))
    return p.copy() if dist <= d.R else d.c + off * (d.R / dist)


def _hover_chain(start, disks: list[_Disk], vehicle: Vehicle, next_rule: NextRule, move: bool
                 ) -> tuple[list[Segment], list[int], list[np.ndarray]]:
    """Straight to the nearest point of each disk; hover there (``move``: first move inside the disk,
    while receiving, towards the next disk of ``next_rule``)."""
    v = vehicle.speed_mps
    p = np.array(start[:2], dtype=float)
    remaining = list(range(len(disks)))
    out: list[Segment] = []
    order: list[int] = []
    hovers: list[np.ndarray] = []
    j = next_rule((float(p[0]), float(p[1]), 0.0), remaining)
    while True:
        d = disks[j]
        a = _nearest_in_disk(p, d)
        out += _straight(p, a)
        remaining.remove(j)
        order.append(j)
        b = a
        if move and remaining:
            nxt = next_rule((float(a[0]), float(a[1]), 0.0), remaining)
            reach = d.need_s * v
            th = np.linspace(0, TWO_PI, 64, endpoint=False)
            ring = np.stack([np.cos(th), np.sin(th)], 1)
            cand = np.concatenate([[a], d.c + d.R * ring, a + reach * ring,
                                   [a + (disks[nxt].c - a) * min(1.0, reach / max(tol.length, float(np.hypot(*(disks[nxt].c - a)))))]])
            ok = (np.hypot(*(cand - d.c).T) <= d.R + tol.length) & (np.hypot(*(cand - a).T) <= reach + tol.length)
            cand = cand[ok]
            gap = np.maximum(0.0, np.hypot(*(cand - disks[nxt].c).T) - disks[nxt].R)
            score = gap + 1e-3 * np.hypot(*(cand - a).T)
            b = cand[int(np.argmin(score))]
            if not (np.hypot(*(b - d.c)) <= d.R + tol.contain):
                b = a
        moved = _straight(a, b)
        out += moved
        hover = d.need_s - sum(s.length for s in moved) / v
        if hover > 1e-9:
            out.append(Segment("H", 0.0, duration_s=float(hover)))
        hovers.append(b)
        p = b
        if not remaining:
            break
        j = next_rule((float(p[0]), float(p[1]), 0.0), remaining) if not move else nxt
    return out, order, hovers


# --- one entry point ---------------------------------------------------------------------------------------

def _planner_order(name: str, start, disks: list[_Disk], vehicle: Vehicle, seed: int | None) -> NextRule:
    if name == "random":
        return _fixed_order_rule([int(k) for k in np.random.default_rng(seed).permutation(len(disks))])
    if name == "greedy":
        return _greedy_rule(disks, vehicle)
    if name == "data_driven":
        return _fixed_order_rule([k - 1 for k in assignment_order(_egress_costs(start, disks, vehicle))])
    raise ValueError(f"unknown planner {name!r}")


def plan_tour(start: tuple[float, float, float], sensors: list[Sensor], vehicle: Vehicle, planner: str,
              seed: int | None = None, *, start_s: float = 0.0) -> Tour:
    """Plan a tour collecting every sensor's data from ``start`` (x, y, heading) and simulate it."""
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; use one of {', '.join(PLANNERS)}")
    check_problem(sensors, vehicle)
    start = (float(start[0]), float(start[1]), float(start[2]) % TWO_PI)
    t0 = time.perf_counter()
    disks = _disks(sensors)
    loiters: list[Loiter] = []
    segs: list[Segment]
    order: list[int]
    if not sensors:
        segs, order = [], []
    elif vehicle.kind == "quadrotor":
        if planner == "optimized":
            candidates = []
            for rule in (_fixed_order_rule([k - 1 for k in _quad_order(start, disks)]), _greedy_rule(disks, vehicle)):
                candidates.append(_hover_chain(start, disks, vehicle, rule, move=True))
            segs, order, hovers = min(candidates, key=lambda c: _chain_duration(c[0], vehicle))
        else:
            segs, order, hovers = _hover_chain(start, disks, vehicle, _planner_order(planner, start, disks, vehicle, seed),
                                               move=False)
        loiters = [Loiter(disks[j].sensor.id, float(b[0]), float(b[1]), 0.0) for j, b in zip(order, hovers, strict=True)]
    else:
        if planner == "optimized":
            segs, order, loitered = _optimized_fixed_wing(start, disks, vehicle)
        else:
            segs, order = _loiter_chain(start, disks, vehicle, _planner_order(planner, start, disks, vehicle, seed))
            loitered = order
        loiters = [Loiter(disks[j].sensor.id, float(disks[j].c[0]), float(disks[j].c[1]), disks[j].R)
                   for j in order if j in set(loitered)]
    planning_s = time.perf_counter() - t0
    ordered = [sensors[j] for j in order]
    tour = Tour(planner=planner, start=start, vehicle=vehicle, sensors=list(sensors), order=[s.id for s in ordered],
                segments=segs, loiters=loiters, planning_s=planning_s, start_s=start_s)
    if not (math.isfinite(tour.length_m) and math.isfinite(tour.path_duration_s)):
        raise PlanningError("the tour has no finite length or duration (coordinates, ranges and speed too far apart)")
    tour.visits = simulate(start, segs, vehicle, ordered, t_offset=start_s)
    tour.lower_bound_s = start_s + lower_bound_s(start, sensors, vehicle)
    return tour


def _chain_duration(segs: list[Segment], vehicle: Vehicle) -> float:
    return sum(segment_duration(s, vehicle) for s in segs)


def _quad_order(start, disks: list[_Disk]) -> list[int]:
    """Nodes 1..n of an LKH open tour over the disks' gaps (a straight-line TSP with neighbourhoods' order)."""
    c = np.array([start[:2]] + [d.c for d in disks])
    R = np.array([0.0] + [d.R for d in disks])
    cost = np.maximum(0.0, np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1]) - R[:, None] - R[None, :])
    cost[:, 0] = 0.0
    if len(c) < 4:
        return list(range(1, len(c)))
    return _lkh(_scaled(cost, 100_000), runs=1)[1:-1]


def replan(tour: Tour, at_s: float, sensors: list[Sensor], planner: str | None = None,
           seed: int | None = None) -> Tour:
    """Re-plan the rest of a tour at mission time ``at_s`` when sensors turn out different (more data, a
    slower link): ``sensors`` are their current estimates. The new tour starts from the vehicle's pose
    at ``at_s`` and collects what each sensor has not yet sent (its ``sensors`` carry the remaining bytes)."""
    got = received_by(tour, at_s, sensors)
    rest = [replace(s, data_bytes=s.data_bytes - got.get(s.id, 0.0)) for s in sensors
            if got.get(s.id, 0.0) < s.data_bytes - 1e-6]
    return plan_tour(pose_at(tour, at_s), rest, tour.vehicle, planner or tour.planner, seed, start_s=at_s)


__all__ = ["PLANNERS", "PlanningError", "assignment_order", "check_problem", "gtsp_order", "plan_tour",
           "pose_at", "received_by", "replan", "timed_samples"]
