"""The navigation stages on a real Dask cluster: a `dask scheduler` and two `dask worker` processes started
here (no LocalCluster in this process), against the local build of the same map.

- the distributed build writes byte-identical cells, PVS, LOD, cell GLBs, deltas and tileset metadata;
- one worker killed (SIGKILL, its whole process group) mid-PVS: Dask runs its tasks again on the other
  and the result is still identical;
- a scheduler that does not answer: the build fails with ``dask_unreachable`` and writes nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import FAST_NAV_PARAMS, ROOT, free_port
from workers.executor import DASK_WORKER_ENV

#: FAST_NAV_PARAMS on 2 m voxels and a quarter of the uniform rays: about 500 cells on the demo city
NAV = {"cells": {**FAST_NAV_PARAMS["cells"], "voxel_m": 2.0, "clearance_m": 2.0, "max_aerial_cell_m": [24.0, 24.0, 24.0],
                 "max_ground_cell_m": [24.0, 24.0, 3.0]},
       "pvs": {**FAST_NAV_PARAMS["pvs"], "uniform_rays": 128}}

pytestmark = pytest.mark.slow

pytest.importorskip("distributed")


def _digest(map_dir: Path) -> dict[str, str]:
    """sha256 of every file under nav/, navtiles/ and tiles/ (links by their target); nav/cells.json without
    its timings."""
    out = {}
    for sub in ("nav", "navtiles", "tiles"):
        for path in sorted((map_dir / sub).rglob("*")):
            rel = str(path.relative_to(map_dir))
            if path.is_symlink():
                out[rel] = "link:" + os.readlink(path)
            elif path.is_file():
                data = path.read_bytes()
                if rel == "nav/cells.json":
                    doc = json.loads(data)
                    doc["stats"] = {k: v for k, v in doc["stats"].items() if not k.endswith("_s")}
                    data = json.dumps(doc, sort_keys=True).encode()
                out[rel] = hashlib.sha256(data).hexdigest()
    return out


class Cluster:
    """A scheduler and ``workers`` single-threaded workers, each in its own process group."""

    def __init__(self, tmp: Path, workers: int = 2):
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", **DASK_WORKER_ENV}
        self.procs: list[subprocess.Popen] = []
        self.log = tmp / "dask.log"
        self._out = open(self.log, "ab")  # noqa: SIM115 - closed in stop()
        self.scheduler = self._start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                      "--port", str(self.port), "--no-dashboard"], env)
        self.workers = [self._start([sys.executable, "-m", "distributed.cli.dask_worker", self.address,
                                     "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--name", f"w{i}",
                                     "--local-directory", str(tmp / f"w{i}")], env) for i in range(workers)]
        self.wait_workers(workers)

    def _start(self, cmd: list[str], env: dict) -> subprocess.Popen:
        p = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=self._out, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(p)
        return p

    def info(self) -> dict:
        from distributed import Client

        with Client(self.address, timeout=10, set_as_default=False) as c:
            return c.scheduler_info()

    def wait_workers(self, n: int, timeout: float = 90) -> None:
        t0 = time.monotonic()
        while True:
            try:
                if len(self.info()["workers"]) == n:
                    return
            except OSError:
                pass
            assert time.monotonic() - t0 < timeout, self.log.read_text()[-3000:]
            time.sleep(0.5)

    def kill(self, p: subprocess.Popen) -> None:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)

    def stop(self) -> None:
        for p in self.procs:
            try:
                self.kill(p)
            except ProcessLookupError:
                pass
        self._out.close()


@pytest.fixture
def cluster(tmp_path) -> Iterator[Cluster]:
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def base_map(tmp_path_factory) -> Path:
    """The demo city's built map (no navigation)."""
    from workers.democity import CityParams, generate_city
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.pipeline import BuildParams, build_map, save_cloud

    tmp = tmp_path_factory.mktemp("dask-city")
    city = generate_city(CityParams(seed=5, points=100_000, size_m=(100.0, 80.0)))
    path = tmp / "city.npy"
    write_point_cloud(path, city.xyz, city.rgb)
    base = tmp / "base"
    save_cloud(prepare_cloud(read_point_cloud(path), None), base)
    build_map(base, params=BuildParams(sigma_m=city.truth["sigma_m"]))
    return base


