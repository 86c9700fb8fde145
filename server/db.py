"""The metadata database: sqlite in WAL mode (the embedded default) or PostgreSQL, with versioned
migrations (``server/migrations/NNNN_name.sql``).

:func:`open_database` picks the engine from ``NAVTILES_DATABASE_URL``: ``sqlite:///path`` (default: the
file under the data directory) or ``postgresql://user@host:port/db``. Both hand out connections with
the sqlite3 API the code uses (``execute`` with ``?`` parameters, rows by index and by name,
``executemany``, ``in_transaction``); on PostgreSQL :class:`PgConnection` translates the few dialect
differences mechanically (:func:`pg_sql`, :func:`pg_ddl`). sqlite tracks the schema in
``user_version``, PostgreSQL in a ``schema_version`` table.
"""

from __future__ import annotations

import mmap
import os
import re
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import cast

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

    dialect = "sqlite"
    #: what a busy or unreachable database raises (a worker retries it at its next beat)
    busy_errors: tuple[type[BaseException], ...] = (sqlite3.OperationalError,)

    def __init__(self, path: Path):
        self.path = path

    @property
    def key(self) -> str:
        """This database in the process's registries (writer pool, event hubs): the resolved path."""
        return str(Path(self.path).resolve())

    def watch(self, conn: sqlite3.Connection) -> ChangeWatch:
        """A :class:`ChangeWatch` of this database; ``conn`` stays open as long as the watch."""
        return ChangeWatch(conn, self.path)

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


#: what :class:`ChangeWatch` opened of the -shm files in this process: never closed. sqlite locks the
#: -shm file with POSIX advisory locks, which belong to the process and are all released when the
#: process closes *any* descriptor of that file (https://sqlite.org/howtocorrupt.html, section 2.2).
#: Closing ours (or the descriptor an mmap keeps) would drop the shared lock of this process's sqlite
#: connections: another process's next connection could then take the file for the first one and
#: truncate it, and reading the mapped header would kill this process with SIGBUS.
_SHM_KEPT: list[object] = []
_SHM_MAPS: dict[tuple[str, int], mmap.mmap | None] = {}


def _shm_header(shm: Path) -> mmap.mmap | None:
    """The WAL-index header of ``shm`` mapped read-only (None if the file is shorter), from a
    descriptor this process keeps open; one map per file."""
    key = (str(shm.resolve()), os.stat(shm).st_ino)
    if key in _SHM_MAPS:
        return _SHM_MAPS[key]
    f = open(shm, "rb")  # noqa: SIM115 - kept open for the life of the process (above)
    _SHM_KEPT.append(f)
    if os.fstat(f.fileno()).st_ino != key[1] or f.seek(0, 2) < _WAL_INDEX_HEADER:
        return None  # replaced in between, or too short: PRAGMA data_version instead
    _SHM_MAPS[key] = mmap.mmap(f.fileno(), _WAL_INDEX_HEADER, access=mmap.ACCESS_READ)
    return _SHM_MAPS[key]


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
            self._map = _shm_header(shm)

    @property
    def shared_memory(self) -> bool:
        return self._map is not None

    def token(self) -> bytes | int:
        if self._map is not None:
            return self._map[:_WAL_INDEX_HEADER]
        return self._conn.execute("PRAGMA data_version").fetchone()[0]


# ----------------------------------------------------------------------------------------- PostgreSQL

def open_database(settings) -> Database:
    """The database ``settings.database_url`` names (:class:`~server.settings.Settings`)."""
    return database_for(settings.database_url, settings.data_dir)


