"""Ingest throughput: a demo city of N points (default 5 M) from a LAS file to a built point tileset.

Prints one JSON object: points/s for reading, preparing (validation, units, origin), saving and
tiling, and for the whole ingest, plus the same ingest through the HTTP API (upload → job done).

    python bench/ingest.py [--points 5000000] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from server.settings import Settings  # noqa: E402
from workers.democity import CityParams, generate_city  # noqa: E402
from workers.ingest import prepare_cloud  # noqa: E402
from workers.io import read_point_cloud  # noqa: E402
from workers.io.writers import write_point_cloud  # noqa: E402
from workers.pipeline import build_map, save_cloud  # noqa: E402


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def via_http(las: Path, work: Path) -> dict:
    from fastapi.testclient import TestClient

    from server.app import create_app

    key = "nt_bench_bootstrap_key_000000000000"
    # the map stages only (upload to a viewable map): without navigation cells the upload's job ends with them
    settings = Settings(data_dir=work / "server", bootstrap_key=key, workers=1, job_poll_s=0.05,
                        max_upload_bytes=8 * 1024**3, nav=False)
    headers = {"Authorization": f"Bearer {key}"}
    with TestClient(create_app(settings)) as c:
        t0 = time.perf_counter()
        with open(las, "rb") as f:
            r = c.post("/api/maps", headers=headers, files={"file": (las.name, f)}, data={"name": "bench"})
        r.raise_for_status()
        t_upload = time.perf_counter() - t0
        job_id = r.json()["job_id"]
        while (job := c.get(f"/api/jobs/{job_id}", headers=headers).json())["state"] not in ("succeeded", "failed"):
            time.sleep(0.05)
        total = time.perf_counter() - t0
    if job["state"] != "succeeded":
        raise RuntimeError(f"bench job failed: {job['error']}")
    return {"upload_s": round(t_upload, 3), "total_s": round(total, 3)}


def main() -> int:
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=5_000_000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        city, t_gen = timed(generate_city, CityParams(points=args.points))
        las = work / "city.las"
        _, t_write = timed(write_point_cloud, las, city.xyz, city.rgb)
        n = len(city.xyz)
        del city
        cloud, t_read = timed(read_point_cloud, las)
        local, t_prepare = timed(prepare_cloud, cloud)
        del cloud
        _, t_save = timed(save_cloud, local, work / "map")
        result, t_tiles = timed(build_map, work / "map")
        ingest = t_read + t_prepare + t_save + t_tiles
        http = via_http(las, work)
        out = {
            "bench": "ingest",
            "points": n,
            "las_bytes": las.stat().st_size,
            "generate_s": round(t_gen, 3),
            "write_las_s": round(t_write, 3),
            "read_s": round(t_read, 3),
            "prepare_s": round(t_prepare, 3),
            "save_s": round(t_save, 3),
            "tiles_s": round(t_tiles, 3),
            "tiles": result.tiles,
            "tileset_bytes": result.tileset_bytes,
            "ingest_s": round(ingest, 3),
            "ingest_points_per_s": round(n / ingest),
            "read_points_per_s": round(n / t_read),
            "tiles_points_per_s": round(n / t_tiles),
            "http_upload_s": http["upload_s"],
            "http_total_s": http["total_s"],
            "http_points_per_s": round(n / http["total_s"]),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        }
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