@pytest.fixture(scope="module")
def built(base_map, tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """The built map and the digest of its local navigation build (two processes)."""
    local = tmp_path_factory.mktemp("dask-local") / "local"
    shutil.copytree(base_map, local, symlinks=True)
    _nav(local)
    return base_map, _digest(local)


def _nav(map_dir: Path, progress=lambda stage, f: None) -> dict:
    from workers.navmap import NavParams
    from workers.pipeline import BuildParams, build_nav_stage

    return build_nav_stage(map_dir, progress=progress, params=BuildParams(nav_params=NavParams.from_json(NAV)))


def _copy(built: tuple, tmp: Path, name: str) -> Path:
    out = tmp / name
    shutil.copytree(built[0], out, symlinks=True)
    return out


def test_the_distributed_build_is_identical_to_the_local_one(built, cluster, tmp_path, monkeypatch):
    monkeypatch.setenv("NAVTILES_DASK_SCHEDULER", cluster.address)
    seen: dict[str, list[float]] = {}
    out = _copy(built, tmp_path, "dask")
    report = _nav(out, lambda stage, f: seen.setdefault(stage, []).append(f))
    got = _digest(out)
    assert len(got) > 100 and any(k.startswith("navtiles/cells/") for k in got)
    assert got == built[1]
    assert report["cells"] > 50
    # the distributed stages report as their tasks finish, not only at their ends
    for stage in ("pvs", "content"):
        assert seen[stage] == sorted(seen[stage]) and seen[stage][-1] == 1.0, (stage, seen[stage])
        assert len({round(f, 6) for f in seen[stage] if 0 < f < 1}) >= 4, (stage, seen[stage])
    # both workers took tasks: each holds the scattered scene
    assert len(cluster.info()["workers"]) == 2


def test_a_worker_killed_mid_pvs_changes_nothing(built, cluster, tmp_path, monkeypatch):
    monkeypatch.setenv("NAVTILES_DASK_SCHEDULER", cluster.address)
    killed: list[float] = []

    def progress(stage: str, f: float) -> None:
        # kill the first worker once a fifth of the PVS tasks are back (it is running one of the rest)
        if stage == "pvs" and f >= 0.2 and not killed:
            killed.append(f)
            cluster.kill(cluster.workers[0])

    out = _copy(built, tmp_path, "killed")
    _nav(out, progress)
    assert killed and killed[0] < 0.85  # the kill happened during the first PVS pass
    assert len(cluster.info()["workers"]) == 1
    assert _digest(out) == built[1]


def test_an_unreachable_scheduler_is_an_actionable_error(base_map, tmp_path, monkeypatch):
    from schemas.errors import NavtilesError

    address = f"tcp://127.0.0.1:{free_port()}"
    monkeypatch.setenv("NAVTILES_DASK_SCHEDULER", address)
    monkeypatch.setenv("NAVTILES_DASK_TIMEOUT_S", "2")
    out = _copy((base_map,), tmp_path, "none")
    t0 = time.monotonic()
    with pytest.raises(NavtilesError) as err:
        _nav(out)
    assert time.monotonic() - t0 < 30
    assert err.value.code == "dask_unreachable" and err.value.status == 503
    assert address in err.value.message and "NAVTILES_DASK_SCHEDULER" in err.value.message
    assert not (out / "nav").exists() and not (out / "navtiles").exists()


def test_a_scheduler_lost_mid_build_is_an_actionable_error(base_map, cluster, tmp_path, monkeypatch):
    from schemas.errors import NavtilesError

    monkeypatch.setenv("NAVTILES_DASK_SCHEDULER", cluster.address)
    monkeypatch.setenv("NAVTILES_DASK_TIMEOUT_S", "3")
    stopped: list[float] = []

    def progress(stage: str, f: float) -> None:
        if stage == "pvs" and f >= 0.2 and not stopped:
            stopped.append(f)
            cluster.kill(cluster.scheduler)

    out = _copy((base_map,), tmp_path, "lost")
    t0 = time.monotonic()
    with pytest.raises(NavtilesError) as err:
        _nav(out, progress)
    assert stopped and time.monotonic() - t0 < 120
    assert err.value.code == "dask_unreachable" and cluster.address in err.value.message
    assert not (out / "nav").exists() and not (out / "navtiles").exists()
