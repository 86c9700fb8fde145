"""A localisation replay over a built map: what ``POST /api/maps/{map_id}/localize/replay`` runs.

The map stands in for the world: rays of the simulated LiDAR and GPS hit the map's own fine meshes
(planes and the non-planar pieces), the ICP baseline registers against the map's cloud, and the
planes matched are the map's planes. A flight along ``path`` (map-local waypoints) is then flown
once, seeded, as in the benchmark (:func:`workers.localize.experiment.fly`): the true track, ours
(consistent plane matching and the filter), point-to-plane ICP and GPS, the map planes ours matched
at every scan and each method's error along the path.

Without a path the flight runs along the map's long horizontal axis through the centre of its
bounds, 6 m inside each end, ``DEFAULT_ALTITUDE_M`` above the lowest point (the demo city's main
street); for other maps send the path (the viewer sends its mission path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from schemas.errors import UnprocessableError
from workers.localize.experiment import FlightParams, IcpTracker, fly
from workers.localize.lidar import LidarParams
from workers.localize.match import MapPlanes
from workers.localize.world import Raycaster, World

DEFAULT_ALTITUDE_M = 6.0
#: the most scans one replay flies (each costs a ray cast, a plane extraction, matching and ICP)
MAX_SCANS = 120
REPLAY_METHODS = ("ours", "icp", "gps")


@dataclass(frozen=True)
class ReplayTrack:
    """positions (K, 3) NaN where the method gave nothing; errors (K,) m, NaN likewise."""

    method: str
    positions: np.ndarray
    errors: np.ndarray

    def summary(self) -> dict:
        ok = np.isfinite(self.errors)
        e = self.errors[ok]
        return {"mean_m": float(e.mean()) if len(e) else None, "max_m": float(e.max()) if len(e) else None,
                "available": float(ok.mean()) if len(ok) else 0.0}


@dataclass(frozen=True)
class Replay:
    times: np.ndarray
    truth: np.ndarray
    tracks: list[ReplayTrack]
    matched: list[list[int]]
    unobservable: np.ndarray
    scan_planes: np.ndarray
    path: np.ndarray
    length_m: float


def default_path(bounds_min: ArrayLike, bounds_max: ArrayLike, altitude_m: float = DEFAULT_ALTITUDE_M) -> np.ndarray:
    """(2, 3): the centre line of the bounds' longer horizontal axis, 6 m inside each end."""
    lo, hi = np.asarray(bounds_min, float), np.asarray(bounds_max, float)
    c = (lo + hi) / 2
    axis = 0 if hi[0] - lo[0] >= hi[1] - lo[1] else 1
    a, b = c.copy(), c.copy()
    inset = min(6.0, (hi[axis] - lo[axis]) / 4)
    a[axis], b[axis] = lo[axis] + inset, hi[axis] - inset
    a[2] = b[2] = lo[2] + altitude_m
    return np.stack([a, b])


def replay(triangles: np.ndarray, cloud: np.ndarray, mp: MapPlanes, path: np.ndarray, speed_mps: float = 10.0,
           scan_hz: float = 2.0, seed: int = 0, icp: bool = True, azimuth_step_deg: float = 0.4) -> Replay:
    """Fly ``path`` over the map (see the module docstring). Raises ``UnprocessableError`` when the
    flight would take more than :data:`MAX_SCANS` scans or the map has no geometry or planes."""
    path = np.asarray(path, float).reshape(-1, 3)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    length = float(seg.sum())
    if len(path) < 2 or length <= 0 or (seg <= 0).any():
        raise UnprocessableError("the path needs at least two distinct consecutive waypoints", code="invalid_path",
                                 details=[{"field": "path", "problem": "fewer than two distinct waypoints"}])
    scans = int(math.floor(length / (speed_mps / scan_hz))) + 1
    if scans > MAX_SCANS:
        raise UnprocessableError(
            f"the flight takes {scans} scans; a replay flies at most {MAX_SCANS} (shorten the path or lower scan_hz)",
            code="replay_too_long", details={"scans": scans, "max_scans": MAX_SCANS})
    if not len(triangles) or not len(mp):
        raise UnprocessableError("the map has no meshes or planes to localise against", code="map_has_no_planes")
    world = World(name="map", triangles=np.asarray(triangles, float), cloud=np.asarray(cloud, float), path=path,
                  footprints=[], sigma_m=0.03, bounds=np.stack([cloud.min(axis=0), cloud.max(axis=0)]))
    params = FlightParams(seed=seed, speed_mps=speed_mps, scan_hz=scan_hz, icp=icp,
                          lidar=LidarParams(azimuth_step_deg=azimuth_step_deg))
    # a flight over a map is short: weave within its street, as the benchmark's truth does
    params = replace(params, weave_m=min(params.weave_m, 1.0), weave_period_m=max(40.0, min(150.0, length / 2)))
    tracker = IcpTracker(world.cloud) if icp else None
    res = fly(world, mp, params, Raycaster(world.triangles), tracker)
    tracks = []
    for m in REPLAY_METHODS:
        if m == "icp" and not icp:
            continue
        est = res.estimates[m]
        tracks.append(ReplayTrack(method=m, positions=est, errors=np.linalg.norm(est - res.truth, axis=1)))
    return Replay(times=res.times, truth=res.truth, tracks=tracks, matched=res.matched, unobservable=res.unobservable,
                  scan_planes=res.scan_planes, path=path, length_m=length)
