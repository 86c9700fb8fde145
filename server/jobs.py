"""Jobs in the database: enqueue, claim with a lease, heartbeat, finish, and the pool of workers running them.

A worker claims the oldest queued job (or a running one whose lease expired because its worker died),
renews the lease from a heartbeat thread of its own while the job runs (a stage that reports no progress
for a long time keeps its lease), and writes the outcome. So a job survives a server restart: the next
worker to look claims it again. A graceful stop (SIGTERM, Ctrl-C) hands the running jobs back to the queue
without counting an attempt, and a failed job can be queued again (:meth:`JobQueue.retry`). Embedded
threads (``serve``) and separate processes (``navtiles worker``) use the same queue.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from schemas.errors import ConflictError, ErrorInfo, NavtilesError
from server.db import Database, utcnow
from server.errors import STORAGE_FULL_MESSAGE, storage_full
from server.settings import Settings
from workers.base import Cancelled, Interrupted
from workers.pipeline import BuildParams, build_map, build_nav_stage, nav_progress, overall_progress

log = logging.getLogger("navtiles.jobs")


def new_id(prefix: str) -> str:
    return f"{prefix}_{uuid.uuid4().hex[:16]}"


def enqueue(conn: sqlite3.Connection, kind: str, map_id: str | None) -> str:
    """Queue a job inside the caller's transaction; returns its id."""
    job_id = new_id("job")
    conn.execute(
        "INSERT INTO jobs (id, map_id, kind, state, stage, progress, created_at) VALUES (?, ?, ?, 'queued', 'queued', 0, ?)",
        (job_id, map_id, kind, utcnow()),
    )
    return job_id


@dataclass
class Claimed:
    id: str
    kind: str
    map_id: str | None
    attempts: int
    clip_id: str | None = None


class JobQueue:
    def __init__(self, db: Database, *, lease_s: float, max_attempts: int):
        self.db = db
        self.lease_s = lease_s
        self.max_attempts = max_attempts

    def claim(self, owner: str, kinds: tuple[str, ...] | None = None) -> Claimed | None:
        """Take the oldest runnable job (of ``kinds``, or any), or None. Jobs claimed too often are
        failed instead of run again."""
        now = time.time()
        only = f" AND kind IN ({', '.join('?' * len(kinds))})" if kinds else ""
        # sqlite: BEGIN IMMEDIATE makes claimers take turns; PostgreSQL: each claimer locks the row it
        # takes and skips the rows others hold, so two workers never claim the same job
        lock = " FOR UPDATE SKIP LOCKED" if self.db.dialect == "postgres" else ""
        with self.db.transaction() as conn:
            while True:
                row = conn.execute(
                    "SELECT id, kind, map_id, clip_id, attempts FROM jobs WHERE (state = 'queued' "
                    f"OR (state = 'running' AND lease_expires < ?)){only} ORDER BY created_at, id LIMIT 1{lock}",
                    (now, *(kinds or ())),
                ).fetchone()
                if row is None:
                    return None
                if row["attempts"] < self.max_attempts:
                    break
                self._fail(conn, row["id"], row["map_id"], ErrorInfo(code="job_abandoned", message=(
                    f"the job's worker stopped {row['attempts']} times before finishing; "
                    "check the server log, then upload the map again")))
            conn.execute(
                "UPDATE jobs SET state = 'running', lease_owner = ?, lease_expires = ?, attempts = attempts + 1, "
                "started_at = COALESCE(started_at, ?) WHERE id = ?",
                (owner, now + self.lease_s, utcnow(), row["id"]),
            )
            return Claimed(row["id"], row["kind"], row["map_id"], row["attempts"] + 1, row["clip_id"])

    def heartbeat(self, job_id: str, owner: str, stage: str, progress: float) -> bool:
        """Record progress and renew the lease; False when the job is gone or another worker owns it."""
        with self.db.connect() as conn:
            cur = conn.execute(
                "UPDATE jobs SET stage = ?, progress = ?, lease_expires = ? "
                "WHERE id = ? AND lease_owner = ? AND state = 'running'",
                (stage, max(0.0, min(1.0, progress)), time.time() + self.lease_s, job_id, owner),
            )
            return cur.rowcount == 1

    def renew(self, job_id: str, owner: str) -> bool:
        """Extend the lease alone (the heartbeat thread); False when the job is gone or another worker owns it."""
        with self.db.connect() as conn:
            cur = conn.execute(
                "UPDATE jobs SET lease_expires = ? WHERE id = ? AND lease_owner = ? AND state = 'running'",
                (time.time() + self.lease_s, job_id, owner),
            )
            return cur.rowcount == 1

    def release(self, job_id: str, owner: str) -> bool:
        """Hand a running job back to the queue (its worker is stopping): the next worker claims it, and
        this attempt does not count towards ``max_attempts``."""
        with self.db.transaction() as conn:
            cur = conn.execute(
                "UPDATE jobs SET state = 'queued', stage = 'queued', lease_owner = NULL, lease_expires = NULL, "
                "attempts = MAX(attempts - 1, 0) WHERE id = ? AND lease_owner = ? AND state = 'running'",
                (job_id, owner),
            )
            return cur.rowcount == 1

    def retry(self, job_id: str) -> bool:
        """Queue a failed job again from its start, with a fresh count of attempts; False unless it failed.
        A retried ``build_map`` makes its map ``processing`` again."""
        with self.db.transaction() as conn:
            row = conn.execute("SELECT kind, map_id FROM jobs WHERE id = ? AND state = 'failed'", (job_id,)).fetchone()
            if row is None:
                return False
            conn.execute(
                "UPDATE jobs SET state = 'queued', stage = 'queued', progress = 0, error = NULL, attempts = 0, "
                "lease_owner = NULL, lease_expires = NULL, finished_at = NULL WHERE id = ?", (job_id,))
            if row["kind"] == "build_map" and row["map_id"] is not None:
                conn.execute("UPDATE maps SET state = 'processing' WHERE id = ?", (row["map_id"],))
            return True

    def succeed(self, conn: sqlite3.Connection, job_id: str, owner: str) -> bool:
        cur = conn.execute(
            "UPDATE jobs SET state = 'succeeded', progress = 1, finished_at = ?, lease_expires = NULL "
            "WHERE id = ? AND lease_owner = ? AND state = 'running'",
            (utcnow(), job_id, owner),
        )
        return cur.rowcount == 1

    def fail(self, job_id: str, map_id: str | None, error: ErrorInfo) -> None:
        with self.db.transaction() as conn:
            self._fail(conn, job_id, map_id, error)

    @staticmethod
    def _fail(conn: sqlite3.Connection, job_id: str, map_id: str | None, error: ErrorInfo) -> None:
        conn.execute(
            "UPDATE jobs SET state = 'failed', error = ?, finished_at = ?, lease_expires = NULL WHERE id = ?",
            (error.model_dump_json(), utcnow(), job_id),
        )
        if map_id is not None:
            conn.execute("UPDATE maps SET state = 'failed' WHERE id = ?", (map_id,))


