"""Localising a scan against a map's planes: ``POST /api/maps/{map_id}/localize`` (docs/localization.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

from schemas.errors import ErrorBody
from schemas.localize import (
    LocalizeReplay,
    LocalizeRequest,
    LocalizeResult,
    PlaneMatchPublic,
    ReplayRequest,
    ReplayTrackPublic,
)
from server.dependencies import MapRow, StateDep
from workers.localize.lidar import LidarParams
from workers.localize.locate import localize
from workers.localize.match import MapPlanes
from workers.localize.replay import default_path, replay
from workers.localize.scanplanes import extract_scan_planes, planes_from_descriptors

router = APIRouter(prefix="/api/maps/{map_id}", tags=["localize"])
_ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorBody}, 403: {"model": ErrorBody}, 404: {"model": ErrorBody},
           409: {"model": ErrorBody}, 422: {"model": ErrorBody}}

def _run(body: LocalizeRequest, mp: MapPlanes) -> LocalizeResult:
    if body.planes is not None:
        scan = planes_from_descriptors([p.normal for p in body.planes] or np.zeros((0, 3)),
                                       [p.offset for p in body.planes], [p.inliers for p in body.planes])
    else:
        pattern = body.lidar
        lidar = LidarParams() if pattern is None else LidarParams(
            beams=pattern.beams, fov_deg=pattern.fov_deg, azimuth_step_deg=pattern.azimuth_step_deg)
        scan = extract_scan_planes(np.asarray(body.points, float).reshape(-1, 3), lidar=lidar)
    prior = body.prior
    found = localize(mp, scan,
                     prior_position=None if prior is None else np.asarray(prior.position, float),
                     prior_sigma_m=None if prior is None else prior.sigma_m,
                     prior_rotation=None if prior is None or prior.rotation is None else np.asarray(prior.rotation),
                     rotation_sigma_deg=2.0 if prior is None else prior.rotation_sigma_deg)
    return LocalizeResult(
        position=[float(v) for v in found.position], rotation=np.asarray(found.rotation, float).tolist(),
        matched=len(found.matches), error_estimate_m=float(found.error_estimate_m),
        unobservable_axes=[[float(v) for v in a] for a in found.unobservable_axes], scan_planes=found.scan_planes,
        matches=[PlaneMatchPublic(scan=s, map_plane=m) for s, m in found.matches])


@router.post("/localize", response_model=LocalizeResult, responses=_ERRORS)
async def localize_scan(body: LocalizeRequest, row: MapRow, state: StateDep) -> LocalizeResult:
    """The sensor's pose in the map from a scan's planes (or its raw points), matched to the map's planes.

    422 ``too_few_planes`` when the scan has fewer than 2 planes, ``not_localized`` when no pose
    explains two of them, ``underdetermined`` when, without a prior, the matched planes leave an axis
    unobservable; never a guessed position.
    """
    mp = state.store.planes(row)
    return await run_in_threadpool(_run, body, mp)


def _vec(v: np.ndarray) -> list[float] | None:
    return [float(x) for x in v] if np.isfinite(v).all() else None


def _replay(body: ReplayRequest, mp: MapPlanes, map_dir) -> LocalizeReplay:
    from workers.pipeline import load_cloud, load_meshes, triangles_of

    xyz, _rgb, meta = load_cloud(map_dir)
    path = np.asarray(body.path, float) if body.path is not None else default_path(meta.bounds_min, meta.bounds_max)
    tri, _feature = triangles_of(load_meshes(map_dir)["fine"])
    r = replay(tri, np.asarray(xyz, float), mp, path, speed_mps=body.speed_mps, scan_hz=body.scan_hz, seed=body.seed,
               icp=body.icp)
    tracks = []
    for t in r.tracks:
        s = t.summary()
        tracks.append(ReplayTrackPublic(method=t.method, positions=[_vec(p) for p in t.positions],
                                        errors_m=[float(e) if np.isfinite(e) else None for e in t.errors],
                                        mean_m=s["mean_m"], max_m=s["max_m"], available=s["available"]))
    return LocalizeReplay(path=r.path.tolist(), length_m=r.length_m, times_s=r.times.tolist(),
                          truth=r.truth.tolist(), tracks=tracks, matched=r.matched,
                          unobservable=[int(v) for v in r.unobservable], scan_planes=[int(v) for v in r.scan_planes])


@router.post("/localize/replay", response_model=LocalizeReplay, responses=_ERRORS)
async def localize_replay(body: ReplayRequest, row: MapRow, state: StateDep) -> LocalizeReplay:
    """A simulated flight over the map, localised by ours, ICP and GPS (docs/localization.md).

    The map's meshes stand in for the world the LiDAR and GPS see; 422 ``replay_too_long`` above
    120 scans, ``invalid_path`` for a path without two distinct consecutive waypoints.
    """
    mp = state.store.planes(row)
    return await run_in_threadpool(_replay, body, mp, state.store.version_dir(row))
