"""A LAS / LAZ / COPC file into a map's ``cloud/`` without holding its arrays in memory."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from tiles.layout import CLOUD_META, MapLayout
from tiles.layout import partial as partial_of
from workers.ingest import Limits, LocalCloud, load_las_chunked


def ingest_las(path: Path, map_dir: Path, units: str | None = None, *, crs: str | None = None,
               limits: Limits = Limits(), progress: Callable[[float], None] | None = None,
               name: str | None = None, chunk_points: int = 1_000_000) -> tuple[LocalCloud, object]:
    """Read ``path`` chunk by chunk (:func:`workers.ingest.load_las_chunked`) straight into
    ``map_dir/cloud`` (written aside, then renamed, as :func:`workers.pipeline.save_cloud` does; the
    same files, bit for bit). Returns (the LocalCloud on the memmaps, its CloudMeta)."""
    from workers.pipeline import CloudMeta

    final = MapLayout(map_dir).cloud
    partial = partial_of(final)
    shutil.rmtree(partial, ignore_errors=True)
    try:
        cloud = load_las_chunked(Path(path), partial, units, crs=crs, limits=limits, progress=progress, name=name,
                                 chunk_points=chunk_points)
        meta = CloudMeta(
            origin=tuple(float(v) for v in cloud.origin),  # type: ignore[arg-type]
            unit_scale=float(cloud.unit_scale), units=cloud.units,
            bounds_min=cloud.bounds_min, bounds_max=cloud.bounds_max, points=len(cloud), dropped=int(cloud.dropped),
            source_format=cloud.source_format, has_rgb=cloud.rgb is not None,
            georef=cloud.georef.to_json() if cloud.georef is not None else None,
        )
        (partial / CLOUD_META).write_text(json.dumps(asdict(meta), indent=1))
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return cloud, meta
