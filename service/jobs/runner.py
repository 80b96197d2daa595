"""The job runner: takes pending (or orphaned) jobs from the store and drives them to an end on Ray.

A runner claims a job (pending, or running with a heartbeat older than ``jobs_stale_s``: its runner was killed),
lists its items once (``plan``), then hands the items still pending to workers: for ``reencode`` an actor pool
of ``ray_workers`` ``ReencodeWorker`` actors (one model load each, kept for later jobs of that model), chunks of
``jobs_chunk`` uploads per task; ``consolidate`` runs in the runner (numpy, one unit of work). Workers write each
item's result and its done mark together, so a resumed job redoes nothing written. Between results the runner
beats the job's heartbeat and stops handing out work when the job was cancelled.

Ray is joined lazily, when a process first runs a reencode job (``workers_for``; consolidate needs none):
``ray.init(address="local")`` starts a private local Ray (``ray_num_cpus`` CPUs, no dashboard) -- never a
cluster found by chance (``RAY_ADDRESS``, the last ``ray start``), which would refuse ``num_cpus`` -- unless
``ray_address`` names one (``auto``: this host's ``ray start`` cluster). ``use_ray=False`` runs the same workers
in this process (``priordrive jobs run --no-ray``). In a server, ``RunnerThread`` polls only while it holds
``jobs_runner_lock``: ``priordrive serve --workers N`` runs one runner, so at most one local Ray.
"""

from __future__ import annotations

import fcntl
import logging
import os
import socket
import threading
import uuid
from collections import deque
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from functools import partial
from pathlib import Path
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError

from model.mapper.checkpoint import resolve
from model.mapper.predictor import served_name
from service.jobs import consolidate, reencode
from service.jobs.reencode import ItemResult, ReencodeWorker
from service.jobs.repository import JobRepository
from service.repositories import Store
from service.settings import Settings
from service.store.engine import unit_of_work

log = logging.getLogger("priordrive.jobs")
REPO_ROOT = Path(__file__).resolve().parents[2]
PLANS: dict[str, Callable[..., list[int]]] = {reencode.KIND: reencode.plan, consolidate.KIND: consolidate.plan}


def ensure_ray(settings: Settings) -> None:
    import ray

    if ray.is_initialized():
        return
    # Local workers import this repository's code: put it on their path (a cluster's nodes have it installed).
    path = os.environ.get("PYTHONPATH", "")
    if str(REPO_ROOT) not in path.split(os.pathsep):
        os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), path) if p)
    # Ray starts its workers 15 nice steps below the raylet (raylet config worker_niceness); here they ARE the
    # job, so they run at the runner's priority (else, on a loaded box, 1 actor ran 8x slower than in process).
    os.environ.setdefault("RAY_worker_niceness", "0")
    if settings.ray_address:
        ray.init(address=settings.ray_address, ignore_reinit_error=True, log_to_driver=False)
    else:  # "local": a new instance of our own, whatever RAY_ADDRESS or an earlier `ray start` says
        ray.init(address="local", num_cpus=settings.ray_num_cpus, include_dashboard=False, ignore_reinit_error=True,
                 log_to_driver=False)  # fmt: skip


