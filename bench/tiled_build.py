"""The tiled (out-of-core) build against the in-memory one on generated maps of 1 to 50 M points.

Each map is demo villages side by side (workers/democity, about 42 points per m², one seed each),
written into one LAS file village by village (never more than one village's points in memory), read
chunk by chunk into the map's cloud, then built (planes, meshes, tiles; no navigation) tile by tile
and, up to ``--inmem-max`` points, in memory. Reported per build and stage: wall seconds and the peak
RSS of the process tree (this process and its pool workers, sampled from /proc every 0.1 s), and on
maps built both ways the tiled / in-memory throughput ratio per stage. ``--repeats`` builds of each
kind run in turn (tiled, in memory, tiled, ...), so a drift in the machine's speed moves both; each
stage's wall time is the median of its runs (every run is listed) and the peak the largest. The pools'
fork server is started first, as the server and ``navtiles worker`` start it when they start (its
start is reported).

Goals (docs/scaling.md): the 50 M-point tiled build peaks at 4 GB or less; on maps that fit in memory
each stage's throughput is within 20 % of the in-memory build's (ratio ≥ 0.8).

``make bench`` runs 1 and 2 M points; ``--points 1,2,5,10,25,50`` gives the full table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

VILLAGE_POINTS = 2_500_000
VILLAGE_M = (300.0, 200.0)  # at VILLAGE_POINTS: ~42 points per m²
STAGES = ("ingest", "planes", "meshes", "tiles")


def _tree_rss(root: int) -> int:
    """Bytes resident in process ``root`` and all its descendants."""
    total = 0
    stack = [root]
    while stack:
        pid = stack.pop()
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1]) * 1024
                        break
            for task in os.listdir(f"/proc/{pid}/task"):
                with open(f"/proc/{pid}/task/{task}/children") as f:
                    stack.extend(int(c) for c in f.read().split())
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return total


class Sampler:
    """Peak process-tree RSS per stage (the stage set by :meth:`stage`), sampled in a thread."""

    def __init__(self, period: float = 0.1):
        self.period = period
        self.current = "ingest"
        self.peaks: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.is_set():
            rss = _tree_rss(me)
            self.peaks[self.current] = max(self.peaks.get(self.current, 0), rss)
            time.sleep(self.period)

    def stage(self, name: str) -> None:
        self.current = name

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def write_map(path: Path, points: int, seed: int = 11) -> dict:
    """A LAS file of ``points`` points: villages of up to VILLAGE_POINTS side by side, written one by one."""
    import laspy

    from workers.democity import CityParams, generate_city

    villages = max(1, math.ceil(points / VILLAGE_POINTS))
    per = [points // villages + (1 if i < points % villages else 0) for i in range(villages)]
    cols = math.ceil(math.sqrt(villages))
    s = math.sqrt(per[0] / VILLAGE_POINTS)
    size = (round(VILLAGE_M[0] * s, 1), round(VILLAGE_M[1] * s, 1))
    header = laspy.LasHeader(point_format=2, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([365_000.0, 4_477_000.0, 100.0])
    t0 = time.perf_counter()
    with laspy.open(str(path), mode="w", header=header) as writer:
        for i, k in enumerate(per):
            city = generate_city(CityParams(seed=seed + i, points=k, size_m=size))
            xyz = city.xyz
            xyz[:, 0] += (i % cols) * size[0]
            xyz[:, 1] += (i // cols) * size[1]
            rec = laspy.ScaleAwarePointRecord.zeros(k, header=header)
            rec.x, rec.y, rec.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
            wide = city.rgb.astype(np.uint16) * np.uint16(257)
            rec.red, rec.green, rec.blue = wide[:, 0], wide[:, 1], wide[:, 2]
            writer.write_points(rec)
            del city, xyz, rec, wide
    return {"villages": villages, "village_m": list(size), "generate_s": round(time.perf_counter() - t0, 1)}


def run_build(las: Path, work: Path, tiled: bool, processes: int) -> dict:
    from workers.pipeline import BuildParams, build_map
    from workers.tiled.ingest import ingest_las

    map_dir = work / ("tiled" if tiled else "inmem")
    shutil.rmtree(map_dir, ignore_errors=True)
    wall: dict[str, float] = {}
    with Sampler() as sampler:
        t0 = time.perf_counter()
        ingest_las(las, map_dir)
        wall["ingest"] = time.perf_counter() - t0
        marks = {"t": time.perf_counter(), "stage": None}

        def progress(stage: str, _fraction: float) -> None:
            if stage != marks["stage"]:
                now = time.perf_counter()
                if marks["stage"] is not None:
                    wall[marks["stage"]] = now - marks["t"]
                marks["t"], marks["stage"] = now, stage
                sampler.stage(stage)

        result = build_map(map_dir, progress, BuildParams(tiled=tiled, processes=processes))
        wall[marks["stage"]] = time.perf_counter() - marks["t"]
    shutil.rmtree(map_dir, ignore_errors=True)
    return {"wall_s": {k: round(v, 2) for k, v in wall.items()}, "total_s": round(sum(wall.values()), 1),
            "peak_gb": {k: round(v / 1e9, 2) for k, v in sampler.peaks.items()},
            "peak_total_gb": round(max(sampler.peaks.values()) / 1e9, 2),
            "planes": result.planes, "points_on_planes": result.points_on_planes, "tiles": result.tiles,
            "stage_timings_s": result.timings}


def merge_runs(runs: list[dict]) -> dict:
    """One build's figures from its repeated runs: per stage the median wall time (and every run's),
    the largest peak; the counts of the first run (every run builds the same map)."""
    wall = {k: round(statistics.median(r["wall_s"][k] for r in runs), 2) for k in runs[0]["wall_s"]}
    peaks = {k: max(r["peak_gb"].get(k, 0.0) for r in runs) for k in runs[0]["peak_gb"]}
    return {**runs[0], "wall_s": wall, "total_s": round(sum(wall.values()), 1), "peak_gb": peaks,
            "peak_total_gb": max(r["peak_total_gb"] for r in runs),
            "runs_wall_s": {k: [r["wall_s"][k] for r in runs] for k in wall},
            "same_in_every_run": all((r["planes"], r["points_on_planes"], r["tiles"]) ==
                                     (runs[0]["planes"], runs[0]["points_on_planes"], runs[0]["tiles"]) for r in runs)}


def start_pools() -> float:
    """Start the local pools' fork server, as ``navtiles serve`` and ``navtiles worker`` do when they
    start, and wait until a pool runs on it; returns the seconds that took (paid once per process)."""
    from workers.executor import LocalExecutor, start_pool_server

    t0 = time.perf_counter()
    start_pool_server()
    with LocalExecutor(2) as ex:
        ex.map(abs, [1, 2])
    return round(time.perf_counter() - t0, 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="1,2", help="millions of points, comma-separated (default 1,2)")
    ap.add_argument("--inmem-max", type=float, default=10.0, help="largest map (M points) also built in memory")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="builds of each kind per map, in turn (medians reported)")
    ap.add_argument("--work", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sizes = [float(v) for v in args.points.split(",") if v.strip()]
    work = Path(args.work or tempfile.mkdtemp(prefix="navtiles-tiled-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    pool_server_s = start_pools()
    try:
        for m in sizes:
            n = int(round(m * 1e6))
            las = work / f"map_{n}.las"
            gen = write_map(las, n)
            both = m <= args.inmem_max
            tiled_runs, inmem_runs = [], []
            for _ in range(max(1, args.repeats) if both else 1):
                tiled_runs.append(run_build(las, work, True, args.processes))
                if both:
                    inmem_runs.append(run_build(las, work, False, args.processes))
            row = {"points": n, **gen, "tiled": merge_runs(tiled_runs)}
            if both:
                row["in_memory"] = merge_runs(inmem_runs)
                ratios = {}
                for stage in STAGES:
                    a, b = row["tiled"]["wall_s"].get(stage), row["in_memory"]["wall_s"].get(stage)
                    if a and b:
                        ratios[stage] = round(b / a, 3)  # throughput ratio: points/s tiled over in memory
                row["throughput_ratio_tiled_over_inmem"] = ratios
            las.unlink()
            rows.append(row)
            if not args.json:
                print(json.dumps(row), flush=True)
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    biggest = max(rows, key=lambda r: r["points"])
    ratios = [v for r in rows for v in r.get("throughput_ratio_tiled_over_inmem", {}).values()]  # every stage
    summary = {
        "bench": "tiled_build", "rows": rows, "repeats": args.repeats, "pool_server_start_s": pool_server_s,
        "goal_peak_gb_50m": 4.0,
        "peak_gb_largest": biggest["tiled"]["peak_total_gb"], "largest_points": biggest["points"],
        "goal_peak_met": biggest["points"] < 50_000_000 or biggest["tiled"]["peak_total_gb"] <= 4.0,
        "min_stage_throughput_ratio": min(ratios) if ratios else None,
        "goal_throughput_met": (min(ratios) >= 0.8) if ratios else None,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