def database_for(url: str | None, data_dir: Path) -> Database:
    """The database ``url`` names: ``sqlite:///path`` (a relative path is under the working directory),
    ``postgresql://…``; None is the sqlite file under ``data_dir``. ValueError for anything else."""
    if url is None or url == "":
        return Database(data_dir / "navtiles.sqlite3")
    if url.startswith("sqlite:///"):
        rest = url[len("sqlite:///"):]
        if not rest:
            raise ValueError("NAVTILES_DATABASE_URL: sqlite:/// needs a file path, e.g. sqlite:////var/navtiles/db.sqlite3")
        return Database(Path(rest) if rest.startswith("/") else Path(rest))
    if url.startswith(("postgresql://", "postgres://")):
        # the same interface as Database; its connections (PgConnection) stand in for sqlite3's
        return cast(Database, PgDatabase(url))
    raise ValueError(f"NAVTILES_DATABASE_URL must be sqlite:///path or postgresql://user@host:port/db, got "
                     f"{redact(url)!r}")


def redact(url: str) -> str:
    """``url`` without its password (for logs and errors)."""
    return re.sub(r"^([a-z]+://[^:/@]*):[^@]*@", r"\1:***@", url)


def _psycopg():
    try:
        import psycopg
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise RuntimeError("NAVTILES_DATABASE_URL names PostgreSQL, but psycopg is not installed: "
                           "pip install 'navtiles[postgres]'") from exc
    return psycopg


_ROW_CLASSES: dict[tuple[str, ...], type] = {}


def _row_class(names: tuple[str, ...]) -> type:
    """A tuple subclass whose items are also read by column name, like sqlite3.Row."""
    cls = _ROW_CLASSES.get(names)
    if cls is None:
        index = {n: i for i, n in enumerate(names)}

        def getitem(self, k, _get=tuple.__getitem__, _index=index):
            if isinstance(k, str):
                try:
                    return _get(self, _index[k])
                except KeyError:
                    raise IndexError(f"no such column: {k}") from None
            return _get(self, k)

        cls = type("PgRow", (tuple,), {"__slots__": (), "__getitem__": getitem, "keys": lambda self: list(names)})
        _ROW_CLASSES[names] = cls
    return cls


def _row_factory(cursor):
    desc = cursor.description
    if desc is None:
        return tuple
    cls = _row_class(tuple(d.name for d in desc))
    return cls


_QMARK = re.compile(r"'[^']*'|\?|%")
_JSON_EACH = re.compile(r"SELECT value FROM json_each\(\?\)")
_SQL_CACHE: dict[str, str] = {}


def _scalar_minmax(sql: str) -> str:
    """sqlite's two-argument scalar MAX(a, b) / MIN(a, b) as PostgreSQL's GREATEST / LEAST."""
    out, i = [], 0
    while True:
        m = re.compile(r"\b(MAX|MIN)\(", re.I).search(sql, i)
        if m is None:
            out.append(sql[i:])
            return "".join(out)
        depth, j, comma = 1, m.end(), False
        while j < len(sql) and depth:
            c = sql[j]
            if c == "(":
                depth += 1
            elif c == ")":
                depth -= 1
            elif c == "," and depth == 1:
                comma = True
            j += 1
        out.append(sql[i:m.start()])
        if comma:
            out.append("GREATEST(" if m[1].upper() == "MAX" else "LEAST(")
        else:
            out.append(sql[m.start():m.end()])
        i = m.end()


def pg_sql(sql: str) -> str:
    """A statement of the code's (sqlite) dialect in PostgreSQL's: ``?`` → ``%s`` (a literal ``%`` → ``%%``),
    ``json_each(?)`` → ``jsonb_array_elements_text``, scalar MAX/MIN → GREATEST/LEAST,
    ``last_insert_rowid()`` → ``lastval()``, ``BEGIN IMMEDIATE`` → ``BEGIN``."""
    done = _SQL_CACHE.get(sql)
    if done is not None:
        return done
    s = _JSON_EACH.sub("SELECT jsonb_array_elements_text(?::jsonb)", sql)
    s = _scalar_minmax(s)
    s = s.replace("last_insert_rowid()", "lastval()")
    if s.strip().upper() == "BEGIN IMMEDIATE":
        s = "BEGIN"
    s = _QMARK.sub(lambda m: "%s" if m[0] == "?" else ("%%" if m[0] == "%" else m[0].replace("%", "%%")), s)
    if len(_SQL_CACHE) < 4096:
        _SQL_CACHE[sql] = s
    return s


