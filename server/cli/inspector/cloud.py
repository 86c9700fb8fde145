"""The point cloud layer, ``/cloud``: at most a budget of points (a seeded uniform subsample), in the
cloud's own colours or, without them, by height."""

from __future__ import annotations

import numpy as np
import viser

from server.cli.inspector.style import ramp

#: the point cloud layer holds at most this many points (a seeded uniform subsample)
MAX_POINTS = 500_000


def subsample(n: int, limit: int, seed: int = 0) -> np.ndarray:
    """Ascending indices of at most ``limit`` of ``n`` items: all of them, or a seeded uniform sample."""
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=limit, replace=False))


class CloudLayer:
    """``/cloud`` in ``scene``: ``node`` (the point cloud node) holding ``points`` of the cloud ``xyz``
    (N, 3), coloured by ``rgb`` (N, 3) or by height, sized for the scene's ``bounds``."""

    def __init__(self, scene: viser.SceneApi, xyz: np.ndarray, rgb: np.ndarray | None,
                 bounds: tuple[np.ndarray, np.ndarray], max_points: int = MAX_POINTS):
        idx = subsample(len(xyz), max_points)
        pts = np.asarray(xyz[idx], dtype=np.float32).reshape(-1, 3)
        if rgb is not None:
            colors = np.asarray(rgb[idx], dtype=np.uint8).reshape(-1, 3)
        else:
            z = pts[:, 2] if len(pts) else np.zeros(0)
            span = float(z.max() - z.min()) if len(z) else 1.0
            colors = ramp((z - (z.min() if len(z) else 0.0)) / max(span, 1e-9))
        extent = bounds[1] - bounds[0]
        size = 0.5 * float(np.sqrt(max(extent[0] * extent[1], 1.0) / max(len(pts), 1)))
        self.points = len(pts)
        self.node = scene.add_point_cloud(
            "/cloud", pts, colors, point_size=float(np.clip(size, 0.02, 0.5)), precision="float32")
