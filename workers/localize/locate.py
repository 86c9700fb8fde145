"""One scan localised against a map's planes: what ``POST /api/maps/{map_id}/localize`` runs.

:func:`localize` takes the scan's planes (descriptors, or found in a raw scan by
:func:`workers.localize.scanplanes.extract_scan_planes`) and an optional prior, runs the consistent
matcher and returns the pose with its uncertainty and unobservable axes. It never guesses:

- fewer than :data:`MIN_PLANES` scan planes → ``UnprocessableError`` ``too_few_planes``;
- no pose explains at least two scan planes → ``UnprocessableError`` ``not_localized``;
- without a prior, directions the matched planes leave unobservable cannot be filled →
  ``UnprocessableError`` ``underdetermined`` (with the axes in the details).

Without a prior the candidate search is the whole map (its centre, with half its diagonal as σ) over
the :data:`NO_PRIOR_PLANES` largest scan planes: slower and less certain, so send a prior when one
exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.errors import UnprocessableError
from tiles.tolerance import tol
from workers.localize.match import MapPlanes, MatchParams, Prior, consistent_match
from workers.localize.scanplanes import ScanPlanes

MIN_PLANES = 2
NO_PRIOR_PLANES = 8


@dataclass(frozen=True)
class Located:
    """position (3,), rotation (3, 3) sensor → map; matches: (scan index, map plane id) pairs;
    error_estimate_m: √ of the largest eigenvalue of the position covariance; unobservable_axes (k, 3)."""

    position: np.ndarray
    rotation: np.ndarray
    matches: list[tuple[int, int]]
    error_estimate_m: float
    unobservable_axes: np.ndarray
    scan_planes: int


def check_rotation(rotation: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    r = np.asarray(rotation, float)
    if r.shape != (3, 3) or not np.isfinite(r).all() or np.abs(r @ r.T - np.eye(3)).max() > tol \
            or np.linalg.det(r) < 0:
        raise UnprocessableError("prior.rotation must be a 3x3 rotation matrix (orthonormal rows, determinant +1)",
                                 code="invalid_rotation", details=[{"field": "prior.rotation",
                                                                    "problem": "not a rotation"}])
    return r


def localize(mp: MapPlanes, scan: ScanPlanes, prior_position: np.ndarray | None = None,
             prior_sigma_m: float | None = None, prior_rotation: np.ndarray | None = None,
             rotation_sigma_deg: float = 2.0, params: MatchParams = MatchParams()) -> Located:
    """The pose of the scan in the map (see the module docstring)."""
    if len(scan) < MIN_PLANES:
        raise UnprocessableError(
            f"the scan has {len(scan)} plane(s); localisation needs at least {MIN_PLANES} with distinct normals",
            code="too_few_planes", details={"planes": len(scan), "required": MIN_PLANES})
    if not len(mp):
        raise UnprocessableError("the map has no planes to match", code="map_has_no_planes")
    has_prior = prior_position is not None
    if has_prior:
        prior = Prior(position=np.asarray(prior_position, float), position_cov=np.eye(3) * float(prior_sigma_m) ** 2,  # type: ignore[arg-type]  # given with the position
                      rotation=None if prior_rotation is None else check_rotation(prior_rotation),
                      rotation_sigma_rad=math.radians(rotation_sigma_deg))
        used = scan
    else:
        lo, hi = mp.lo.min(axis=0), mp.hi.max(axis=0)
        sigma = max(float(np.linalg.norm(hi - lo)) / 2.0, 1.0)
        prior = Prior(position=(lo + hi) / 2.0, position_cov=np.eye(3) * sigma**2)
        keep = np.argsort(-scan.inliers, kind="stable")[:NO_PRIOR_PLANES]
        used = ScanPlanes(scan.normals[keep], scan.offsets[keep], scan.inliers[keep], scan.centroids[keep],
                          scan.spread[keep], scan.labels, scan.method)
        params = MatchParams(**{**params.__dict__, "max_hypotheses": max(params.max_hypotheses, 4000),
                                "max_range_m": 1e9, "gate_offset_m": 1e9})
    m = consistent_match(used, mp, prior, params)
    if m.pose is None or len(m) < MIN_PLANES:
        raise UnprocessableError("no pose in the map explains at least two of the scan's planes",
                                 code="not_localized", details={"planes": len(scan), "matched": len(m)})
    obs = m.pose.observability
    axes = obs.unobservable_axes
    if not has_prior and len(axes):
        raise UnprocessableError("the matched planes leave the position along some axes unobservable; "
                                 "send a prior to fill them", code="underdetermined",
                                 details={"unobservable_axes": axes.round(6).tolist(), "matched": len(m)})
    info = m.pose.info + (np.linalg.inv(prior.position_cov) if has_prior else 0.0)
    cov = np.linalg.inv(info + np.eye(3) * tol.zero)
    err = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))
    idx = m.scan if has_prior else np.argsort(-scan.inliers, kind="stable")[:NO_PRIOR_PLANES][m.scan]
    return Located(position=m.pose.position, rotation=m.pose.rotation,
                   matches=[(int(s), int(mp.ids[j])) for s, j in zip(idx, m.map, strict=True)],
                   error_estimate_m=err, unobservable_axes=axes, scan_planes=len(scan))