_DDL_TYPES = [
    (re.compile(r"\bINTEGER PRIMARY KEY AUTOINCREMENT\b"), "BIGSERIAL PRIMARY KEY"),
    (re.compile(r"\bINTEGER\b"), "BIGINT"),  # sqlite integers are 64-bit (time_us needs it)
    (re.compile(r"\bREAL\b"), "DOUBLE PRECISION"),
    (re.compile(r"\bBLOB\b"), "BYTEA"),
]


def pg_ddl(statement: str) -> str:
    """A migration statement in PostgreSQL's types (the migrations are written in the common subset)."""
    for pattern, replacement in _DDL_TYPES:
        statement = pattern.sub(replacement, statement)
    return statement


#: the notification channel every committed change to a navtiles table sends on (statement triggers)
CHANNEL = "navtiles_changes"


#: commits made through this process's connections, by database (:attr:`PgDatabase.key`): a
#: :class:`PgChangeWatch` sees them at once, before their notification arrives
_LOCAL_COMMITS: dict[str, int] = {}
_WRITES = ("INSERT", "UPDATE", "DELETE")


class PgConnection:
    """A psycopg connection in autocommit mode with the sqlite3 API the code uses (see the module doc)."""

    def __init__(self, raw, key: str):
        self.raw = raw
        self.key = key

    def execute(self, sql: str, params=()):
        head = sql.lstrip()[:6].upper()
        if head == "PRAGMA":  # sqlite tuning (synchronous, foreign_keys): PostgreSQL's defaults already are
            return self.raw.cursor()
        cur = self.raw.execute(pg_sql(sql), tuple(params))
        if head == "COMMIT" or (head in _WRITES and not self.in_transaction):
            _LOCAL_COMMITS[self.key] = _LOCAL_COMMITS.get(self.key, 0) + 1
        return cur

    def executemany(self, sql: str, rows):
        cur = self.raw.cursor()
        cur.executemany(pg_sql(sql), [tuple(r) for r in rows])
        if not self.in_transaction:
            _LOCAL_COMMITS[self.key] = _LOCAL_COMMITS.get(self.key, 0) + 1
        return cur

    @property
    def in_transaction(self) -> bool:
        return self.raw.info.transaction_status != self._idle

    @property
    def _idle(self):
        return _psycopg().pq.TransactionStatus.IDLE

    def close(self) -> None:
        self.raw.close()


#: idle connections each process keeps per database
POOL_SIZE = 16


