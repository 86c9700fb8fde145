"""Scratch space of one server process, and what a killed process left behind.

Every process writes uploads, staging directories and partial files in its own directory under
``data_dir/tmp``, which holds an exclusive ``flock`` on its ``.lock`` for as long as the process lives.
An output that is renamed into place before its database row commits (a map directory, a clip) is
noted in that directory as ``pending-*`` first and the note removed after the commit. On start-up,
:func:`sweep` removes the scratch directories whose lock nobody holds (their process died: SIGKILL,
power loss) and every pending output of theirs that no row names, so a crash in the middle of an
upload leaves nothing half-written and nothing orphaned. Live processes (other uvicorn workers, a
second server on the same data directory) keep their locks and are not touched.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from server.settings import Settings

log = logging.getLogger("navtiles")

#: top-level entries of data_dir/tmp older than this (written by no process directory) are removed
STRAY_AGE_S = 3600.0

_LOCK = threading.Lock()
_MINE: dict[Path, tuple[Path, int]] = {}  # tmp_dir -> (this process's directory, its lock's fd)


def scratch_dir(settings: Settings) -> Path:
    """This process's scratch directory under ``settings.tmp_dir`` (created and locked on first use)."""
    root = settings.tmp_dir.resolve()
    with _LOCK:
        mine = _MINE.get(root)
        if mine is not None and mine[0].is_dir():
            return mine[0]
        root.mkdir(parents=True, exist_ok=True)
        name = f"p{os.getpid()}-{uuid.uuid4().hex[:8]}"
        # locked under a name the sweep ignores, then renamed: no other process ever sees it unlocked
        making = root / f".{name}"
        making.mkdir()
        fd = os.open(making / ".lock", os.O_CREAT | os.O_RDWR, 0o600)
        fcntl.flock(fd, fcntl.LOCK_EX)
        path = root / name
        making.rename(path)
        _MINE[root] = (path, fd)
        return path


@contextmanager
def pending(settings: Settings, output: Path) -> Iterator[None]:
    """Note ``output`` as pending while it is moved into place and its row committed (see :func:`sweep`)."""
    note = scratch_dir(settings) / f"pending-{uuid.uuid4().hex}"
    note.write_text(str(output.resolve()), encoding="utf-8")
    try:
        yield
    finally:
        note.unlink(missing_ok=True)


def _owner_dead(directory: Path) -> bool:
    lock = directory / ".lock"
    try:
        fd = os.open(lock, os.O_RDWR)
    except FileNotFoundError:
        return True  # every scratch directory is locked before it gets its name
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    finally:
        os.close(fd)  # closing drops the lock taken here
    return True


def _named_by_a_row(conn: sqlite3.Connection, settings: Settings, output: Path) -> bool:
    maps, clips = settings.maps_dir.resolve(), (settings.data_dir / "clips").resolve()
    if output.parent == maps:
        return conn.execute("SELECT 1 FROM maps WHERE id = ?", (output.name,)).fetchone() is not None
    if output.parent.name == "updates" and output.parent.parent.parent == maps:  # an update's staged scan
        return conn.execute("SELECT 1 FROM map_updates WHERE job_id = ?", (output.name,)).fetchone() is not None
    if output.parent == clips:
        return conn.execute("SELECT 1 FROM clips WHERE id = ?", (output.name.split(".")[0],)).fetchone() is not None
    return True  # not an output this module knows: leave it


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def sweep(settings: Settings, conn: sqlite3.Connection) -> dict[str, int]:
    """Remove what dead processes left in ``settings.tmp_dir`` and their outputs that no row names.

    Returns counts: ``{"scratch": directories removed, "orphans": outputs removed, "stray": old files}``.
    """
    counts = {"scratch": 0, "orphans": 0, "stray": 0}
    root = settings.tmp_dir
    if not root.is_dir():
        return counts
    with _LOCK:
        mine = {p for p, _fd in _MINE.values()}
    data = settings.data_dir.resolve()
    for entry in sorted(root.iterdir()):
        if entry.resolve() in mine:
            continue
        if entry.name.startswith(".p") and time.time() - entry.lstat().st_mtime <= STRAY_AGE_S:
            continue  # a scratch directory being made (a dead process's stays until it is stray)
        if entry.is_dir() and entry.name.startswith("p") and "-" in entry.name:
            if not _owner_dead(entry):
                continue
            for note in entry.glob("pending-*"):
                output = Path(note.read_text(encoding="utf-8").strip())
                if data in output.parents and output.exists() and not _named_by_a_row(conn, settings, output):
                    _remove(output)
                    counts["orphans"] += 1
            shutil.rmtree(entry, ignore_errors=True)
            counts["scratch"] += 1
        elif time.time() - entry.lstat().st_mtime > STRAY_AGE_S:
            _remove(entry)
            counts["stray"] += 1
    if any(counts.values()):
        log.warning("removed what an earlier process left behind when it stopped: %s", counts)
    return counts


__all__ = ["STRAY_AGE_S", "pending", "scratch_dir", "sweep"]
