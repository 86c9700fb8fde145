"""sqlite in WAL mode with versioned migrations (``server/migrations/NNNN_name.sql``, tracked by ``user_version``)."""

from __future__ import annotations

import mmap
import re
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

_MIGRATION = re.compile(r"^(\d{4})_[a-z0-9_]+\.sql$")


def utcnow() -> str:
    """Now as RFC 3339 with millisecond precision and a ``Z``."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def migrations() -> list[tuple[int, str, str]]:
    """(version, name, sql) of every migration shipped with the package, in order."""
    found = []
    for entry in resources.files("server.migrations").iterdir():
        m = _MIGRATION.match(entry.name)
        if m:
            found.append((int(m.group(1)), entry.name, entry.read_text(encoding="utf-8")))
    found.sort()
    versions = [v for v, _, _ in found]
    if versions != list(range(1, len(found) + 1)):
        raise RuntimeError(f"migrations must be numbered 1..n without gaps, found {versions}")
    return found


class Database:
    """Opens short-lived connections to one sqlite file; safe to share between threads."""

    def __init__(self, path: Path):
        self.path = path

    def _open(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None, check_same_thread=False)
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA foreign_keys = ON")
        conn.execute("PRAGMA busy_timeout = 30000")
        conn.execute("PRAGMA synchronous = NORMAL")
        return conn

    def open(self) -> sqlite3.Connection:
        """A new connection with the project's settings; the caller closes it (see :meth:`connect`)."""
        return self._open()

    def migrate(self) -> int:
        """Bring the schema to the newest version; returns it. Each migration runs in one transaction."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        conn = self._open()
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            current = conn.execute("PRAGMA user_version").fetchone()[0]
            known = migrations()
            if current > len(known):
                raise RuntimeError(
                    f"database {self.path} is at schema version {current}, newer than this navtiles "
                    f"({len(known)}); upgrade navtiles"
                )
            for version, _name, sql in known[current:]:
                conn.execute("BEGIN IMMEDIATE")
                try:
                    for statement in _split_sql(sql):
                        conn.execute(statement)
                    conn.execute(f"PRAGMA user_version = {version}")
                    conn.execute("COMMIT")
                except BaseException:
                    conn.execute("ROLLBACK")
                    raise
            return conn.execute("PRAGMA user_version").fetchone()[0]
        finally:
            conn.close()

    @contextmanager
    def connect(self) -> Iterator[sqlite3.Connection]:
        conn = self._open()
        try:
            yield conn
        finally:
            conn.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """A write transaction (BEGIN IMMEDIATE): committed on success, rolled back on any exception."""
        with self.connect() as conn:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")


def _split_sql(sql: str) -> list[str]:
    """Statements of a migration file (no semicolons inside literals in our migrations)."""
    body = "\n".join(line for line in sql.splitlines() if not line.strip().startswith("--"))
    return [s.strip() for s in body.split(";") if s.strip()]


#: the WAL-index header (https://sqlite.org/walformat.html, "The WAL-Index Header"): 48 bytes at the
#: start of the -shm file, rewritten by every commit (frame count, checksums) and every WAL reset (salts)
_WAL_INDEX_HEADER = 48


class ChangeWatch:
    """Whether any connection, in any process, committed to the database since the last look.

    :meth:`token` differs after every commit. In WAL mode it is the WAL-index header that every
    connection maps from the ``-shm`` file: a commit rewrites it before it becomes visible, so
    reading it is a memory compare (about 0.2 µs) instead of a ``PRAGMA data_version`` statement
    (about 4 µs). Without WAL (or without the file) it is ``PRAGMA data_version`` on ``conn``, which
    must stay open as long as the watch (it also keeps the -shm file in place).
    """

    def __init__(self, conn: sqlite3.Connection, path: Path):
        self._conn = conn
        self._map: mmap.mmap | None = None
        conn.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()  # a read: the -shm file exists
        mode = conn.execute("PRAGMA journal_mode").fetchone()[0]
        shm = Path(f"{path}-shm")
        if mode.lower() == "wal" and shm.is_file():
            with open(shm, "rb") as f:
                if f.seek(0, 2) >= _WAL_INDEX_HEADER:
                    self._map = mmap.mmap(f.fileno(), _WAL_INDEX_HEADER, access=mmap.ACCESS_READ)

    @property
    def shared_memory(self) -> bool:
        return self._map is not None

    def token(self) -> bytes | int:
        if self._map is not None:
            return self._map[:_WAL_INDEX_HEADER]
        return self._conn.execute("PRAGMA data_version").fetchone()[0]
