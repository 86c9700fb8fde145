"""Planar meshes at three LODs for the demo city: time, faces and bytes per LOD (a Table 5.1 analogue).

For each size: the demo city (3 cm noise, 2 % outliers) is generated, its planes are extracted by
``workers.planes.extract_planes`` (``--source extract``, the default) or taken from the ground
truth (``--source truth``, exact polygons), every plane is meshed at fine, medium and coarse, the
points on no plane become residual pieces, and the map tileset is written (without the point
tileset). The cloud's bytes are its stored form, float32 xyz + uint8 rgb = 15 bytes per point.

    python bench/meshes.py [--sizes 1000000,4400000] [--source extract|truth] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tiles.mesh_tileset import write_map_tileset  # noqa: E402
from workers.democity import CityParams, generate_city  # noqa: E402
from workers.meshes import LODS, plane_meshes, residual_meshes, storage_report, truth_planes  # noqa: E402


def run(n: int, source: str, work: Path) -> dict:
    t0 = time.perf_counter()
    city = generate_city(CityParams(points=n))
    xyz = city.xyz - np.asarray(city.truth["frame_origin"])
    out: dict = {"points": n, "generate_s": round(time.perf_counter() - t0, 3), "source": source}
    t0 = time.perf_counter()
    if source == "extract":
        from workers.planes import PlaneParams, extract_planes

        found = extract_planes(xyz, PlaneParams())
        planes, labels = found.planes, found.labels
    else:
        planes, labels = truth_planes(city.truth), city.labels
    out["planes"] = len(planes)
    out["extract_s"] = round(time.perf_counter() - t0, 3)
    t0 = time.perf_counter()
    meshes = plane_meshes(planes)
    out["mesh_s"] = round(time.perf_counter() - t0, 3)
    t0 = time.perf_counter()
    residual = residual_meshes(xyz[labels < 0])
    out["residual_s"] = round(time.perf_counter() - t0, 3)
    out["planes_and_lods_s"] = round(out["extract_s"] + out["mesh_s"] + out["residual_s"], 3)
    t0 = time.perf_counter()
    info = write_map_tileset(work / f"map-{n}", meshes, residual=residual.pieces)
    out["tileset_s"] = round(time.perf_counter() - t0, 3)
    out["tileset"] = {"tiles": info.tiles, "bytes": info.bytes, "lod_tiles": info.lod_tiles}
    report = storage_report(n, 15 * n, meshes, residual)
    out["storage"] = report
    out["faces_per_feature"] = {
        lod: {
            "median": float(np.median([len(m[lod].faces) for m in meshes.values()])),
            "max": int(max(len(m[lod].faces) for m in meshes.values())),
        }
        for lod in LODS
    }
    out["max_hausdorff_m"] = {lod: round(max(m[lod].hausdorff_m for m in meshes.values()), 4) for lod in LODS}
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000000,4400000")
    ap.add_argument("--source", choices=("extract", "truth"), default="extract")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "meshes", "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            result["runs"].append(run(n, args.source, Path(tmp)))
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