class Runner:
    def __init__(self, engine: Engine, settings: Settings, use_ray: bool = True, workers: int | None = None) -> None:
        self.engine = engine
        self.settings = settings
        self.store = Store(engine.dialect.name)
        self.jobs = JobRepository(self.store.dialect)
        self.tx = partial(unit_of_work, engine)
        self.use_ray = use_ray
        self.workers = workers or settings.ray_workers
        self.name = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self._pools: dict[str, Any] = {}  # model -> Ray actors (or one in-process worker)

    # ---- workers -----------------------------------------------------------------------------------
    def _worker_args(self, model: str) -> tuple[Any, ...]:
        # torch threads per actor: the server's setting (1); in process the caller's threads stay as they are
        threads = self.settings.torch_threads if self.use_ray else None
        return (self.settings.db, self._source(model), self.settings.limits.model_dump(), threads)

    def _source(self, model: str) -> str:
        """What the server was given for the served model ``model``: a checkpoint folder is served under its folder's
        name, which only a shipped model's name resolves from."""
        for given in self.settings.models:
            if served_name(given) == model:
                return str(resolve(given).resolve())
        return model

    def workers_for(self, model: str) -> Any:
        if model not in self._pools:
            if self.use_ray:
                import ray

                ensure_ray(self.settings)
                cpus = self.settings.ray_num_cpus or 1
                cls = ray.remote(num_cpus=max(cpus / self.workers, 0.01))(ReencodeWorker)
                actors = [cls.remote(*self._worker_args(model)) for _ in range(self.workers)]  # type: ignore[attr-defined]
                ray.get([a.ready.remote() for a in actors])  # type: ignore[attr-defined]  # the model loads now
                self._pools[model] = actors
            else:
                self._pools[model] = [ReencodeWorker(*self._worker_args(model))]
        return self._pools[model]

    def close(self) -> None:
        for actors in self._pools.values():
            for a in actors:
                if isinstance(a, ReencodeWorker):
                    a.close()
                else:
                    import ray

                    ray.kill(a)
        self._pools.clear()

    # ---- jobs ------------------------------------------------------------------------------------------
    def _stale_before(self, stale_s: float | None) -> datetime:
        return datetime.now(UTC) - timedelta(seconds=self.settings.jobs_stale_s if stale_s is None else stale_s)

    def run_pending(self, stale_s: float | None = None, only: int | None = None) -> list[int]:
        """Run every runnable job (or only job ``only``) to its end; the ids run."""
        with self.tx(write=False) as conn:
            ids = self.jobs.runnable(conn, self._stale_before(stale_s))
        ran = []
        for job_id in ids:
            if only is not None and job_id != only:
                continue
            if self.run_job(job_id, stale_s):
                ran.append(job_id)
        return ran

    def run_job(self, job_id: int, stale_s: float | None = None) -> bool:
        with self.tx(write=True) as conn:
            if not self.jobs.claim(conn, job_id, self.name, self._stale_before(stale_s)):
                return False  # another runner has it, or it ended
            job = self.jobs.get(conn, job_id)
            assert job is not None
            if not job.planned:
                self.jobs.plan(conn, job_id, PLANS[job.kind](conn, self.jobs, job.spec))
        log.info("job %d (%s) started by %s", job_id, job.kind, self.name)
        try:
            if job.kind == reencode.KIND:
                self._reencode(job_id, job.spec["model"])
            else:
                self._consolidate(job_id, job.spec)
        except Exception as exc:
            log.exception("job %d failed", job_id)
            with self.tx(write=True) as conn:
                self.jobs.finish(conn, job_id, "failed", f"{type(exc).__name__}: {exc}"[:1000])
            return True
        with self.tx(write=True) as conn:
            self.jobs.finish(conn, job_id, "done")
        return True

    def _alive(self, job_id: int) -> bool:
        with self.tx(write=True) as conn:
            return self.jobs.beat(conn, job_id) == "running"

    def _reencode(self, job_id: int, model: str) -> None:
        with self.tx(write=False) as conn:
            items = self.jobs.pending_items(conn, job_id)
        if not items:
            return
        pool = self.workers_for(model)
        k = self.settings.jobs_chunk
        chunks = [items[i : i + k] for i in range(0, len(items), k)]
        if not self.use_ray:
            for chunk in chunks:
                if not self._alive(job_id):
                    return
                self._report(pool[0].run(job_id, chunk))
            return
        import ray

        queue = deque(chunks)
        idle = list(pool)
        in_flight: dict[Any, Any] = {}  # task ref -> its actor
        while queue or in_flight:
            while idle and queue:
                actor = idle.pop()
                in_flight[actor.run.remote(job_id, queue.popleft())] = actor
            done, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in done:
                idle.append(in_flight.pop(ref))
                self._report(ray.get(ref))
            if not self._alive(job_id):
                queue.clear()  # cancelled: the chunks in flight finish (their workers skip the job's items)

    def _report(self, results: list[ItemResult]) -> None:
        for r in results:
            if r.status == "failed":
                log.warning("item %d failed: %s", r.item, r.error)

    def _consolidate(self, job_id: int, spec: dict[str, Any]) -> None:
        with self.tx(write=True) as conn:
            if self.jobs.item_open(conn, job_id, consolidate.REGION_ITEM):
                n = consolidate.run(conn, self.store, self.jobs, job_id, spec, self.settings)
                log.info("job %d: %d crowd elements", job_id, n)


class RunnerThread:
    """The server's runner: a daemon thread that looks for runnable jobs every ``jobs_poll_s`` -- with
    ``jobs_runner_lock``, only while it holds that file's lock (one runner among a server's workers; when the
    holder exits, the kernel releases the lock and another worker's next poll takes it)."""

    def __init__(self, engine: Engine, settings: Settings) -> None:
        self.runner = Runner(engine, settings)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="priordrive-jobs", daemon=True)
        self._lock_fd: int | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.runner.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the lock: another worker's runner takes over
            self._lock_fd = None

    @property
    def holds_lock(self) -> bool:
        return self._lock_fd is not None

    def may_run(self) -> bool:
        """True when this runner runs jobs: no lock file is set, or it holds (or now takes) the file's lock."""
        path = self.runner.settings.jobs_runner_lock
        if path is None or self._lock_fd is not None:
            return True
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self._lock_fd = fd
        log.info("job runner %s holds %s: it runs the jobs", self.runner.name, path)
        return True

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if self.may_run():
                    self.runner.run_pending()
            except SQLAlchemyError as exc:  # a database outage: one line (as the API logs it), retried next poll
                log.warning("job runner: database unavailable: %s", str(exc).strip().splitlines()[:1])
            except Exception:  # noqa: BLE001 - the thread must outlive one bad poll
                log.exception("job runner poll failed")
            self._stop.wait(self.runner.settings.jobs_poll_s)
