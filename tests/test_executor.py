"""The local process pools: started from a fork server that imported the pipeline once."""

from __future__ import annotations

import os

from tests.pool_probe import process_info
from workers.executor import POOL_PRELOAD, LocalExecutor, pool_context, start_pool_server


def test_local_pools_fork_from_one_server_that_imported_the_pipeline():
    assert pool_context().get_start_method() == "forkserver"
    start_pool_server()
    seen = []
    for _ in range(2):  # two pools, one after the other: both from the same server
        with LocalExecutor(2) as ex:
            seen += ex.map(process_info, range(8))
    pids = {pid for pid, _ppid, _loaded in seen}
    parents = {ppid for _pid, ppid, _loaded in seen}
    assert len(pids) >= 2 and os.getpid() not in pids
    # one parent, not this process: the fork server, a child of this process
    assert len(parents) == 1 and os.getpid() not in parents
    (server,) = parents
    with open(f"/proc/{server}/stat") as f:
        assert int(f.read().rsplit(")", 1)[1].split()[1]) == os.getpid()
    assert all(loaded for _pid, _ppid, loaded in seen), "a pool process imported the pipeline itself"
    assert {"workers.pvs", "workers.tiled.build"} <= set(POOL_PRELOAD)
