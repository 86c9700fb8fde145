"""The local process pools (started from a fork server that imported the pipeline once) and how work is cut into tasks."""

from __future__ import annotations

import math
import os

import pytest

from tests.pool_probe import process_info
from workers.executor import POOL_PRELOAD, LocalExecutor, guided_sizes, pool_context, start_pool_server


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


@pytest.mark.parametrize("n", [1, 2, 7, 63, 64, 65, 624, 1000, 10_007])
@pytest.mark.parametrize("most", [1, 3, 32, 64])
@pytest.mark.parametrize("workers", [1, 2, 3, 8])
def test_guided_sizes_cut_full_chunks_then_shrinking_ones(n, most, workers):
    sizes = guided_sizes(n, most, workers)
    full = max(1, min(most, math.ceil(n / (4 * workers))))
    least = math.ceil(full / 8)
    assert sum(sizes) == n and min(sizes) >= 1 and max(sizes) <= full
    assert sizes == sorted(sizes, reverse=True)  # full chunks first, then never larger
    if workers == 1:
        assert sizes[:-1] == [full] * (len(sizes) - 1)
        return
    left = n
    for size in sizes:
        # a full chunk while 2 * workers of them remain, then a (2 * workers)-th of what remains
        want = full if left >= 2 * workers * full else max(least, math.ceil(left / (2 * workers)))
        assert size == min(want, left)
        left -= size
    tail = [s for s in sizes if s < full]
    # the end of a map: at most an eighth of a full chunk per task (and 1 item) more than a fair share
    if n >= 2 * workers * full:
        assert sizes[-1] <= max(least, 1) and len(tail) <= 2 * workers * (1 + math.log2(max(full, 2))) + 8 * workers
    assert len(sizes) >= min(n, 4 * workers) or full == most


def test_guided_sizes_of_nothing_are_no_chunks():
    assert guided_sizes(0, 32, 2) == []
