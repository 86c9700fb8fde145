"""Export speed and size: a built demo city's whole mesh as GLB (both frames, every LOD) and OBJ, and its
tileset as a zip (workers/export.py, what the export routes and ``navtiles export`` run).

Prints one JSON object: the map's features and faces, then per export its bytes and best wall seconds.
The map is georeferenced in EPSG:28992 for the ECEF frame.

    python bench/exports.py [--json] [--points 400000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from schemas.cells import LOD_LEVELS  # noqa: E402
from workers.democity import CityParams, generate_city  # noqa: E402
from workers.export import write_export  # noqa: E402
from workers.geo import georef_for  # noqa: E402
from workers.ingest import prepare_cloud  # noqa: E402
from workers.io import read_point_cloud  # noqa: E402
from workers.io.writers import write_point_cloud  # noqa: E402
from workers.pipeline import build_map, load_meshes, save_cloud  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--points", type=int, default=400_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        city = generate_city(CityParams(seed=5, points=args.points, size_m=(200.0, 160.0)))
        write_point_cloud(d / "city.laz", city.xyz, city.rgb)
        local = prepare_cloud(read_point_cloud(d / "city.laz"), None)
        save_cloud(local, d / "map")
        build_map(d / "map")
        meshes = load_meshes(d / "map")
        georef = georef_for("EPSG:28992", (85_000.0, 446_000.0, 0.0), 1.0)
        out: dict = {"points": args.points, "features": len(meshes["fine"]),
                     "faces": {lod: int(sum(len(f) for _v, f in meshes[lod].values())) for lod in LOD_LEVELS},
                     "exports": {}}
        runs = [(f"glb_{lod}_{frame}", "glb", lod, frame) for lod in LOD_LEVELS for frame in ("local", "ecef")]
        runs += [(f"obj_{lod}", "obj", lod, "local") for lod in LOD_LEVELS] + [("zip", "zip", "fine", "local")]
        for name, fmt, lod, frame in runs:
            best = float("inf")
            size = 0
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                size = write_export(d / "map", fmt, d / f"out.{fmt}", lod=lod, frame=frame, georef=georef)
                best = min(best, time.perf_counter() - t0)
            out["exports"][name] = {"bytes": size, "seconds": round(best, 4),
                                    "mb_per_s": round(size / best / 1e6, 1)}
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
