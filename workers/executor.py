"""One interface for running per-cell and per-tile work in parallel: a local process pool or a Dask cluster.

``Executor.map(fn, items)`` returns ``[fn(item) for item in items]`` in order. ``fn`` must be a
module-level function and items picklable (they travel to other processes). Work is chunked by
the caller (e.g. 32 cells per item), so one item is worth a process hop. Two optional keywords:

- ``shared``: one big input every item needs (a triangle scene, a mesh store); ``fn`` is then
  called as ``fn(shared, item)``. A Dask executor sends it once to every worker
  (``client.scatter(..., broadcast=True)``, keyed by its content hash, so the same input given to
  several maps travels once), not once per task; a local pool pickles it once per map into a
  temporary file that each of its processes reads once (:class:`_FromFile`), not with every item
  (on the square-kilometre district an update's mesh store and known files pickle to 28.5 and
  144 MB: sent with every chunk of cells, that was most of its content stage). The file is removed
  when the map returns; one left by a process that was killed is removed by the next local map.
- ``progress``: ``progress(fraction)`` is called as items finish (fraction of items done, in
  completion order), so a distributed stage reports progress without waiting in waves.
- ``each``: ``each(index, result)`` is called in the caller's thread as each item's result arrives
  (completion order), so the caller can write results while later items still run.

- :class:`LocalExecutor`: a ``concurrent.futures`` process pool; ``processes=1`` runs in this process.
  Its processes fork from a fork server (:func:`pool_context`): a fresh single-threaded process that
  imported the pipeline once, so libraries with their own thread pools are never forked while running
  and a pool starts without importing everything again.
  Its processes ignore SIGINT and SIGTERM: a Ctrl-C or a stop sent to the whole process group reaches
  the parent, which stops its work in order (the pool ends with it), instead of killing the pool
  under a running stage.
- :class:`DaskExecutor`: a ``distributed.Client`` connected to a scheduler address. A worker that dies
  mid-map has its tasks run again elsewhere (Dask reschedules them; results do not depend on where an
  item runs); a scheduler that cannot be reached, or goes away, raises :class:`ClusterUnavailableError`
  (code ``dask_unreachable``).
- :func:`default_executor`: Dask when ``NAVTILES_DASK_SCHEDULER`` is set, else a local pool.

Every task on a Dask worker first calls :func:`tune_allocator` (once per process): a worker started by
a Dask nanny runs with ``MALLOC_TRIM_THRESHOLD_=65536`` (distributed's ``nanny.pre-spawn-environ``),
which also turns glibc's dynamic mmap threshold off, so every array above 128 kB is mapped,
page-faulted in and unmapped again; the navigation stages' many mid-sized numpy arrays then run
about 1.8× slower than in a local pool process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import multiprocessing
import os
import pickle
import signal
import tempfile
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol

from schemas.errors import InputError, NavtilesError

DASK_ENV = "NAVTILES_DASK_SCHEDULER"
#: the environment navtiles recommends for its Dask workers (docker-compose.yml's ``dask-worker``).
#: A worker's own threads take the GIL from the task's thread at every wake-up: the statistical
#: profiler every 10 ms (walking the task's stack), the event loop's tick every 20 ms, the memory
#: monitor every 100 ms. With the profiler off, 2 workers computed 15 % more PVS cells per second
#: here, and 5 % more again with the tick at 500 ms, the memory monitor at 1 s (a memory limit is
#: still enforced, within a second) and the system monitor at 2 s (docs/scaling.md)
DASK_WORKER_ENV = {"DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False",
                   "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "500ms",
                   "DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL": "1s",
                   "DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL": "2s"}
#: seconds a DaskExecutor waits for its scheduler before giving up (``NAVTILES_DASK_TIMEOUT_S``)
DASK_TIMEOUT_ENV = "NAVTILES_DASK_TIMEOUT_S"
DASK_TIMEOUT_S = 10.0

Fraction = Callable[[float], None]
#: ``each(index, result)``: one item's result, as it arrives
Each = Callable[[int, Any], None]


class ClusterUnavailableError(NavtilesError, status=503, code="dask_unreachable"):
    """The Dask scheduler named by ``NAVTILES_DASK_SCHEDULER`` cannot be reached (or went away mid-build)."""


class Executor(Protocol):
    """Anything with an order-preserving ``map``. The executors here also take the ``shared``,
    ``progress`` and ``each`` keywords (module docstring); :func:`map_items` passes them to any executor."""

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]: ...


_UNSET: Any = object()


def map_items(ex: Any, fn: Callable[..., Any], items: Iterable[Any], *, shared: Any = _UNSET,
              progress: Fraction | None = None, each: Each | None = None) -> list[Any]:
    """``ex.map(fn, items, shared=..., progress=..., each=...)`` on any executor: one whose ``map``
    takes only ``(fn, items)`` (a plain mapper) gets ``fn`` bound to ``shared``, and progress and
    ``each`` (in order) after the whole map."""
    items = list(items)
    if getattr(ex, "takes_shared", False):
        kw: dict[str, Any] = {"progress": progress}
        if shared is not _UNSET:
            kw["shared"] = shared
        if each is not None:
            kw["each"] = each
        return ex.map(fn, items, **kw)
    if shared is not _UNSET:
        out = list(ex.map(_Bound(fn, shared), items))
    else:
        out = list(ex.map(fn, items))
    if each is not None:
        for i, value in enumerate(out):
            each(i, value)
    if progress is not None:
        progress(1.0)
    return out


class _Bound:
    """``fn`` with its shared input bound (picklable when both are)."""

    def __init__(self, fn: Callable[..., Any], shared: Any):
        self.fn, self.shared = fn, shared

    def __call__(self, item: Any) -> Any:
        return self.fn(self.shared, item)


#: glibc's mallopt parameters (malloc.h) and the values :func:`tune_allocator` sets: the dynamic mmap
#: threshold's ceiling on 64-bit systems, and twice it for trimming, as glibc's dynamic rule keeps them
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_B = 32 << 20
TRIM_THRESHOLD_B = 2 * MMAP_THRESHOLD_B
_allocator: dict[str, bool] = {}


def tune_allocator(environ: dict[str, str] | None = None) -> bool:
    """In a process whose environment fixes glibc's trim threshold (``MALLOC_TRIM_THRESHOLD_``) but not its
    mmap threshold, set the mmap threshold to 32 MiB and the trim threshold to 64 MiB, the values glibc's
    dynamic rule settles at: allocations up to 32 MiB come from the heap again and freed memory above
    64 MiB still goes back to the system. An explicit ``MALLOC_MMAP_THRESHOLD_`` is respected. Once per
    process; returns whether the thresholds were set (False where nothing is to be done, or without glibc)."""
    if "done" in _allocator:
        return _allocator["done"]
    env = os.environ if environ is None else environ
    done = False
    if "MALLOC_TRIM_THRESHOLD_" in env and "MALLOC_MMAP_THRESHOLD_" not in env:
        name = ctypes.util.find_library("c")
        mallopt = getattr(ctypes.CDLL(name), "mallopt", None) if name else None
        if mallopt is not None:
            done = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_B)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_B))
    _allocator["done"] = done
    return done


def _call_shared(item: Any, fn: Callable[..., Any], shared: Any) -> Any:
    """A Dask task with a shared input: ``fn(shared, item)``, the allocator tuned first."""
    tune_allocator()
    return fn(shared, item)


def _call(item: Any, fn: Callable[..., Any]) -> Any:
    """A Dask task: ``fn(item)``, the allocator tuned first."""
    tune_allocator()
    return fn(item)


#: in a pool process: the shared inputs it read (:class:`_FromFile`), by file, the last few
_SHARED_HERE: OrderedDict[str, Any] = OrderedDict()
_SHARED_KEEP = 2


_SHARED_PREFIX = "navtiles-shared-"


def _remove_orphans() -> None:
    """Remove the shared-input files (``navtiles-shared-{pid}-...``) of processes that are gone."""
    import glob

    for path in glob.glob(os.path.join(tempfile.gettempdir(), f"{_SHARED_PREFIX}*.pkl")):
        pid = os.path.basename(path)[len(_SHARED_PREFIX):].split("-", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass
        except PermissionError:  # alive, another user's
            pass


class _FromFile:
    """``fn(shared, item)`` with ``shared`` read from the file ``path`` once per process (a local map's
    shared input; the file name is unique to that map)."""

    def __init__(self, fn: Callable[..., Any], path: str):
        self.fn, self.path = fn, path

    def __call__(self, item: Any) -> Any:
        shared = _SHARED_HERE.get(self.path, _UNSET)
        if shared is _UNSET:
            with open(self.path, "rb") as f:
                shared = pickle.load(f)
            _SHARED_HERE[self.path] = shared
            while len(_SHARED_HERE) > _SHARED_KEEP:
                _SHARED_HERE.popitem(last=False)
        else:
            _SHARED_HERE.move_to_end(self.path)
        return self.fn(shared, item)


def _ignore_stop_signals() -> None:
    """Pool process initializer: leave SIGINT/SIGTERM to the parent (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _import_all(modules: Sequence[str]) -> int:
    """Pool warm-up task: import ``modules`` (a worker's first task then finds them loaded)."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    return os.getpid()


def warm_up(ex: Any, modules: Sequence[str]) -> None:
    """Start ``ex``'s workers now, each importing ``modules``, without waiting (so that they start while
    the caller does serial work); a no-op for executors that keep no local pool."""
    warm = getattr(ex, "warm", None)
    if warm is not None:
        warm(modules)


#: what every pool process of a build needs, imported once by the fork server (:func:`pool_context`)
POOL_PRELOAD = ("numpy", "workers.pvs", "workers.navmap", "workers.celltiles", "workers.tiled.planes",
                "workers.tiled.build")


def pool_context() -> multiprocessing.context.BaseContext:
    """The start method of the local pools: a fork server, which imports :data:`POOL_PRELOAD` once in
    a fresh single-threaded process and forks every pool process from it, so a pool starts in a fraction
    of a second instead of each process importing the pipeline again. The fork server starts at the first
    pool and lives as long as this process; like spawned processes, its children hold nothing of this
    process's state (threads, open files, the database). Spawn where there is no fork server."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    if not _preload_set:
        ctx.set_forkserver_preload(list(POOL_PRELOAD))
        _preload_set.append(True)
    return ctx