class Runner:
    """Runs claimed jobs (of ``kinds``, or any); one instance per worker thread or process."""

    def __init__(self, settings: Settings, db: Database, queue: JobQueue, name: str,
                 kinds: tuple[str, ...] | None = None, stopping: threading.Event | None = None):
        self.settings = settings
        self.db = db
        self.queue = queue
        self.kinds = kinds
        self.owner = f"{socket.gethostname()}:{os.getpid()}:{name}:{uuid.uuid4().hex[:6]}"
        #: set when the worker is asked to stop: running jobs are handed back at their next progress report
        self.stopping = stopping or threading.Event()
        #: the job being run, if any (so a stop that times out can still hand it back)
        self.current: Claimed | None = None
        self._lost = threading.Event()

    def run_once(self) -> bool:
        """Claim and run one job; False when there was nothing to do."""
        if self.stopping.is_set():
            return False
        job = self.queue.claim(self.owner, self.kinds)
        if job is None:
            return False
        log.info("job %s (%s) claimed by %s, attempt %d", job.id, job.kind, self.owner, job.attempts)
        # a failed build_map fails its map; a failed build_nav leaves the (viewable) map ready without cells
        failing_map = job.map_id if job.kind == "build_map" else None
        self.current = job
        self._lost.clear()
        beat = threading.Thread(target=self._keep_lease, args=(job,), name=f"{self.owner}:lease", daemon=True)
        done = threading.Event()
        self._beat_done = done
        beat.start()
        try:
            if job.kind == "build_map":
                self._build_map(job)
            elif job.kind == "build_nav":
                self._build_nav(job)
            elif job.kind == "analyze_audio":
                self._analyze_audio(job)
            elif job.kind == "update_map":
                self._update_map(job)
            else:
                self.queue.fail(job.id, job.map_id, ErrorInfo(code="unknown_job_kind", message=f"no handler for {job.kind!r}"))
        except Cancelled:
            log.info("job %s cancelled", job.id)
            self._cleanup_if_deleted(job)
        except Interrupted:
            self._hand_back(job)
        except Exception as exc:
            if self.stopping.is_set():
                # whatever a stop breaks on its way (e.g. a stage's worker processes ended by the same
                # signal) is the stop's doing, not the job's: the next start runs the job again
                log.info("job %s interrupted by the stop (%s: %s)", job.id, type(exc).__name__, exc)
                self._hand_back(job)
            elif isinstance(exc, NavtilesError):
                self.queue.fail(job.id, failing_map, exc.body().error)
            elif storage_full(exc):
                log.error("job %s failed: storage full (%s)", job.id, exc)
                self._cleanup_partials(job)
                self.queue.fail(job.id, failing_map, ErrorInfo(
                    code="storage_full", message=STORAGE_FULL_MESSAGE.replace("this request", "this job's output")
                    .replace("send it again", "retry the job"), details={"stage": job.kind}))
            else:  # a bug or a resource failure: the job fails visibly, the worker lives on
                log.exception("job %s failed", job.id)
                self.queue.fail(job.id, failing_map, ErrorInfo(
                    code="internal_error", message=f"{type(exc).__name__}: {exc}", details={"stage": job.kind}))
        finally:
            done.set()
            beat.join()
            self.current = None
        return True

    def _hand_back(self, job: Claimed) -> None:
        if self.queue.release(job.id, self.owner):
            log.info("job %s handed back to the queue: it resumes at the next start", job.id)

    def _keep_lease(self, job: Claimed) -> None:
        """Renew the lease every third of its length until the job ends, whether or not its stage reports
        progress; a renewal refused (the job was deleted or claimed by another worker) marks it lost."""
        interval = max(0.05, self.queue.lease_s / 3)
        while not self._beat_done.wait(interval):
            try:
                if not self.queue.renew(job.id, self.owner):
                    self._lost.set()
                    return
            except self.db.busy_errors:  # busy: the next beat tries again, well inside the lease
                log.warning("job %s: lease renewal deferred (database busy)", job.id)

    def _check(self, job: Claimed) -> None:
        """Raise Cancelled once the job is lost, Interrupted once the worker is stopping."""
        if self._lost.is_set():
            raise Cancelled(job.id)
        if self.stopping.is_set():
            raise Interrupted(job.id)

    def _heartbeat(self, job: Claimed, overall: Callable[[str, float], float]) -> Callable[[str, float], None]:
        """A stage progress callback that records ``overall(stage, fraction)`` as the job's progress (at
        most every 0.2 s), raises Cancelled once the job is gone and Interrupted once the worker stops."""
        last = [0.0]

        def progress(stage: str, fraction: float) -> None:
            self._check(job)
            now = time.monotonic()
            if now - last[0] < 0.2 and fraction < 1.0:
                return
            last[0] = now
            if not self.queue.heartbeat(job.id, self.owner, stage, overall(stage, fraction)):
                raise Cancelled(job.id)

        return progress

    def _build_map(self, job: Claimed) -> None:
        map_dir = self.settings.maps_dir / str(job.map_id)
        progress = self._heartbeat(job, overall_progress)

        with self.db.connect() as conn:
            row = conn.execute("SELECT params FROM maps WHERE id = ?", (job.map_id,)).fetchone()
        if row is None:
            raise Cancelled(job.id)
        result = build_map(map_dir, progress, BuildParams(**json.loads(row["params"])))
        report = {"timings_s": result.timings, "points_on_planes": result.points_on_planes, "storage": result.storage}
        with self.db.transaction() as conn:
            if not self.queue.succeed(conn, job.id, self.owner):
                raise Cancelled(job.id)
            conn.execute(
                "UPDATE maps SET state = 'ready', tiles = ?, tileset_bytes = ?, planes = ?, faces = ?, report = ? "
                "WHERE id = ?",
                (result.tiles, result.tileset_bytes, result.planes, json.dumps(result.faces), json.dumps(report),
                 job.map_id),
            )
            if self.settings.nav:
                enqueue(conn, "build_nav", job.map_id)

    def _build_nav(self, job: Claimed) -> None:
        """The navigation stages of a ready map: cells, PVS, LOD (the map stays viewable meanwhile)."""
        map_dir = self.settings.maps_dir / str(job.map_id)
        progress = self._heartbeat(job, nav_progress)

        with self.db.connect() as conn:
            row = conn.execute("SELECT params, report FROM maps WHERE id = ?", (job.map_id,)).fetchone()
        if row is None:
            raise Cancelled(job.id)
        from workers.navmap import NavParams

        params = BuildParams(**json.loads(row["params"]), processes=self.settings.nav_processes,
                             nav_params=NavParams.from_json(self.settings.nav_params))
        nav = build_nav_stage(map_dir, progress, params)
        report = json.loads(row["report"] or "{}")
        report["nav"] = {k: v for k, v in nav.items() if k != "timings_s"}
        report.setdefault("timings_s", {}).update(nav["timings_s"])
        with self.db.transaction() as conn:
            if not self.queue.succeed(conn, job.id, self.owner):
                raise Cancelled(job.id)
            conn.execute("UPDATE maps SET cells = ?, report = ? WHERE id = ?",
                         (nav["cells"], json.dumps(report), job.map_id))

    def _update_map(self, job: Claimed) -> None:
        """Build the version an update names from its staged scan (``workers.mapupdate.build.update_map``),
        then record it and switch the map to it in one transaction. The map serves its version meanwhile.
        Run again after a stop, it starts the build afresh, or, when the version's directory is already
        complete (stopped after the build), only records and switches. A failure removes what the build
        left half-written (``versions/{n}.partial``)."""
        from server import updates
        from workers.pipeline import load_cloud

        map_dir = self.settings.maps_dir / str(job.map_id)
        with self.db.connect() as conn:
            upd = conn.execute("SELECT * FROM map_updates WHERE job_id = ?", (job.id,)).fetchone()
            row = conn.execute("SELECT * FROM maps WHERE id = ?", (job.map_id,)).fetchone()
            done = None if upd is None else conn.execute(
                "SELECT 1 FROM map_versions WHERE map_id = ? AND version = ?", (job.map_id, upd["version"])).fetchone()
        if upd is None or row is None:
            raise Cancelled(job.id)
        base, version = int(upd["base"]), int(upd["version"])
        if done is not None or int(row["version"]) != base:
            raise ConflictError(
                f"map {job.map_id!r} serves version {row['version']} now, not the version {base} this update "
                f"started from: send the update again", code="update_superseded",
                details={"base": base, "version": version, "current": int(row["version"])})
        target = updates.version_dir(map_dir, version)
        progress = self._heartbeat(job, updates.update_progress())
        try:
            if (target / updates.UPDATE_FILE).is_file():
                report = updates.read_report(map_dir, version)  # built before a stop: record it
            else:
                shutil.rmtree(target, ignore_errors=True)  # no update.json: not complete
                updates.remove_partial(map_dir, version)
                scan = updates.staged_scan(map_dir, job.id)
                if not (scan / "cloud").is_dir():
                    raise ConflictError("the update's scan is no longer on the server; send the update again",
                                        code="update_scan_missing", details={"job_id": job.id})
                from workers.mapupdate.build import BuildParams as UpdateParams
                from workers.mapupdate.build import update_map

                xyz, rgb, _meta = load_cloud(scan)
                report = update_map(map_dir, base, version, np.asarray(xyz), None if rgb is None else np.asarray(rgb),
                                    UpdateParams(processes=self.settings.nav_processes), progress)
            self._check(job)
            planes, cells = updates.count_planes(target), updates.count_cells(target)
            with self.db.transaction() as conn:
                if not self.queue.succeed(conn, job.id, self.owner):
                    raise Cancelled(job.id)
                updates.record_version(conn, str(job.map_id), base, version, job.id, report, planes, cells)
        except BaseException as exc:
            updates.remove_partial(map_dir, version)
            if not isinstance(exc, Interrupted | Cancelled) and not self.stopping.is_set():
                shutil.rmtree(target, ignore_errors=True)  # never recorded: nothing names it
            raise
        updates.switch_link(map_dir, version)
        shutil.rmtree(updates.staged_scan(map_dir, job.id), ignore_errors=True)

    def _analyze_audio(self, job: Claimed) -> None:
        """Detect and classify the clip's events and store them (ids derived from the clip: a rerun adds none)."""
        import hashlib
        from datetime import datetime, timedelta
        from pathlib import Path

        from server.events import NewEvent, store_events
        from workers.acoustic.analyze import analyze_clip
        from workers.acoustic.audio import load_audio
        from workers.acoustic.models import default_classifier

        with self.db.connect() as conn:
            clip = conn.execute("SELECT * FROM clips WHERE id = ?", (job.clip_id,)).fetchone()
            if clip is None:
                raise Cancelled(job.id)
            done = {r[0] for r in conn.execute("SELECT id FROM events WHERE clip_id = ?", (clip["id"],))}
        self._check(job)
        if not self.queue.heartbeat(job.id, self.owner, "detect", 0.1):
            raise Cancelled(job.id)
        path = self.settings.data_dir / "clips" / f"{clip['id']}{Path(clip['filename']).suffix.lower()}"
        samples, sr = load_audio(path, name=clip["filename"])
        found = analyze_clip(samples, sr, default_classifier())
        if not self.queue.heartbeat(job.id, self.owner, "classify", 0.9):
            raise Cancelled(job.id)
        start = datetime.fromisoformat(clip["start_time"].replace("Z", "+00:00"))
        events = []
        for i, e in enumerate(found):
            event_id = "ev_" + hashlib.blake2b(f"{clip['id']}:{i}".encode(), digest_size=10).hexdigest()
            if event_id in done:
                continue
            events.append(NewEvent(
                id=event_id, sensor_id=clip["sensor_id"], time=start + timedelta(seconds=float(e["onset_s"])),
                type="acoustic_event", source="audio", label=e["label"], confidence=float(e["confidence"]),
                onset_s=float(e["onset_s"]), offset_s=float(e["offset_s"]), clip_id=clip["id"],
            ))
        store_events(self.db, events)
        with self.db.transaction() as conn:
            if not self.queue.succeed(conn, job.id, self.owner):
                raise Cancelled(job.id)

    def _cleanup_partials(self, job: Claimed) -> None:
        """Remove what a failed stage left half-written (``*.partial`` beside the map's outputs)."""
        if job.map_id is None:
            return
        for partial in (self.settings.maps_dir / job.map_id).glob("*.partial"):
            shutil.rmtree(partial, ignore_errors=True)

    def _cleanup_if_deleted(self, job: Claimed) -> None:
        if job.map_id is None:
            return
        with self.db.connect() as conn:
            exists = conn.execute("SELECT 1 FROM maps WHERE id = ?", (job.map_id,)).fetchone()
        if not exists:
            shutil.rmtree(self.settings.maps_dir / job.map_id, ignore_errors=True)


