"""Data-ferrying tours: the sensors, the vehicle, a planned tour, its simulation and a lower bound.

The collection model (the dissertation's chapter 4, simplified to what a planner can use): sensor ``i``
at ``(x, y)`` sends its ``data_bytes`` at ``rate_bps`` to the vehicle whenever the vehicle is within
``comm_radius_m`` of it (horizontal distance; the flight altitude is folded into the radius), so it
needs ``receive_s = data_bytes * 8 / rate_bps`` seconds in range. The vehicle holds one link at a
time, in the tour's order: sensor ``k`` starts sending when the vehicle is in its range after sensor
``k-1`` has finished. A fixed-wing vehicle flies at constant speed on curves of radius at least its
turn radius; a quadrotor flies straight lines and may hover.

:func:`simulate` replays a tour's segments on a time grid and measures, for every sensor, when the
vehicle came in range (``arrive_s``), when its data was complete (``depart_s``) and the bytes received:
planners propose paths, the simulation is what a tour reports. :func:`lower_bound_s` bounds every
tour of every planner from below.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from tiles.tolerance import tol
from workers.ferry.dubins import Segment, _poses_along, sample_segments

VehicleKind = Literal["fixed_wing", "quadrotor"]

SIM_DT_S = 0.05
"""Time step of :func:`simulate` (0.75 m at 15 m/s); boundary crossings are interpolated within a step."""
MAX_SIM_SAMPLES = 400_000


@dataclass(frozen=True)
class Sensor:
    id: str
    x: float
    y: float
    data_bytes: float
    rate_bps: float
    comm_radius_m: float

    @property
    def receive_s(self) -> float:
        return self.data_bytes * 8.0 / self.rate_bps


@dataclass(frozen=True)
class Vehicle:
    kind: VehicleKind
    speed_mps: float
    turn_radius_m: float = 0.0


@dataclass(frozen=True)
class Visit:
    sensor: str
    arrive_s: float
    depart_s: float
    bytes: float


@dataclass(frozen=True)
class Loiter:
    """A loiter circle a fixed-wing tour flies (centred on its sensor) or a hover point of a quadrotor."""

    sensor: str
    x: float
    y: float
    radius_m: float


@dataclass
class Tour:
    planner: str
    start: tuple[float, float, float]
    vehicle: Vehicle
    sensors: list[Sensor]
    order: list[str]
    segments: list[Segment]
    loiters: list[Loiter] = field(default_factory=list)
    planning_s: float = 0.0
    visits: list[Visit] = field(default_factory=list)
    lower_bound_s: float = 0.0
    #: tours made by :func:`workers.ferry.planners.replan` start later than 0 on the mission clock
    start_s: float = 0.0

    @property
    def length_m(self) -> float:
        return float(sum(s.length for s in self.segments))

    @property
    def path_duration_s(self) -> float:
        return float(sum(segment_duration(s, self.vehicle) for s in self.segments))

    @property
    def duration_s(self) -> float:
        """Mission time until the last sensor's data is complete (the path ends there)."""
        last = max((v.depart_s for v in self.visits), default=self.start_s)
        return max(last, self.start_s + self.path_duration_s)

    @property
    def receive_s(self) -> float:
        return float(sum(s.receive_s for s in self.sensors))

    @property
    def overhead_s(self) -> float:
        """Tour time beyond the time the radios need (duration − Σ data/rate)."""
        return self.duration_s - self.start_s - self.receive_s

    @property
    def complete(self) -> bool:
        by_id = {s.id: s for s in self.sensors}
        return len(self.visits) == len(self.sensors) and all(
            v.bytes >= by_id[v.sensor].data_bytes - 1e-6 for v in self.visits)

    def polyline(self, step_m: float = 2.0) -> np.ndarray:
        """The path as (n, 2) points every ``step_m`` metres (first and last pose included)."""
        return sample_segments(self.start, self.segments, step_m)[:, :2]

    def timed_polyline(self, step_m: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """The polyline of :meth:`polyline` and the mission time of each point (n,). A hover repeats its
        point: once when it begins, once when it ends, so that the times never decrease and the position
        between two points is their linear interpolation in time."""
        pts = self.polyline(step_m)
        seg_len = np.diff(pts, axis=0)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(seg_len[:, 0], seg_len[:, 1]))])
        total = self.length_m
        if s[-1] > 0:
            s *= total / s[-1]  # chords to arc length
        v = self.vehicle.speed_mps
        hovers: list[tuple[float, float]] = []  # (arc length, duration)
        at = 0.0
        for seg in self.segments:
            if seg.kind == "H":
                if seg.duration_s > 0:
                    hovers.append((at, float(seg.duration_s)))
            else:
                at += seg.length
        times = s / v
        if not hovers:
            return pts, self.start_s + times
        out_p: list[np.ndarray] = []
        out_t: list[np.ndarray] = []
        k = 0
        waited = 0.0
        for h_at, h_dur in hovers:
            j = int(np.searchsorted(s, h_at, side="right"))  # samples up to the hover's arc position
            out_p.append(pts[k:j])
            out_t.append(times[k:j] + waited)
            here = np.array([[np.interp(h_at, s, pts[:, 0]), np.interp(h_at, s, pts[:, 1])]])
            out_p += [here, here]
            out_t += [np.array([h_at / v + waited]), np.array([h_at / v + waited + h_dur])]
            waited += h_dur
            k = j
        out_p.append(pts[k:])
        out_t.append(times[k:] + waited)
        return np.concatenate(out_p), self.start_s + np.concatenate(out_t)


