"""``reencode``: the served mapper re-run over stored uploads that have a sweep, with the priors the store holds
now (never the upload's own trip), each result written as the upload's next cloud-optimized map.

Items are upload row ids. ``ReencodeWorker`` loads its model once and works on chunks of items; it is a Ray actor
in the runner (service/jobs/runner.py) and a plain object in process (``priordrive jobs run --no-ray``, the
benchmark's baseline): the same code either way. Each item is one unit of work that writes the map and marks the
item done, or neither.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import partial
from typing import Any

import numpy as np
from sqlalchemy import Connection
from sqlalchemy.exc import IntegrityError

from model.conventions import HD_CLASSES
from model.geometry import GeoPose, ego_to_wgs84
from model.mapper.predictor import FrameInput, Predictor
from service.inference.service import _layers, _query
from service.jobs.repository import JobRepository
from service.jobs.service import regions
from service.priors.service import Viewer, gather, model_priors
from service.repositories import Store
from service.settings import Limits
from service.store.engine import make_engine, unit_of_work
from service.store.geometry import encode_multiline
from service.uploads.service import SWEEP_CODEC

KIND = "reencode"
_SCORE_DECIMALS = 5
_OPS = Viewer(None, 0, b"")  # a job sees every vehicle's uploads as ops do


def plan(conn: Connection, jobs: JobRepository, spec: dict[str, Any]) -> list[int]:
    """The uploads of the region with a kept sweep (frames from ``since`` on)."""
    since = None if spec.get("since") is None else datetime.fromisoformat(spec["since"])
    pks: set[int] = set()
    for box in regions(spec):
        pks |= {u.pk for u in jobs.uploads_in(conn, box, since, with_sweep=True)}
    return sorted(pks)


@dataclass(frozen=True)
class ItemResult:
    item: int
    status: str  # done | failed | skipped (already done, or the job is no longer running)
    seconds: float
    error: str | None = None


class ReencodeWorker:
    """One model load; items of one job at a time. Opens its own engine on ``db_url`` (a Ray worker is a process)."""

    def __init__(self, db_url: str, model: str, limits: dict[str, Any] | None = None, threads: int | None = None):
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
        self.engine = make_engine(db_url)
        self.store = Store(self.engine.dialect.name)
        self.jobs = JobRepository(self.store.dialect)
        self.limits = Limits(**(limits or {}))
        self.predictor = Predictor.load(model)
        self.tx = partial(unit_of_work, self.engine)

    def ready(self) -> str:
        return self.predictor.model_id

    def run(self, job_id: int, items: list[int]) -> list[ItemResult]:
        out = []
        for item in items:
            t0 = time.perf_counter()
            try:
                status = self._one(job_id, item, t0)
                out.append(ItemResult(item, status, time.perf_counter() - t0))
            except IntegrityError:  # another worker wrote this item's map first (unique job + upload)
                out.append(ItemResult(item, "skipped", time.perf_counter() - t0))
            except Exception as exc:  # noqa: BLE001 - one bad upload fails its item, not the job
                err = f"{type(exc).__name__}: {exc}"[:500]
                with self.tx(write=True) as conn:
                    self.jobs.finish_item(conn, job_id, item, time.perf_counter() - t0, err)
                out.append(ItemResult(item, "failed", time.perf_counter() - t0, err))
        return out

    def _one(self, job_id: int, item: int, t0: float) -> str:
        with self.tx(write=False) as conn:
            if not self.jobs.item_open(conn, job_id, item):
                return "skipped"
            row = self.jobs.upload_by_pk(conn, item)
            sweep = self.store.uploads.get_sweep(conn, item)
        if row is None or sweep is None:
            raise LookupError(f"upload {item} or its sweep is gone")
        n, c, codec, data = sweep
        if codec != SWEEP_CODEC:
            raise ValueError(f"sweep codec {codec!r} is unknown here")
        points = np.frombuffer(zlib.decompress(data), dtype="<f4").reshape(n, c).astype(np.float32)
        p = self.predictor
        pose = GeoPose(row.lat, row.lon, row.yaw)
        q = _query(p, self.limits, pose, _layers(p, None, "latest"), row.trip_id, _OPS)
        priors = None
        if q.layers:
            with self.tx(write=False) as conn:
                g = gather(conn, self.store, q, self.limits, now=datetime.now(UTC), skip_own_trip=True)
            priors = model_priors(g, q.layers)
        pred = p.predict([FrameInput(points, priors)])[0]
        lines = []
        for pts in pred.points.astype(np.float64):  # (P, 2) ego metres -> lon/lat at the upload's pose
            lon, lat = ego_to_wgs84(pose, pts[:, 0], pts[:, 1])
            lines.append(np.stack([lon, lat], axis=1))
        wkb, _ = encode_multiline(lines)
        classes = [HD_CLASSES[int(k)] for k in pred.labels]
        scores = [round(float(s), _SCORE_DECIMALS) for s in pred.scores]
        with self.tx(write=True) as conn:  # the map and the done mark together, or neither
            if not self.jobs.item_open(conn, job_id, item):
                return "skipped"
            self.jobs.put_upload_map(conn, item, p.model_id, job_id, wkb, classes, scores)
            self.jobs.finish_item(conn, job_id, item, time.perf_counter() - t0)
        return "done"

    def close(self) -> None:
        self.engine.dispose()