_preload_set: list[bool] = []


def start_pool_server() -> None:
    """Start the local pools' fork server now (:func:`pool_context`), without waiting for its imports:
    a long-running process (``navtiles serve``, ``navtiles worker``) calls this at start, so that its first
    build's pool starts as fast as the later ones. A no-op where the pools are spawned, or when
    ``NAVTILES_DASK_SCHEDULER`` sends the work to a cluster."""
    if os.environ.get(DASK_ENV) or pool_context().get_start_method() != "forkserver":
        return
    from multiprocessing import forkserver

    forkserver.ensure_running()


class LocalExecutor:
    """A process pool of ``processes`` workers (1 = run in this process, no pool).

    The pool is created on first use and kept until :meth:`close` (or the ``with`` block ends),
    so repeated maps reuse warm workers (caches such as a built ray-casting scene survive).
    """

    def __init__(self, processes: int = 2):
        if processes < 1:
            raise InputError(f"processes must be 1 or more, got {processes}", code="invalid_processes")
        self.processes = processes
        self._pool: ProcessPoolExecutor | None = None

    takes_shared = True

    @property
    def parallelism(self) -> int:
        """How many items run at once."""
        return self.processes

    def _ensure_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.processes, mp_context=pool_context(),
                                             initializer=_ignore_stop_signals)
        return self._pool

    def warm(self, modules: Sequence[str]) -> None:
        """Start the pool's processes now, each importing ``modules`` (:func:`warm_up`; not waited for)."""
        if self.processes > 1:
            pool = self._ensure_pool()
            for _ in range(self.processes):
                pool.submit(_import_all, list(modules))

    def map(self, fn: Callable[..., Any], items: Iterable[Any], *, shared: Any = _UNSET,
            progress: Fraction | None = None, each: Each | None = None) -> list[Any]:
        items = list(items)
        if self.processes == 1 or len(items) <= 1:
            here = fn if shared is _UNSET else _Bound(fn, shared)
            out = []
            for i, item in enumerate(items):
                out.append(here(item))
                if each is not None:
                    each(i, out[-1])
                if progress is not None:
                    progress((i + 1) / len(items))
            return out
        pool = self._ensure_pool()
        path = None
        if shared is _UNSET:
            call: Callable[[Any], Any] = fn
        else:  # once into a file, read once by each process
            _remove_orphans()
            fd, path = tempfile.mkstemp(prefix=f"{_SHARED_PREFIX}{os.getpid()}-{uuid.uuid4().hex}-", suffix=".pkl")
            with os.fdopen(fd, "wb") as out_file:
                pickle.dump(shared, out_file, protocol=pickle.HIGHEST_PROTOCOL)
            call = _FromFile(fn, path)
        try:
            if progress is None and each is None:
                return list(pool.map(call, items))
            futures = [pool.submit(call, item) for item in items]
            index = {f: i for i, f in enumerate(futures)}
            try:
                for done, f in enumerate(as_completed(futures), 1):
                    if each is not None:
                        each(index[f], f.result())
                    if progress is not None:
                        progress(done / len(items))
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
            return [f.result() for f in futures]
        finally:
            if path is not None:
                os.unlink(path)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _unreachable(address: str, exc: BaseException) -> ClusterUnavailableError:
    return ClusterUnavailableError(
        f"the Dask scheduler at {address} cannot be reached ({type(exc).__name__}: {exc}): start it "
        f"(`dask scheduler`) and its workers, or unset {DASK_ENV} to build on this machine",
        code="dask_unreachable", details={"scheduler": address})