class PgDatabase:
    """Connections to one PostgreSQL database, with the interface of :class:`Database`."""

    dialect = "postgres"

    def __init__(self, url: str):
        psycopg = _psycopg()
        self.url = url.replace("postgres://", "postgresql://", 1) if url.startswith("postgres://") else url
        self.busy_errors = (psycopg.OperationalError,)
        #: stands for a file path where code names the database (logs, registries)
        self.path = redact(self.url)
        self._idle: dict[int, list[PgConnection]] = {}
        self._pool_lock = threading.Lock()

    @property
    def key(self) -> str:
        return self.path

    def _open(self) -> PgConnection:
        psycopg = _psycopg()
        raw = psycopg.connect(self.url, autocommit=True, connect_timeout=30, row_factory=_row_factory)
        return PgConnection(raw, self.key)

    def open(self) -> PgConnection:
        """A new connection of the caller's own (who closes it)."""
        return self._open()

    @contextmanager
    def connect(self) -> Iterator[PgConnection]:
        """A connection from this process's pool (opening one costs a server process: milliseconds),
        back to the pool when the block ends idle, closed when it ends broken or mid-transaction."""
        idle = self._idle.setdefault(os.getpid(), [])  # a forked child never uses its parent's sockets
        with self._pool_lock:
            conn = idle.pop() if idle else None
        if conn is None:
            conn = self._open()
        try:
            yield conn
        finally:
            keep = False
            try:
                keep = not conn.raw.closed and conn.raw.info.transaction_status == _psycopg().pq.TransactionStatus.IDLE
            except Exception:
                pass
            if keep:
                with self._pool_lock:
                    keep = len(idle) < POOL_SIZE
                    if keep:
                        idle.append(conn)
            if not keep:
                conn.close()

    @contextmanager
    def transaction(self) -> Iterator[PgConnection]:
        """A write transaction: committed on success, rolled back on any exception."""
        with self.connect() as conn:
            conn.execute("BEGIN")
            try:
                yield conn
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")

    def migrate(self) -> int:
        """Bring the schema to the newest version (one transaction per migration, under an advisory lock
        so processes starting together migrate once); installs the change notification triggers."""
        with self.connect() as conn:
            conn.execute("BEGIN")
            try:
                conn.execute("SELECT pg_advisory_xact_lock(7206140001)")
                conn.execute("CREATE TABLE IF NOT EXISTS schema_version (version BIGINT NOT NULL)")
                row = conn.execute("SELECT version FROM schema_version").fetchone()
                if row is None:
                    conn.execute("INSERT INTO schema_version (version) VALUES (0)")
                current = 0 if row is None else row[0]
                known = migrations()
                if current > len(known):
                    raise RuntimeError(
                        f"database {self.path} is at schema version {current}, newer than this navtiles "
                        f"({len(known)}); upgrade navtiles")
                for version, _name, sql in known[current:]:
                    for statement in _split_sql(sql):
                        conn.execute(pg_ddl(statement))
                    conn.execute("UPDATE schema_version SET version = ?", (version,))
                self._install_triggers(conn)
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            return conn.execute("SELECT version FROM schema_version").fetchone()[0]

    @staticmethod
    def _install_triggers(conn: PgConnection) -> None:
        conn.execute(
            "CREATE OR REPLACE FUNCTION navtiles_notify() RETURNS trigger LANGUAGE plpgsql AS "
            f"$$ BEGIN PERFORM pg_notify('{CHANNEL}', ''); RETURN NULL; END $$")
        tables = [r[0] for r in conn.execute(
            "SELECT tablename FROM pg_tables WHERE schemaname = current_schema() AND tablename <> 'schema_version'")]
        for t in tables:
            conn.execute(f"DROP TRIGGER IF EXISTS navtiles_notify ON {t}")
            conn.execute(f"CREATE TRIGGER navtiles_notify AFTER INSERT OR UPDATE OR DELETE OR TRUNCATE ON {t} "
                         "FOR EACH STATEMENT EXECUTE FUNCTION navtiles_notify()")

    def watch(self, conn: PgConnection | None = None) -> PgChangeWatch:
        return PgChangeWatch(self)


class PgChangeWatch:
    """:class:`ChangeWatch` on PostgreSQL: a listening connection counts the notifications every committed
    statement on a navtiles table sends (``migrate`` installs the triggers). :meth:`token` reads that
    count and the count of this process's own commits (memory reads): a commit here moves it at once,
    one in another process once its notification arrives (milliseconds). While the listener is
    disconnected every token differs, so nothing is cached on a stale view."""

    def __init__(self, db: PgDatabase):
        self._db = db
        self._count = 0
        self._up = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._listen, name="navtiles-pg-watch", daemon=True)
        self._thread.start()
        self._up.wait(10.0)

    shared_memory = False

    def _listen(self) -> None:
        psycopg = _psycopg()
        while not self._closed:
            try:
                with psycopg.connect(self._db.url, autocommit=True, connect_timeout=10) as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    self._count += 1  # anything before the LISTEN is unseen: start from a new token
                    self._up.set()
                    while not self._closed:
                        for _ in conn.notifies(timeout=1.0):
                            self._count += 1
            except Exception:  # the server went away: tokens stay fresh until the listener is back
                self._up.clear()
                if not self._closed:
                    time.sleep(0.5)

    def token(self) -> tuple[int, int]:
        if not self._up.is_set():
            self._count += 1
            return -self._count, 0
        return self._count, _LOCAL_COMMITS.get(self._db.key, 0)

    def close(self) -> None:
        self._closed = True