def segment_duration(seg: Segment, vehicle: Vehicle) -> float:
    return seg.duration_s if seg.kind == "H" else seg.length / vehicle.speed_mps


def timed_samples(start: tuple[float, float, float], segments: list[Segment], vehicle: Vehicle,
                  dt: float = SIM_DT_S) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) and positions (n, 2) of the vehicle every ``dt`` seconds along the segments, end included."""
    total = sum(segment_duration(s, vehicle) for s in segments)
    dt = max(dt, total / MAX_SIM_SAMPLES)
    n = max(1, math.ceil(total / dt - tol.snap))
    times = np.linspace(0.0, total, n + 1)
    pos = np.zeros((n + 1, 2))
    pose = start
    t0 = 0.0
    lo = 0
    for seg in segments:
        t1 = t0 + segment_duration(seg, vehicle)
        hi = int(np.searchsorted(times, t1, side="right"))
        if hi > lo:
            local = times[lo:hi] - t0
            s = local * vehicle.speed_mps if seg.kind != "H" else local
            pos[lo:hi] = _poses_along(pose, seg, s)[:, :2]
        lo = max(lo, hi)
        pose = seg.end_pose(pose)
        t0 = t1
    pos[lo:] = pose[:2]
    return times, pos


def simulate(start: tuple[float, float, float], segments: list[Segment], vehicle: Vehicle,
             ordered: list[Sensor], t_offset: float = 0.0, dt: float = SIM_DT_S,
             received: dict[str, float] | None = None) -> list[Visit]:
    """Replay the tour: each sensor in ``ordered`` sends while the vehicle is in range after the previous
    one finished. ``received`` holds bytes a sensor already sent (a replanned tour's current sensor).
    Times are on the mission clock (``t_offset`` is the tour's start).

    Within a time step the distance to the sensor is taken as linear, so the in-range part of a step
    is one sub-interval: its end when the vehicle enters, its start when it leaves.
    """
    times, pos = timed_samples(start, segments, vehicle, dt)
    visits: list[Visit] = []
    t_from = 0.0
    received = received or {}
    last = len(times) - 1
    for s in ordered:
        already = min(s.data_bytes, received.get(s.id, 0.0))
        need = (s.data_bytes - already) * 8.0 / s.rate_bps
        # look ahead in windows from the step where the previous sensor finished
        i0 = max(0, min(last - 1, int(np.searchsorted(times, t_from, side="right")) - 1))
        got_before, arrive, t_end, window = 0.0, None, None, 4096
        while i0 < last and t_end is None:
            i1 = min(last, i0 + window)
            t0, t1 = times[i0:i1], times[i0 + 1:i1 + 1]
            d = np.hypot(pos[i0:i1 + 1, 0] - s.x, pos[i0:i1 + 1, 1] - s.y) - s.comm_radius_m  # <= 0 in range
            a, b = d[:-1], d[1:]
            with np.errstate(divide="ignore", invalid="ignore"):
                cross = np.clip(np.where(a != b, -a / (b - a), 0.0), 0.0, 1.0)  # where d = 0 within the step
            tc = t0 + cross * (t1 - t0)
            lo = np.maximum(np.where(a <= 0, t0, np.where(b <= 0, tc, np.inf)), t_from)
            hi = np.where(b <= 0, t1, np.where(a <= 0, tc, -np.inf))
            inside = np.maximum(0.0, hi - lo)
            got = got_before + np.cumsum(inside)
            if arrive is None:
                touched = np.flatnonzero(hi >= lo)
                if touched.size:
                    arrive = float(lo[touched[0]])
            if need <= 0.0 and arrive is not None:
                t_end = arrive
                break
            hit = np.flatnonzero(got >= need - 1e-9) if need > 0 else np.zeros(0, dtype=int)
            if hit.size:
                k = int(hit[0])
                t_end = float(lo[k] + (need - (got[k] - inside[k])))
                break
            got_before = float(got[-1])
            i0 = i1
            window *= 4
        if t_end is None:  # not complete by the end of the path
            end = float(times[-1])
            visits.append(Visit(s.id, t_offset + (arrive if arrive is not None else end), t_offset + end,
                                already + got_before * s.rate_bps / 8.0))
            t_from = end
            continue
        visits.append(Visit(s.id, t_offset + (arrive if arrive is not None else t_end), t_offset + t_end,
                            s.data_bytes))
        t_from = t_end
    return visits


def pose_at(tour: Tour, t: float) -> tuple[float, float, float]:
    """The vehicle's pose at mission time ``t`` along the tour (its end after the path)."""
    local = max(0.0, t - tour.start_s)
    pose = tour.start
    for seg in tour.segments:
        d = segment_duration(seg, tour.vehicle)
        if local <= d:
            if seg.kind == "H":
                return pose
            part = replace(seg, length=local * tour.vehicle.speed_mps)
            return part.end_pose(pose)
        local -= d
        pose = seg.end_pose(pose)
    return pose


def _prefix(tour: Tour, t: float) -> list[Segment]:
    local = max(0.0, t - tour.start_s)
    out = []
    for seg in tour.segments:
        d = segment_duration(seg, tour.vehicle)
        if local <= d:
            if local > 1e-12:
                out.append(replace(seg, duration_s=local) if seg.kind == "H"
                           else replace(seg, length=local * tour.vehicle.speed_mps))
            break
        out.append(seg)
        local -= d
    return out


def received_by(tour: Tour, t: float, sensors: list[Sensor]) -> dict[str, float]:
    """Bytes each sensor (with its possibly updated data and rate) has sent by mission time ``t`` along
    the tour's path flown in its order."""
    by_id = {s.id: s for s in sensors}
    ordered = [by_id[i] for i in tour.order if i in by_id]
    visits = simulate(tour.start, _prefix(tour, t), tour.vehicle, ordered, t_offset=tour.start_s)
    return {v.sensor: v.bytes for v in visits}


def gap_tree_m(start: Sequence[float], sensors: list[Sensor]) -> float:
    """Length of the minimum spanning tree of the start and the sensors' range disks, where two disks
    are ``max(0, centre distance − radii)`` apart (Prim's algorithm on the dense graph)."""
    if not sensors:
        return 0.0
    c = np.array([[start[0], start[1]]] + [[s.x, s.y] for s in sensors])
    r = np.array([0.0] + [s.comm_radius_m for s in sensors])
    w = np.maximum(0.0, np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
                   - r[:, None] - r[None, :])
    n = len(c)
    in_tree = np.zeros(n, dtype=bool)
    in_tree[0] = True
    best = w[0].copy()
    total = 0.0
    for _ in range(n - 1):
        cand = np.where(in_tree, np.inf, best)
        k = int(np.argmin(cand))
        total += float(cand[k])
        in_tree[k] = True
        best = np.minimum(best, w[k])
    return total


def lower_bound_s(start: Sequence[float], sensors: list[Sensor], vehicle: Vehicle) -> float:
    """A lower bound on the duration of any tour: Σ receive_s + (gap tree) / speed.

    With one link at a time, a tour alternates receiving (Σ data/rate in all) with travel from the
    disk of a finished sensor to the disk of the next, during which nothing is received; the travel
    of a tour is a path touching the disks in its order, at least the sum of the gaps between
    consecutive disks, which is at least the minimum spanning tree of those gaps.
    """
    return float(sum(s.receive_s for s in sensors)) + gap_tree_m(start, sensors) / vehicle.speed_mps


def flyable(tour: Tour, step_m: float = 1.0, slack: float = 1e-6) -> bool:
    """Whether a fixed-wing tour's polyline turns by at most ``step / turn_radius`` between chords
    (curvature within the turn radius) and every segment respects it; quadrotor tours are straight lines
    and hovers."""
    if tour.vehicle.kind == "quadrotor":
        return all(s.kind in ("S", "H") for s in tour.segments)
    r = tour.vehicle.turn_radius_m
    if any(s.kind == "H" or (s.kind in "LR" and s.radius < r * (1 - slack)) for s in tour.segments):
        return False
    pts = tour.polyline(step_m)
    if len(pts) < 3:
        return True
    v = np.diff(pts, axis=0)
    seg = np.hypot(v[:, 0], v[:, 1])
    keep = seg > tol.length
    v, seg = v[keep], seg[keep]
    ang = np.abs(np.arctan2(v[:-1, 0] * v[1:, 1] - v[:-1, 1] * v[1:, 0], (v[:-1] * v[1:]).sum(axis=1)))
    # a chord of length c on a circle of radius r turns by 2 asin(c / 2r) against its neighbour's mean
    allowed = 2 * np.arcsin(np.minimum(1.0, (seg[:-1] + seg[1:]) / (4 * r)))
    return bool(np.all(ang <= allowed * (1 + slack) + tol.angle))
