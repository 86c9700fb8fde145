"""The storage report: the cloud's points and bytes against each LOD's meshes encoded as GLB."""

from __future__ import annotations

import gzip
from typing import Any

from tiles.meshes import mesh_glb
from workers.meshes.model import LODS, FeatureMesh, Residual


def storage_report(n_points: int, cloud_bytes: int, meshes: dict[int, dict[str, FeatureMesh]],
                   residual: Residual | None = None) -> dict[str, Any]:
    """Points and bytes of the cloud against features, vertices, faces and GLB bytes of each LOD.

    Per LOD: ``bytes`` is the size of one GLB holding every mesh of that LOD (tiles/meshes.py),
    ``gzip_bytes`` the same compressed (as served with ``Content-Encoding: gzip``), ``planar_bytes``
    the GLB of the planar features alone; ``reduction`` is ``cloud_bytes / bytes``. With
    ``residual``, its pieces are included (their faces also as ``residual_faces``) and its point
    counts are reported.
    """
    report: dict[str, Any] = {"cloud": {"points": int(n_points), "bytes": int(cloud_bytes)}, "lods": {}}
    for lod in LODS:
        items = [m[lod] for m in meshes.values() if lod in m]
        extra = [p[lod] for p in residual.pieces] if residual is not None else []
        data = mesh_glb(items + extra) if items or extra else b""
        report["lods"][lod] = {
            "features": len(items),
            "vertices": int(sum(len(m.vertices) for m in items + extra)),
            "faces": int(sum(len(m.faces) for m in items + extra)),
            "residual_faces": int(sum(len(m.faces) for m in extra)),
            "bytes": len(data),
            "gzip_bytes": len(gzip.compress(data, 6, mtime=0)) if data else 0,
            "planar_bytes": len(mesh_glb(items)) if items else 0,
            "reduction": round(cloud_bytes / len(data), 1) if data else None,
            "max_hausdorff_m": round(max((m.hausdorff_m for m in items), default=0.0), 4),
        }
    if residual is not None:
        report["residual"] = {"points": residual.points, "meshed_points": residual.meshed_points,
                              "dropped_points": residual.dropped_points, "pieces": len(residual.pieces)}
    return report
