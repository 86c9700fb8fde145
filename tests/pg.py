"""A throw-away PostgreSQL cluster from Debian's package (``postgresql``), for tests and benches.

:class:`TempCluster` initdb's a cluster in a temporary directory, starts it on a free local port
(fsync on, trust authentication on 127.0.0.1 only) and removes it on :meth:`stop`. Run as root, the
server runs as ``nobody`` (PostgreSQL refuses root). :meth:`database` creates a fresh database and
returns its URL, so tests share one cluster but never a database.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

#: the server must answer within this many seconds of starting
START_TIMEOUT_S = 30.0


def bin_dir() -> Path | None:
    """The newest installed PostgreSQL's bin directory (Debian: /usr/lib/postgresql/N/bin), or None."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parent.parent.name))
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class TempCluster:
    def __init__(self) -> None:
        bins = bin_dir()
        if bins is None:
            raise RuntimeError("PostgreSQL is not installed (Debian: apt-get install postgresql; `make system` does it)")
        self.bins = bins
        self.root = Path(tempfile.mkdtemp(prefix="navtiles-pg-"))
        self.data = self.root / "data"
        self.port = _free_port()
        self.user = "navtiles"
        self._as: dict = {}
        if os.geteuid() == 0:
            nobody = pwd.getpwnam("nobody")
            os.chown(self.root, nobody.pw_uid, nobody.pw_gid)
            self._as = {"user": nobody.pw_uid, "group": nobody.pw_gid, "extra_groups": [], "cwd": str(self.root)}
        self._run([str(bins / "initdb"), "-D", str(self.data), "-U", self.user, "-A", "trust", "-E", "UTF8",
                   "--no-locale", "--no-sync"], timeout=60)
        with open(self.data / "postgresql.conf", "a") as f:
            f.write(f"\nlisten_addresses = '127.0.0.1'\nport = {self.port}\nunix_socket_directories = '{self.root}'\n"
                    "fsync = on\nsynchronous_commit = on\nmax_connections = 200\nshared_buffers = 32MB\n")
        self._server = subprocess.Popen(
            [str(bins / "postgres"), "-D", str(self.data)], stdout=subprocess.DEVNULL,
            stderr=open(self.root / "server.log", "wb"), **self._as)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if self._server.poll() is not None:
                raise RuntimeError(f"PostgreSQL exited at start:\n{self.log_tail()}")
            ok = subprocess.run([str(bins / "pg_isready"), "-h", "127.0.0.1", "-p", str(self.port), "-U", self.user, "-q"],
                                check=False).returncode == 0
            if ok:
                break
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"PostgreSQL did not accept connections within {START_TIMEOUT_S:.0f} s")
            time.sleep(0.1)

    def _run(self, cmd: list[str], timeout: float) -> None:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False, **self._as)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}")

    def log_tail(self, n: int = 20) -> str:
        try:
            return "\n".join((self.root / "server.log").read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def url(self, dbname: str = "postgres") -> str:
        return f"postgresql://{self.user}@127.0.0.1:{self.port}/{dbname}"

    def database(self) -> str:
        """A new empty database; its URL."""
        import psycopg

        name = "t_" + uuid.uuid4().hex[:12]
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def stop(self) -> None:
        if self._server.poll() is None:
            self._server.send_signal(signal.SIGINT)  # "fast" shutdown: does not wait for clients to leave
            try:
                self._server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._server.kill()
                self._server.wait(timeout=10)
        shutil.rmtree(self.root, ignore_errors=True)
