"""The navigation build on a real Dask cluster against the local one, and a scaling model from per-task costs.

Starts its own `dask scheduler` and `dask worker` processes (1 thread each, with navtiles' recommended worker
environment ``workers.executor.DASK_WORKER_ENV``: Dask's statistical profiler off) on free loopback ports, and on
the seeded 100 m x 80 m demo city (built once with ``build_map``) measures, each ``--repeats`` times (medians
reported, with the load average at the time):

- the navigation stages' wall time (cells, PVS, LOD, content) locally (``LocalExecutor(processes=2)``) and
  on 2 Dask workers, and that both write identical files;
- PVS throughput (cells/s) on 1 and on 2 Dask workers, and the same PVS chunks in 1 and 2 plain local
  processes (what the hardware gives two processes on this machine, the ceiling for the Dask figure);
- per-task costs: PVS, LOD and content per cell, the scheduler's round trip per empty task, the scatter
  of the triangle scene (bytes, seconds);

then prints the model of a 1 km², 400 M-point district on N = 1..64 workers (docs/scaling.md, "Dask
distributed"). Goal checked: PVS on 2 Dask workers at least 1.8x one worker's throughput (``pvs_speedup_2``).
``--json`` prints one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.executor import DASK_WORKER_ENV  # noqa: E402

#: the navigation parameters of the measured builds (tests/test_dask_cluster.py's: FAST_NAV_PARAMS on 2 m voxels)
NAV = {"cells": {"voxel_m": 2.0, "clearance_m": 2.0, "max_aerial_cell_m": [24.0, 24.0, 24.0],
                 "max_ground_cell_m": [24.0, 24.0, 3.0]},
       "pvs": {"uniform_rays": 128, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
               "coherence_passes": 1, "sample_edge_m": 8.0}}
GOAL_SPEEDUP = 1.8
#: assumed, not measured here: client-side seconds per tile to merge its border planes into the map's and
#: append it to the tile index (the per-tile planes stage is measured; its merge is a small serial step)
MERGE_PER_TILE_S = 0.05


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _load() -> float:
    return round(os.getloadavg()[0], 2)


class Cluster:
    """A scheduler and workers (``--nworkers 1 --nthreads 1`` each), every one in its own process group."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        self.env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", **DASK_WORKER_ENV}
        self.log = open(tmp / "dask.log", "ab")  # noqa: SIM115 - closed in stop()
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self._spawn([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                     "--port", self.address.rsplit(":", 1)[1], "--no-dashboard"])

    def _spawn(self, cmd: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(cmd, env=self.env, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def add_worker(self) -> None:
        i = len(self.workers)
        self.workers.append(self._spawn([sys.executable, "-m", "distributed.cli.dask_worker", self.address,
                                         "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--name", f"w{i}",
                                         "--local-directory", str(self.tmp / f"w{i}")]))
        self.wait(len(self.workers))

    def drop_worker(self) -> None:
        p = self.workers.pop()
        os.killpg(p.pid, signal.SIGTERM)
        p.wait(30)
        self.wait(len(self.workers))

    def wait(self, n: int, timeout: float = 120) -> None:
        from distributed import Client

        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            try:
                with Client(self.address, timeout=10, set_as_default=False) as c:
                    if len(c.scheduler_info()["workers"]) == n:
                        return
            except OSError:
                pass
            time.sleep(0.5)
        raise RuntimeError(f"the cluster did not reach {n} workers")

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        self.log.close()


def _digest(map_dir: Path) -> str:
    h = hashlib.sha256()
    for sub in ("nav", "navtiles", "tiles"):
        for path in sorted((map_dir / sub).rglob("*")):
            rel = str(path.relative_to(map_dir))
            if path.is_symlink():
                h.update(f"{rel}->{os.readlink(path)}".encode())
            elif path.is_file():
                data = path.read_bytes()
                if rel == "nav/cells.json":
                    doc = json.loads(data)
                    doc["stats"] = {k: v for k, v in doc["stats"].items() if not k.endswith("_s")}
                    data = json.dumps(doc, sort_keys=True).encode()
                h.update(rel.encode() + hashlib.sha256(data).digest())
    return h.hexdigest()


def build_base(tmp: Path) -> tuple[Path, dict]:
    from workers.democity import CityParams, generate_city
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.pipeline import BuildParams, build_map, save_cloud

    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    path = tmp / "city.npy"
    write_point_cloud(path, city.xyz, city.rgb)
    base = tmp / "base"
    t0 = time.perf_counter()
    save_cloud(prepare_cloud(read_point_cloud(path), None), base)
    ingest_s = time.perf_counter() - t0
    res = build_map(base, params=BuildParams(sigma_m=city.truth["sigma_m"]))
    return base, {"points": res.points, "ingest_s": round(ingest_s, 3), **{f"{k}_s": v for k, v in res.timings.items()}}


def nav_build(base: Path, out: Path) -> tuple[float, dict, str, float]:
    from workers.navmap import NavParams
    from workers.pipeline import BuildParams, build_nav_stage

    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(base, out, symlinks=True)
    t0 = time.perf_counter()
    report = build_nav_stage(out, params=BuildParams(nav_params=NavParams.from_json(NAV), processes=2))
    wall = time.perf_counter() - t0
    digest = _digest(out)
    # what the client alone does in the content stage: write every file and link (timed as a copy of them)
    t0 = time.perf_counter()
    shutil.copytree(out / "navtiles", out / "navtiles.copy", symlinks=True)
    write_s = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    return wall, report, digest, write_s


def pvs_inputs(base: Path):
    import workers.navcells as navcells
    from workers.navmap import NavParams
    from workers.pipeline import load_cloud, load_meshes, triangles_of

    xyz, _rgb, _meta = load_cloud(base)
    tri, _feature = triangles_of(load_meshes(base)["fine"])
    params = NavParams.from_json(NAV)
    cells = navcells.decompose(tri, np.asarray(xyz), params.cells)
    return cells, tri, params.pvs


def pvs_rate(ex, cells, tri, params) -> float:
    """Cells per second of the PVS stage (all passes and dilation) through ``ex``."""
    from workers.pvs import compute_pvs_result

    t0 = time.perf_counter()
    compute_pvs_result(cells, tri, params, ex)
    return len(cells) / (time.perf_counter() - t0)


def _noop(x: int) -> int:
    return x


def task_overhead(address: str, n: int = 2000) -> float:
    """Seconds per empty task through the scheduler (submit, run, gather), amortised over ``n`` tasks."""
    from workers.executor import DaskExecutor

    with DaskExecutor(address) as ex:
        ex.map(_noop, range(50))
        t0 = time.perf_counter()
        ex.map(_noop, range(n))
        return (time.perf_counter() - t0) / n


def scatter_cost(address: str, tri: np.ndarray) -> dict:
    """Seconds to broadcast the triangle scene to every worker (fresh bytes each time)."""
    from workers.executor import DaskExecutor

    with DaskExecutor(address) as ex:
        data = np.array(tri, np.float32) + np.float32(0.0)
        t0 = time.perf_counter()
        ex.client.scatter([data], broadcast=True, hash=False)
        s = time.perf_counter() - t0
        return {"bytes": int(data.nbytes), "s": round(s, 4), "workers": len(ex.client.scheduler_info()["workers"])}


# ----------------------------------------------------------------------------------------------
# the scaling model


def model(costs: dict, workers: list[int]) -> dict:
    """Wall time of a 1 km², 400 M-point district on N workers, per stage, from the measured costs.

    Scale-up from the demo city (area 8000 m², ``costs['cells']`` cells, ``costs['triangles']``
    triangles, ``costs['points']`` points) to the district by area (``k`` = 125x): cells and triangles
    grow with the area, points with the area at the district's 400 points/m². Per stage:

    - serial, in the client: reading and spilling the points (``ingest_s`` per point), merging planes
      across tile borders and writing the tile index (``merge_per_tile_s`` per tile), writing the cell
      and delta files (``content_write_per_cell_s``), submitting every task (``task_s`` each: the
      scheduler's task rate);
    - parallel: planes + meshes per tile (per point), PVS per cell (its cost grows with the scene's
      sampling units: every cell aims rays at every unit it has not yet found, so per-cell cost scales
      with the triangle count: ``k`` times the demo's), LOD and content per cell;
    - transfer: the scene broadcast to every worker (``scatter`` bytes per second, the scene ``k`` times
      the demo's bytes, N copies).
    """
    k = 1e6 / costs["area_m2"]
    points = 400e6
    cells = costs["cells"] * k
    tri_scale = k
    tile_points = 2e6  # the tiled build's tile: ~70 m x 70 m at 400 points/m²
    tiles = points / tile_points
    chunk = 32
    rows = []
    for n in workers:
        serial = {
            "ingest": points * costs["ingest_per_point_s"],
            "merge_index": tiles * costs["merge_per_tile_s"],
            "content_write": cells * costs["content_write_per_cell_s"],
            "tasks": (tiles + 3 * cells / chunk) * costs["task_s"],
        }
        parallel = {
            "planes_meshes": points * costs["planes_meshes_per_point_s"] / n,
            "pvs": cells * costs["pvs_per_cell_s"] * tri_scale / n,
            "lod": cells * costs["lod_per_cell_s"] / n,
            "content": cells * costs["content_per_cell_s"] / n,
        }
        transfer = n * costs["scene_bytes"] * tri_scale / costs["scatter_bytes_per_s"]
        total = sum(serial.values()) + sum(parallel.values()) + transfer
        rows.append({"workers": n, "total_h": round(total / 3600, 2),
                     **{f"{k2}_h": round(v / 3600, 3) for k2, v in {**parallel, **serial}.items()},
                     "scatter_h": round(transfer / 3600, 4)})
    parallel_1 = sum(rows[0][f"{s}_h"] for s in ("planes_meshes", "pvs", "lod", "content"))
    serial_total = rows[0]["total_h"] - parallel_1
    for r in rows:
        r["speedup"] = round(rows[0]["total_h"] / r["total_h"], 1)
    # Amdahl: past parallel/serial workers the serial part (and the N-fold scatter) is most of the time
    return {"district": {"area_m2": 1e6, "points": points, "cells": round(cells), "tiles": round(tiles),
                         "triangles": round(costs["triangles"] * k)},
            "rows": rows, "serial_h": round(serial_total, 3), "parallel_h_on_1": round(parallel_1, 2),
            "half_efficiency_workers": round(parallel_1 / max(serial_total, 1e-9))}


def _fmt_table(m: dict) -> str:
    cols = ["workers", "planes_meshes_h", "pvs_h", "lod_h", "content_h", "ingest_h", "merge_index_h",
            "content_write_h", "tasks_h", "scatter_h", "total_h", "speedup"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in m["rows"]:
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each build (medians reported); more on a busy machine")
    ap.add_argument("--coherence-passes", type=int, default=NAV["pvs"]["coherence_passes"],
                    help="the PVS's coherence passes (0, the product default: each PVS task also dilates its "
                         "cells and computes their LOD)")
    args = ap.parse_args()
    NAV["pvs"]["coherence_passes"] = args.coherence_passes

    from workers.executor import DaskExecutor, LocalExecutor

    out: dict = {"load_start": _load(), "cpus": os.cpu_count(), "repeats": args.repeats, "nav_params": NAV}
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        base, build = build_base(tmp)
        out["map_build"] = build
        cells, tri, pparams = pvs_inputs(base)
        cluster = Cluster(tmp)
        try:
            cluster.add_worker()
            cluster.add_worker()
            local, dask, loads, writes = [], [], [], []
            digests = set()
            for _ in range(args.repeats):
                os.environ.pop("NAVTILES_DASK_SCHEDULER", None)
                w, rep_local, d, ws = nav_build(base, tmp / "local")
                local.append((w, rep_local))
                writes.append(ws)
                digests.add(d)
                os.environ["NAVTILES_DASK_SCHEDULER"] = cluster.address
                try:
                    w, rep_dask, d, _ws = nav_build(base, tmp / "dask")
                finally:
                    os.environ.pop("NAVTILES_DASK_SCHEDULER", None)
                dask.append((w, rep_dask))
                digests.add(d)
                loads.append(_load())

            def med(runs, key=None):
                return round(statistics.median(w if key is None else r["timings_s"][key] for w, r in runs), 3)

            out["nav"] = {"cells": local[0][1]["cells"], "triangles": local[0][1]["triangles"],
                          "identical": len(digests) == 1,
                          "local_wall_s": med(local), "dask_wall_s": med(dask),
                          "local_s": {s: med(local, s) for s in ("cells", "pvs", "lod", "content")},
                          "dask_s": {s: med(dask, s) for s in ("cells", "pvs", "lod", "content")},
                          "local_runs_s": [round(w, 2) for w, _ in local], "dask_runs_s": [round(w, 2) for w, _ in dask],
                          "load": loads}
            out["nav"]["dask_over_local"] = round(out["nav"]["local_wall_s"] / out["nav"]["dask_wall_s"], 3)

            # PVS throughput on 2 Dask workers and on 1, and the same work in 2 and in 1 plain
            # processes, run after one another in each repeat (a machine whose speed drifts moves both)
            r2, r1, p2, p1 = [], [], [], []
            for rep in range(args.repeats):
                with DaskExecutor(cluster.address) as ex:
                    pvs_rate(ex, cells[:64], tri, pparams)  # warm: imports, numba, the scene
                    r2.append(pvs_rate(ex, cells, tri, pparams))
                if rep == 0:
                    out["scatter"] = scatter_cost(cluster.address, tri)
                    out["task_s"] = round(task_overhead(cluster.address), 6)
                cluster.drop_worker()
                with DaskExecutor(cluster.address) as ex:
                    pvs_rate(ex, cells[:64], tri, pparams)
                    r1.append(pvs_rate(ex, cells, tri, pparams))
                cluster.add_worker()
                with LocalExecutor(2) as ex:
                    pvs_rate(ex, cells[:64], tri, pparams)
                    p2.append(pvs_rate(ex, cells, tri, pparams))
                ex1 = LocalExecutor(1)
                pvs_rate(ex1, cells[:64], tri, pparams)
                p1.append(pvs_rate(ex1, cells, tri, pparams))
        finally:
            cluster.stop()
        m = statistics.median
        out["pvs_cells_per_s"] = {"dask_1": round(m(r1), 2), "dask_2": round(m(r2), 2),
                                  "local_1": round(m(p1), 2), "local_2": round(m(p2), 2),
                                  "runs": {"dask_1": [round(x, 2) for x in r1], "dask_2": [round(x, 2) for x in r2],
                                           "local_1": [round(x, 2) for x in p1], "local_2": [round(x, 2) for x in p2]}}
        out["pvs_speedup_2"] = round(m(r2) / m(r1), 3)
        out["hardware_speedup_2"] = round(m(p2) / m(p1), 3)
        out["goal_pvs_speedup_2"] = GOAL_SPEEDUP
        out["goal_met"] = out["pvs_speedup_2"] >= GOAL_SPEEDUP

        # per-task costs for the model (CPU seconds of one worker: 1-worker figures)
        nav = out["nav"]
        n_cells = nav["cells"]
        mb = out["map_build"]
        costs = {
            "area_m2": 100.0 * 80.0, "cells": n_cells, "triangles": nav["triangles"], "points": mb["points"],
            "pvs_per_cell_s": 1.0 / m(r1),
            "lod_per_cell_s": 2 * nav["dask_s"]["lod"] / n_cells,
            "content_per_cell_s": 2 * nav["dask_s"]["content"] / n_cells,
            "content_write_per_cell_s": m(writes) / n_cells,
            "planes_meshes_per_point_s": (mb.get("planes_s", 0) + mb.get("meshes_s", 0) + mb.get("tiles_s", 0)) / mb["points"],
            "ingest_per_point_s": mb["ingest_s"] / mb["points"],
            "merge_per_tile_s": MERGE_PER_TILE_S,
            "task_s": out["task_s"],
            "scene_bytes": out["scatter"]["bytes"],
            "scatter_bytes_per_s": max(out["scatter"]["bytes"] * out["scatter"]["workers"] / max(out["scatter"]["s"], 1e-4),
                                       1.0),
        }
        out["costs"] = {k: (round(v, 9) if isinstance(v, float) else v) for k, v in costs.items()}
        out["assumed"] = {"merge_per_tile_s": MERGE_PER_TILE_S, "tile_points": 2e6, "district_points_per_m2": 400}
        out["model"] = model(costs, [1, 2, 4, 8, 16, 32, 64])
    out["load_end"] = _load()
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps({k: v for k, v in out.items() if k != "model"}, indent=1))
        print(_fmt_table(out["model"]))


if __name__ == "__main__":
    main()