class DaskExecutor:
    """Maps through a Dask distributed scheduler at ``address`` (``tcp://host:port``) or an existing client.

    timeout_s: how long to wait for the scheduler (default ``$NAVTILES_DASK_TIMEOUT_S`` or 10 s).
    Shared inputs stay scattered on the workers until :meth:`close` (the last ``keep_shared`` of them),
    so a second map over the same scene sends nothing again.
    """

    keep_shared = 4
    takes_shared = True

    def __init__(self, address: str | None = None, *, client: Any = None, timeout_s: float | None = None):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - depends on the installation
            raise InputError(f"{DASK_ENV} is set but dask[distributed] is not installed: install it or unset it",
                             code="dask_missing") from exc
        if client is None and not address:
            raise InputError("a Dask scheduler address is needed (tcp://host:port)", code="invalid_dask_address")
        if timeout_s is None:
            try:
                timeout_s = float(os.environ.get(DASK_TIMEOUT_ENV, "") or DASK_TIMEOUT_S)
            except ValueError:
                raise InputError(f"{DASK_TIMEOUT_ENV} must be a number of seconds", code="invalid_dask_timeout") from None
        self.address = address or str(client.scheduler.address)
        self.timeout_s = timeout_s
        self._own = client is None
        self._shared: OrderedDict[str, Any] = OrderedDict()
        if client is None:
            try:
                client = Client(address, timeout=timeout_s, set_as_default=False,
                                direct_to_workers=_direct_to_workers())
            except (OSError, TimeoutError) as exc:
                raise _unreachable(self.address, exc) from exc
        self.client = client

    @property
    def parallelism(self) -> int:
        """Threads of the cluster's workers now (at least 1)."""
        try:
            return max(1, sum(self.client.nthreads().values()))
        except Exception as exc:  # noqa: BLE001 - any comm failure means the scheduler is gone
            raise _unreachable(self.address, exc) from exc

    def _scatter(self, shared: Any) -> Any:
        from dask.base import tokenize

        key = "navtiles-shared-" + tokenize(shared)
        fut = self._shared.get(key)
        if fut is None:
            [fut] = self.client.scatter([shared], broadcast=True, hash=False, timeout=self.timeout_s * 6)
            self._shared[key] = fut
            while len(self._shared) > self.keep_shared:
                self._shared.popitem(last=False)
        else:
            self._shared.move_to_end(key)
        return fut

    def map(self, fn: Callable[..., Any], items: Iterable[Any], *, shared: Any = _UNSET,
            progress: Fraction | None = None, each: Each | None = None) -> list[Any]:
        from distributed import as_completed as dask_completed

        items = list(items)
        if not items:
            return []
        futures: list[Any] = []
        try:
            if shared is _UNSET:
                futures = self.client.map(_call, items, fn=fn, pure=False)
            else:
                futures = self.client.map(_call_shared, items, fn=fn, shared=self._scatter(shared), pure=False)
            # results come back as tasks finish (batches of those done at once), so their transfer
            # overlaps the tasks still running instead of following the last one
            out: list[Any] = [None] * len(items)
            index = {f.key: i for i, f in enumerate(futures)}
            done = 0
            for batch in dask_completed(futures, loop=self.client.loop).batches():
                for f, value in zip(batch, self.client.gather(batch), strict=True):
                    out[index[f.key]] = value
                    done += 1
                    if each is not None:
                        each(index[f.key], value)
                    if progress is not None:
                        progress(done / len(items))
            return out
        except NavtilesError:
            raise
        except Exception as exc:
            if _lost_scheduler(exc) or self.client.status != "running":
                raise _unreachable(self.address, exc) from exc
            raise
        finally:
            for f in futures:
                f.release()

    def close(self) -> None:
        self._shared.clear()
        if self._own:
            try:
                self.client.close(timeout=self.timeout_s)
            except Exception:  # noqa: BLE001 - closing a client whose scheduler is gone
                pass

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _direct_to_workers() -> bool:
    """Whether a client fetches results from the workers directly: Dask's
    ``distributed.client.direct-to-workers`` when it is set (e.g.
    ``DASK_DISTRIBUTED__CLIENT__DIRECT_TO_WORKERS=False`` where the workers cannot be reached from the
    navtiles worker), else True. Through the scheduler every result crosses the network twice and the
    scheduler's process serialises it on the way (the content stage's GLBs are most of a build's bytes)."""
    import dask

    value = dask.config.get("distributed.client.direct-to-workers", None)
    return True if value is None else bool(value)


