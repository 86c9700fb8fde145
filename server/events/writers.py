"""The writer pool: one long-lived connection per database file in this process, taken in turns, so
every event write is a durable transaction without sqlite busy-wait sleeps between local writers."""

from __future__ import annotations

import functools
import os
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from server.db import Database


@dataclass
class _Writer:
    lock: threading.Lock = field(default_factory=threading.Lock)
    stack: ExitStack = field(default_factory=ExitStack)
    conn: sqlite3.Connection | None = None
    inode: tuple[int, int] | None = None


_WRITERS: dict[str, _Writer] = {}
_WRITERS_GUARD = threading.Lock()


@functools.lru_cache(maxsize=1024)
def db_key(path: Path | str) -> str:
    """The key of a database file in this process's registries (its writer here, its hubs in
    :mod:`server.events.hub`): the resolved path, so two spellings of one file share them (a
    PostgreSQL database: its URL without the password, :attr:`server.db.PgDatabase.path`)."""
    return str(path.resolve()) if isinstance(path, Path) else path


def _writer(path: Path) -> _Writer:
    with _WRITERS_GUARD:
        return _WRITERS.setdefault(db_key(path), _Writer())


@contextmanager
def durable_transaction(db: Database) -> Iterator[sqlite3.Connection]:
    """A write transaction that is on disk when the block returns (WAL, ``synchronous = FULL``).

    Writers of one database in this process take turns on one long-lived connection: no sqlite
    busy-wait sleeps between them, and since it stays open, the per-request connections closing
    do not each checkpoint and delete the WAL. Other processes wait on sqlite's busy timeout.
    Rolled back on any exception.

    On PostgreSQL (``synchronous_commit`` on: the commit is on disk when COMMIT returns) each
    transaction first takes one advisory lock, so event writers of every process take turns there as
    sqlite's do: events' ``seq`` order is commit order (a stream resuming after seq N misses nothing)
    and a report id is looked up and inserted without a concurrent duplicate in between.
    """
    if db.dialect == "postgres":
        with _pg_transaction(db) as conn:
            yield conn
        return
    w = _writer(db.path)
    with w.lock:
        st = os.stat(db.path)
        if w.conn is None or w.inode != (st.st_dev, st.st_ino):  # first use, or the file was replaced
            w.stack.close()
            w.conn = w.stack.enter_context(db.connect())
            w.conn.execute("PRAGMA synchronous = FULL")
            w.inode = (st.st_dev, st.st_ino)
        conn = w.conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
            conn.execute("COMMIT")
        except BaseException:
            try:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
            except sqlite3.Error:  # unusable: the next transaction opens a fresh connection
                w.stack.close()
                w.conn = None
            raise


#: the advisory lock key event writers take on PostgreSQL (any constant unused by other locks)
EVENTS_LOCK = 7206140002


@contextmanager
def _pg_transaction(db) -> Iterator:
    w = _writer(db.path)
    with w.lock:
        if w.conn is None:
            w.stack.close()
            w.conn = w.stack.enter_context(db.connect())
        conn = w.conn
        try:
            conn.execute("BEGIN")
            conn.execute("SELECT pg_advisory_xact_lock(?)", (EVENTS_LOCK,))
        except Exception:  # a connection the server dropped: a fresh one for the next transaction
            w.stack.close()
            w.conn = None
            raise
        try:
            yield conn
            conn.execute("COMMIT")
        except BaseException:
            try:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
            except Exception:
                w.stack.close()
                w.conn = None
            raise
