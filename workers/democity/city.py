"""Generating the village (:func:`generate_city`) and writing it with its truth (:func:`write_demo_city`)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from workers.democity.layout import GRASS, Layout, make_layout, site_planes
from workers.democity.model import (
    FRAME_ORIGIN,
    LABEL_CLUTTER,
    LABEL_OUTLIER,
    CityParams,
    DemoCity,
    check_params,
)
from workers.democity.sampling import (
    allocate,
    sample_convex,
    sample_ground,
    sample_tree,
    sample_vehicle,
    tree_parts,
    vehicle_weight,
)
from workers.democity.truth import truth_document, truth_geometry

_ASPHALT = (88, 88, 94)
_TRUNK = (96, 72, 48)


class _Progress:
    """Reports monotone fractions to ``callback``, at most about once per percent."""

    def __init__(self, callback: Callable[[float], None] | None, lo: float = 0.0, hi: float = 1.0):
        self.callback, self.lo, self.hi, self.last = callback, lo, hi, -1.0

    def __call__(self, fraction: float) -> None:
        value = self.lo + (self.hi - self.lo) * min(max(fraction, 0.0), 1.0)
        if self.callback is not None and (value - self.last >= 0.01 or (fraction >= 1.0 and value > self.last)):
            self.last = value
            self.callback(value)


def _rotate_xy(xyz: np.ndarray, c: float, s: float) -> None:
    """Turn (K, 3) points about z in place."""
    x = xyz[:, 0].copy()
    xyz[:, 0] = c * x - s * xyz[:, 1]
    xyz[:, 1] = s * x + c * xyz[:, 1]


def generate_city(params: CityParams = CityParams(), progress: Callable[[float], None] | None = None) -> DemoCity:
    """The village of ``params`` as a labelled, coloured point cloud with its ground truth.

    Deterministic for a given ``params``; the geometry depends only on seed and size_m.
    Raises InputError (``invalid_points``, ``invalid_sigma``, ...) for parameters out of range.
    """
    check_params(params)
    rng = np.random.default_rng(int(params.seed))
    layout = make_layout(rng, (float(params.size_m[0]), float(params.size_m[1])))
    return sample_layout(params, rng, layout, progress)


def sample_layout(params: CityParams, rng: np.random.Generator, layout: Layout,
                  progress: Callable[[float], None] | None = None) -> DemoCity:
    """The survey of ``layout`` (points, colours, labels, truth), drawing from ``rng`` after the layout.

    :func:`generate_city` is this on the layout of ``params``; workers/democity/edits.py calls it on an
    edited layout. Building ids must be their indices in ``layout.buildings``.
    """
    report = _Progress(progress)
    n_total, sigma, wd = int(params.points), float(params.sigma_m), float(params.wall_density)
    planes = site_planes(layout, wd)
    report(0.02)

    n_out = round(params.outlier_fraction * n_total)
    weights = [p.area * p.density for p in planes]
    weights += [vehicle_weight(v, wd) for v in layout.vehicles]
    weights += [sum(tree_parts(t, wd)) for t in layout.trees]
    counts = allocate(n_total - n_out, np.asarray(weights))
    xyz = np.zeros((n_total, 3), dtype=np.float64)
    base_rgb = np.zeros((n_total, 3), dtype=np.uint8)
    labels = np.full(n_total, LABEL_OUTLIER, dtype=np.int32)
    n_sampled = n_total - n_out
    at = 0
    holes = [b.rect for b in layout.buildings] + [v.rect for v in layout.vehicles]
    for p, k in zip(planes, counts[: len(planes)], strict=True):
        k = int(k)
        if p.kind == "ground":
            pts = sample_ground(rng, k, layout, holes)
        else:
            pts = sample_convex(rng, p.polygon, k)
        pts += p.normal * rng.normal(0.0, sigma, (k, 1))
        xyz[at : at + k] = pts
        labels[at : at + k] = p.id
        if p.kind == "ground":
            on_street = np.zeros(k, dtype=bool)
            for s in layout.streets:
                on_street |= s.rect.contains(pts[:, 0], pts[:, 1])
            base_rgb[at : at + k] = np.where(on_street[:, None], np.array(_ASPHALT, np.uint8), np.array(GRASS, np.uint8))
        else:
            base_rgb[at : at + k] = p.colour
        at += k
        report(0.02 + 0.8 * at / max(n_sampled, 1))
    clutter_counts = counts[len(planes) :]
    for v, k in zip(layout.vehicles, clutter_counts[: len(layout.vehicles)], strict=True):
        k = int(k)
        xyz[at : at + k] = sample_vehicle(rng, v, k, sigma, wd)
        base_rgb[at : at + k] = v.colour
        labels[at : at + k] = LABEL_CLUTTER
        at += k
    for t, k in zip(layout.trees, clutter_counts[len(layout.vehicles) :], strict=True):
        k = int(k)
        pts, k_trunk = sample_tree(rng, t, k, sigma, wd)
        xyz[at : at + k] = pts
        base_rgb[at : at + k - k_trunk] = t.colour
        base_rgb[at + k - k_trunk : at + k] = _TRUNK
        labels[at : at + k] = LABEL_CLUTTER
        at += k
    report(0.85)

    theta = math.radians(params.rotation_deg)
    cos_t, sin_t = math.cos(theta), math.sin(theta)
    _rotate_xy(xyz[:at], cos_t, sin_t)
    truth_planes, lo, hi = truth_geometry(layout, planes, cos_t, sin_t)
    xyz[at:] = rng.uniform(lo, hi, (n_out, 3))
    xyz += np.asarray(FRAME_ORIGIN)
    rgb = np.clip(base_rgb.astype(np.int16) + rng.integers(-9, 10, (n_total, 3), dtype=np.int16), 0, 255).astype(np.uint8)
    rgb[at:] = rng.integers(0, 256, (n_out, 3), dtype=np.uint8)
    report(0.9)
    order = rng.permutation(n_total)
    xyz, rgb, labels = xyz[order], rgb[order], labels[order]
    truth = truth_document(params, layout, planes, truth_planes, counts, lo, hi, cos_t, sin_t, n_out, xyz)
    report(1.0)
    return DemoCity(xyz=xyz, rgb=rgb, labels=labels, truth=truth)


def truth_path_for(out: Path) -> Path:
    """Where :func:`write_demo_city` puts the truth of the cloud ``out``: ``<stem>.truth.json`` beside it."""
    out = Path(out)
    return out.with_name(out.stem + ".truth.json")


def write_demo_city(out: Path, params: CityParams = CityParams(), progress: Callable[[float], None] | None = None) -> dict:
    """Generate the village and write the cloud to ``out`` (format by extension) and its truth JSON.

    Returns {"points", "planes", "buildings", "path", "truth_path", "area_m2"}.
    Raises InputError for bad parameters or an unsupported extension (before any work is done).
    """
    from workers.io.formats import detect_format
    from workers.io.writers import write_point_cloud

    out = Path(out)
    fmt = detect_format(out.name)
    city = generate_city(params, _Progress(progress, 0.0, 0.8))
    report = _Progress(progress, 0.8, 1.0)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_point_cloud(out, city.xyz, city.rgb, fmt=fmt, units="m")
    report(0.9)
    truth = dict(city.truth, cloud_file=out.name)
    truth_path = truth_path_for(out)
    truth_path.write_text(json.dumps(truth, indent=1))
    report(1.0)
    return {
        "points": int(city.xyz.shape[0]), "planes": len(truth["planes"]), "buildings": len(truth["buildings"]),
        "path": str(out), "truth_path": str(truth_path), "area_m2": truth["area_m2"],
    }

