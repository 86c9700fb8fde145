"""A pool task that imports nothing of navtiles: what a local pool process holds when its first task runs."""

import os
import sys


def process_info(_item: int) -> tuple[int, int, bool]:
    """(pid, parent pid, whether the pipeline's pool modules were imported before this task)."""
    return os.getpid(), os.getppid(), all(m in sys.modules for m in ("workers.pvs", "workers.tiled.build"))