def _lost_scheduler(exc: BaseException) -> bool:
    """The exception says the client lost its scheduler (not that a task raised)."""
    from concurrent.futures import CancelledError

    try:
        from distributed.comm.core import CommClosedError
    except ImportError:  # pragma: no cover
        CommClosedError = OSError  # type: ignore[misc,assignment]  # noqa: N806
    return isinstance(exc, CommClosedError | CancelledError)


def guided_sizes(n: int, most: int, workers: int, per_worker: int = 4) -> list[int]:
    """Sizes of the consecutive chunks ``n`` items are cut into for ``workers`` workers (summing to ``n``).

    Full chunks of ``min(most, ceil(n / (per_worker * workers)))`` items (at least ``per_worker``
    tasks per worker, so a lost worker's share is small) while ``2 * workers`` of them remain, then
    guided self-scheduling: each chunk ``ceil(remaining / (2 * workers))`` items, and no fewer than an
    eighth of a full chunk, so a map's last tasks are small and its workers finish together instead of
    one idling while another runs a full chunk (a map is a barrier: the stage's next step needs all of
    it). One worker: full chunks only.
    """
    if n <= 0:
        return []
    full = max(1, min(most, math.ceil(n / max(1, per_worker * workers))))
    least = math.ceil(full / 8)
    sizes: list[int] = []
    left = n
    while left > 0:
        size = full if workers <= 1 or left >= 2 * workers * full else max(least, math.ceil(left / (2 * workers)))
        size = min(size, left)
        sizes.append(size)
        left -= size
    return sizes


def parallelism(ex: Any) -> int:
    """How many items ``ex`` runs at once (1 when it does not say)."""
    return int(getattr(ex, "parallelism", 1) or 1)


def default_executor(processes: int = 2) -> LocalExecutor | DaskExecutor:
    """A :class:`DaskExecutor` on ``$NAVTILES_DASK_SCHEDULER`` when it is set, else a :class:`LocalExecutor`."""
    address = os.environ.get(DASK_ENV, "").strip()
    if address:
        return DaskExecutor(address)
    return LocalExecutor(processes=processes)