class WorkerPool:
    """``n`` threads claiming and running any job, and (when ``n`` ≥ 1) ``settings.audio_workers``
    more that take only audio jobs, so a clip is not queued behind a map build, until stopped."""

    def __init__(self, settings: Settings, db: Database, n: int):
        self.settings = settings
        self.queue = JobQueue(db, lease_s=settings.job_lease_s, max_attempts=settings.job_max_attempts)
        self._stop = threading.Event()
        self.runners = [Runner(settings, db, self.queue, f"w{i}", stopping=self._stop) for i in range(n)]
        if n:
            self.runners += [Runner(settings, db, self.queue, f"a{i}", kinds=("analyze_audio",), stopping=self._stop)
                             for i in range(settings.audio_workers)]
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        if self.runners:
            from workers.executor import start_pool_server

            start_pool_server()  # the builds' process pools start from it
        for runner in self.runners:
            t = threading.Thread(target=self._loop, args=(runner,), name=runner.owner, daemon=True)
            t.start()
            self._threads.append(t)

    def _loop(self, runner: Runner) -> None:
        while not self._stop.is_set():
            try:
                busy = runner.run_once()
            except runner.queue.db.busy_errors:
                log.exception("worker %s: database busy", runner.owner)
                busy = False
            if not busy:
                self._stop.wait(self.settings.job_poll_s)

    def request_stop(self) -> None:
        """Stop claiming jobs; ``run_forever`` returns once the running ones end (or after a timeout)."""
        self._stop.set()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop: running jobs are handed back to the queue at their next progress report; a job whose
        stage reports nothing within ``timeout`` is handed back from here (its thread ends with the process)."""
        self._stop.set()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        for runner in self.runners:
            job = runner.current
            if job is not None:
                runner._hand_back(job)
        self._threads.clear()

    def run_forever(self) -> None:
        """For ``navtiles worker``: run in this thread until interrupted."""
        self.start()
        try:
            while not self._stop.is_set():
                self._stop.wait(1.0)
        finally:
            self.stop()


def job_error(raw: str | None) -> dict | None:
    return json.loads(raw) if raw else None
