"""The SQL of batch jobs: job rows and their items, the uploads a job works on, the optimized maps it writes.

An item's result and its ``done`` mark are written by one ``finish_item`` call in the caller's transaction;
the unique (job, upload) key of ``upload_maps`` makes a second write of the same item fail instead of landing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import orjson
from sqlalchemy import Connection, text

from service.store.dialect import Dialect, aware, box_params, now
from service.store.records import BBox, UploadRow
from service.uploads.repository import UPLOAD_COLS, upload_row

_JOB_COLS = "id, job_key, kind, spec, state, created_at, started_at, finished_at, heartbeat_at, runner, planned, error"
MAX_LISTED_ERRORS = 20


@dataclass(frozen=True)
class JobRow:
    id: int
    key: str
    kind: str
    spec: dict[str, Any]
    state: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None
    runner: str | None
    planned: bool
    error: str | None


@dataclass(frozen=True)
class JobProgress:
    total: int
    done: int
    failed: int
    mean_s: float | None
    errors: list[tuple[int, str]]


def _ts(v: Any) -> datetime | None:
    return None if v is None else aware(v)


def _job(r: Any) -> JobRow:
    return JobRow(int(r.id), r.job_key, r.kind, orjson.loads(r.spec), r.state, aware(r.created_at),
                  _ts(r.started_at), _ts(r.finished_at), _ts(r.heartbeat_at), r.runner, bool(r.planned),
                  r.error)  # fmt: skip


class JobRepository:
    def __init__(self, dialect: Dialect) -> None:
        self.dialect = dialect

    # ---- jobs --------------------------------------------------------------------------------------
    def create(self, conn: Connection, key: str, kind: str, spec: dict[str, Any]) -> tuple[JobRow, bool]:
        """The job of ``key``: made now (True), or the first one submitted with it (False)."""
        row = conn.execute(
            text("INSERT INTO jobs (job_key, kind, spec, state, created_at, planned) VALUES (:k, :kind, :spec, "
                 "'pending', :t, :f) ON CONFLICT (job_key) DO NOTHING RETURNING id"),
            {"k": key, "kind": kind, "spec": orjson.dumps(spec).decode(), "t": self.dialect.ts(now()), "f": False},
        ).first()  # fmt: skip
        job = self.by_key(conn, key)
        assert job is not None
        return job, row is not None

    def by_key(self, conn: Connection, key: str) -> JobRow | None:
        r = conn.execute(text(f"SELECT {_JOB_COLS} FROM jobs WHERE job_key = :k"), {"k": key}).first()
        return None if r is None else _job(r)

    def get(self, conn: Connection, job_id: int) -> JobRow | None:
        r = conn.execute(text(f"SELECT {_JOB_COLS} FROM jobs WHERE id = :id"), {"id": job_id}).first()
        return None if r is None else _job(r)

    def listed(self, conn: Connection, state: str | None, limit: int) -> list[JobRow]:
        where = " WHERE state = :s" if state else ""
        rows = conn.execute(text(f"SELECT {_JOB_COLS} FROM jobs{where} ORDER BY id DESC LIMIT :n"),
                            {"s": state, "n": limit}).all()  # fmt: skip
        return [_job(r) for r in rows]

    def runnable(self, conn: Connection, stale_before: datetime) -> list[int]:
        """Pending jobs, and running ones whose runner has not beaten since ``stale_before`` (killed), oldest first."""
        rows = conn.execute(
            text("SELECT id FROM jobs WHERE state = 'pending' OR (state = 'running' AND heartbeat_at < :stale) "
                 "ORDER BY id"), {"stale": self.dialect.ts(stale_before)},
        ).all()  # fmt: skip
        return [int(r.id) for r in rows]

    def claim(self, conn: Connection, job_id: int, runner: str, stale_before: datetime) -> bool:
        """Take the job if it is pending or orphaned (one runner wins)."""
        t = self.dialect.ts(now())
        res = conn.execute(
            text("UPDATE jobs SET state = 'running', runner = :r, heartbeat_at = :t, started_at = COALESCE(started_at, :t) "
                 "WHERE id = :id AND (state = 'pending' OR (state = 'running' AND heartbeat_at < :stale))"),
            {"r": runner, "t": t, "id": job_id, "stale": self.dialect.ts(stale_before)},
        )  # fmt: skip
        return res.rowcount == 1  # type: ignore[attr-defined,no-any-return]

    def beat(self, conn: Connection, job_id: int) -> str:
        """The runner is alive; the job's state (a cancel shows here)."""
        conn.execute(text("UPDATE jobs SET heartbeat_at = :t WHERE id = :id AND state = 'running'"),
                     {"t": self.dialect.ts(now()), "id": job_id})  # fmt: skip
        return str(conn.execute(text("SELECT state FROM jobs WHERE id = :id"), {"id": job_id}).scalar_one())

    def finish(self, conn: Connection, job_id: int, state: str, error: str | None = None) -> None:
        """A running job ends (a cancelled one stays cancelled)."""
        conn.execute(
            text("UPDATE jobs SET state = :s, finished_at = :t, error = :e WHERE id = :id AND state = 'running'"),
            {"s": state, "t": self.dialect.ts(now()), "e": error, "id": job_id},
        )

    def cancel(self, conn: Connection, job_id: int) -> bool:
        """Pending or running -> cancelled; False when it had finished."""
        res = conn.execute(
            text("UPDATE jobs SET state = 'cancelled', finished_at = :t WHERE id = :id AND state IN ('pending', 'running')"),
            {"t": self.dialect.ts(now()), "id": job_id},
        )  # fmt: skip
        return res.rowcount == 1  # type: ignore[attr-defined,no-any-return]

    # ---- items ---------------------------------------------------------------------------------------
    def plan(self, conn: Connection, job_id: int, items: Sequence[int]) -> None:
        """Write the job's items once (a resumed job keeps the list it had)."""
        if items:
            conn.execute(text("INSERT INTO job_items (job_id, item, state) VALUES (:j, :i, 'pending')"),
                         [{"j": job_id, "i": int(i)} for i in items])  # fmt: skip
        conn.execute(text("UPDATE jobs SET planned = :t WHERE id = :id"), {"t": True, "id": job_id})

    def pending_items(self, conn: Connection, job_id: int) -> list[int]:
        rows = conn.execute(text("SELECT item FROM job_items WHERE job_id = :j AND state = 'pending' ORDER BY item"),
                            {"j": job_id}).all()  # fmt: skip
        return [int(r.item) for r in rows]

    def item_open(self, conn: Connection, job_id: int, item: int) -> bool:
        """The item is still to do and its job is running (so a worker may write it)."""
        r = conn.execute(
            text("SELECT i.state AS s, j.state AS js FROM job_items i JOIN jobs j ON j.id = i.job_id "
                 "WHERE i.job_id = :j AND i.item = :i"), {"j": job_id, "i": item},
        ).first()  # fmt: skip
        return r is not None and r.s == "pending" and r.js == "running"

    def finish_item(self, conn: Connection, job_id: int, item: int, seconds: float, error: str | None = None) -> None:
        conn.execute(
            text("UPDATE job_items SET state = :s, error = :e, seconds = :sec, finished_at = :t "
                 "WHERE job_id = :j AND item = :i AND state = 'pending'"),
            {"s": "failed" if error else "done", "e": error, "sec": seconds, "t": self.dialect.ts(now()), "j": job_id,
             "i": item},
        )  # fmt: skip

    def progress(self, conn: Connection, job_id: int) -> JobProgress:
        r = conn.execute(
            text("SELECT COUNT(*) AS n, COALESCE(SUM(CASE WHEN state = 'done' THEN 1 ELSE 0 END), 0) AS d, "
                 "COALESCE(SUM(CASE WHEN state = 'failed' THEN 1 ELSE 0 END), 0) AS f, AVG(seconds) AS s "
                 "FROM job_items WHERE job_id = :j"), {"j": job_id},
        ).one()  # fmt: skip
        errs = conn.execute(
            text("SELECT item, error FROM job_items WHERE job_id = :j AND state = 'failed' ORDER BY item LIMIT :n"),
            {"j": job_id, "n": MAX_LISTED_ERRORS},
        ).all()
        mean = None if r.s is None else float(r.s)
        return JobProgress(int(r.n), int(r.d), int(r.f), mean, [(int(e.item), str(e.error)) for e in errs])

    # ---- the uploads a job works on ------------------------------------------------------------------
    def uploads_in(self, conn: Connection, box: BBox, since: datetime | None, with_sweep: bool) -> list[UploadRow]:
        """Uploads whose pose lies in ``box`` (frames from ``since`` on; only those with a kept sweep), by id."""
        frm, where = self.dialect.bbox_join("uploads", "u")
        sweep = " JOIN upload_sweeps s ON s.upload_pk = u.id" if with_sweep else ""
        age = " AND u.ts >= :since" if since is not None else ""
        cols = ", ".join(f"u.{c.strip()}" for c in UPLOAD_COLS.split(","))
        rows = conn.execute(text(f"SELECT {cols} FROM {frm}{sweep} WHERE {where}{age} ORDER BY u.id"),
                            {**box_params(box), "since": self.dialect.ts(since)}).all()  # fmt: skip
        return [upload_row(r) for r in rows]

    def upload_by_pk(self, conn: Connection, pk: int) -> UploadRow | None:
        r = conn.execute(text(f"SELECT {UPLOAD_COLS} FROM uploads WHERE id = :pk"), {"pk": pk}).first()
        return None if r is None else upload_row(r)

    def put_upload_map(self, conn: Connection, upload_pk: int, producer: str, job_id: int, geoms: bytes | None,
                       classes: list[str], scores: list[float]) -> int:  # fmt: skip
        """The upload's next optimized map version (1 + the newest); its version number."""
        version = int(conn.execute(text("SELECT COALESCE(MAX(version), 0) + 1 FROM upload_maps WHERE upload_pk = :u"),
                                   {"u": upload_pk}).scalar_one())  # fmt: skip
        conn.execute(
            text("INSERT INTO upload_maps (upload_pk, version, producer, job_id, created_at, element_count, geoms, "
                 "classes, scores) VALUES (:u, :v, :p, :j, :t, :n, :g, :c, :s)"),
            {"u": upload_pk, "v": version, "p": producer, "j": job_id, "t": self.dialect.ts(now()), "n": len(classes),
             "g": geoms, "c": orjson.dumps(classes).decode(), "s": orjson.dumps(scores).decode()},
        )  # fmt: skip
        return version

    def upload_map_counts(self, conn: Connection, job_id: int) -> dict[int, int]:
        """Optimized maps this job wrote, per upload (a test of "never twice")."""
        rows = conn.execute(text("SELECT upload_pk, COUNT(*) AS n FROM upload_maps WHERE job_id = :j GROUP BY upload_pk"),
                            {"j": job_id}).all()  # fmt: skip
        return {int(r.upload_pk): int(r.n) for r in rows}
