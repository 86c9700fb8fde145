"""Point tileset writer speed: N points (default 5 M) to an OGC 3D Tiles 1.1 tileset, then validated.

Two clouds: ``city`` (the procedural demo village, a dense urban survey with RGB) and ``area``
(a 5 km x 5 km x 100 m aerial block, uniform, with RGB). For each: seconds to write, tiles, bytes,
depth, points/s, and the validators' verdicts (schema + semantic problems; glTF errors/warnings
summed over every GLB).

    python bench/tiles_bench.py [--points 5000000] [--max-points-per-tile 60000] [--no-validate] [--json]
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

from tiles.tileset import write_point_tileset  # noqa: E402
from tiles.validate import validate_glb, validate_tileset  # noqa: E402

SCHEMA_DIR = ROOT.parent / "shared" / "spec" / "3d-tiles-1.1-schema"


def city_cloud(n: int) -> tuple[np.ndarray, np.ndarray]:
    from workers.democity import CityParams, generate_city

    city = generate_city(CityParams(points=n))
    xyz = np.asarray(city.xyz, dtype=np.float64)
    return (xyz - xyz.min(0)).astype(np.float32), np.asarray(city.rgb, dtype=np.uint8)


def area_cloud(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    xyz = rng.uniform(0.0, 1.0, (n, 3)) * [5000.0, 5000.0, 100.0]
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return xyz.astype(np.float32), rgb


def run(name: str, xyz: np.ndarray, rgb: np.ndarray, max_points: int, validate: bool, work: Path) -> dict:
    t0 = time.perf_counter()
    info = write_point_tileset(xyz, rgb, work / name, max_points_per_tile=max_points)
    seconds = time.perf_counter() - t0
    out = {
        "points": info.points,
        "seconds": round(seconds, 3),
        "points_per_s": round(info.points / seconds),
        "tiles": info.tiles,
        "bytes": info.bytes,
        "depth": info.depth,
    }
    if validate:
        t0 = time.perf_counter()
        out["tileset_problems"] = (
            len(validate_tileset(info.tileset_path, SCHEMA_DIR)) if SCHEMA_DIR.is_dir() else None
        )
        reports = validate_glb(sorted((work / name).rglob("*.glb")))
        out["gltf_files"] = len(reports)
        out["gltf_errors"] = sum(r["errors"] for r in reports.values())
        out["gltf_warnings"] = sum(r["warnings"] for r in reports.values())
        out["validate_s"] = round(time.perf_counter() - t0, 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=5_000_000)
    ap.add_argument("--max-points-per-tile", type=int, default=60_000)
    ap.add_argument("--no-validate", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result: dict = {"bench": "tiles", "max_points_per_tile": args.max_points_per_tile}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in (("city", city_cloud), ("area", area_cloud)):
            xyz, rgb = make(args.points)
            result[name] = run(name, xyz, rgb, args.max_points_per_tile, not args.no_validate, Path(tmp))
            del xyz, rgb
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
