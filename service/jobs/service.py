"""Jobs as the API and the CLI see them: submit (checked, keyed), read with progress, list, cancel."""

from __future__ import annotations

import hashlib
import math
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import Connection

from service.errors import Conflict, InvalidInput, NotFound
from service.jobs.repository import JobRepository, JobRow
from service.jobs.schemas import JobIn
from service.settings import Limits
from service.store.records import BBox

# Web-mercator's latitude bound (tiles 'z/x/y' cover +-85.0511 degrees).
_MERCATOR_MAX_LAT = math.degrees(math.atan(math.sinh(math.pi)))
_MAX_ZOOM = 24


def tile_bbox(tile: str, field: str) -> BBox:
    """The WGS84 box of a web-mercator tile 'z/x/y'."""
    try:
        z, x, y = (int(p) for p in tile.split("/"))
    except ValueError:
        raise InvalidInput(f"tile {tile!r} is not 'z/x/y'", field=field) from None
    n = 2**z
    if not (0 <= z <= _MAX_ZOOM and 0 <= x < n and 0 <= y < n):
        raise InvalidInput(f"tile {tile!r}: zoom 0..{_MAX_ZOOM}, x and y in [0, 2^z)", field=field)

    def lat(t: int) -> float:
        return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * t / n))))

    return BBox(x / n * 360.0 - 180.0, lat(y + 1), (x + 1) / n * 360.0 - 180.0, lat(y))


def regions(spec: dict[str, Any]) -> list[BBox]:
    """The boxes a (checked) job spec covers."""
    if spec.get("bbox") is not None:
        return [BBox(*spec["bbox"])]
    return [tile_bbox(t, f"/tiles/{i}") for i, t in enumerate(spec.get("tiles") or [])]


def check_spec(body: JobIn, limits: Limits, model: str | None) -> dict[str, Any]:
    """The job as it will be run (``model``: the resolved model name for reencode), or InvalidInput naming the
    field. A region is a bbox (or, for reencode, tiles) no larger than GET /v1/elements allows."""
    if (body.bbox is None) == (body.tiles is None):
        raise InvalidInput("give exactly one of bbox and tiles", field="/bbox")
    if body.kind == "consolidate":
        if body.tiles is not None:
            raise InvalidInput("consolidate takes a bbox", field="/tiles")
        for name in ("model", "since"):
            if getattr(body, name) is not None:
                raise InvalidInput(f"consolidate takes no {name}", field=f"/{name}")
    if body.bbox is not None:
        x0, y0, x1, y1 = body.bbox
        if not (-180 <= x0 < x1 <= 180):
            raise InvalidInput("bbox longitudes: -180 <= min_lon < max_lon <= 180", field="/bbox")
        if not (-90 <= y0 < y1 <= 90):
            raise InvalidInput("bbox latitudes: -90 <= min_lat < max_lat <= 90", field="/bbox")
    boxes = [BBox(*body.bbox)] if body.bbox is not None else [tile_bbox(t, f"/tiles/{i}")
                                                               for i, t in enumerate(body.tiles or [])]  # fmt: skip
    area = sum(b.area_deg2 for b in boxes)
    if area > limits.elements_max_bbox_deg2:
        raise InvalidInput(f"the region covers {area:.3g} square degrees, more than "
                           f"{limits.elements_max_bbox_deg2} (limits.elements_max_bbox_deg2)",
                           field="/bbox" if body.bbox is not None else "/tiles")  # fmt: skip
    spec: dict[str, Any] = {"kind": body.kind}
    spec |= {"bbox": list(body.bbox)} if body.bbox is not None else {"tiles": list(body.tiles or [])}
    if body.kind == "reencode":
        spec["model"] = model
        spec["since"] = None if body.since is None else body.since.astimezone(UTC).isoformat()
    return spec


def job_key(spec: dict[str, Any], key: str | None) -> str:
    """A job's key: the client's (scoped by kind), else the job's content."""
    raw = orjson.dumps({"kind": spec["kind"], "key": key}) if key else orjson.dumps(spec, option=orjson.OPT_SORT_KEYS)
    return hashlib.sha256(raw).hexdigest()


def submit(conn: Connection, jobs: JobRepository, body: JobIn, limits: Limits,
           model: str | None) -> tuple[JobRow, bool]:  # fmt: skip
    spec = check_spec(body, limits, model)
    if body.key:
        spec["key"] = body.key
    job, created = jobs.create(conn, job_key(spec, body.key), body.kind, spec)
    if not created and job.spec != spec:  # a key names one job: as an upload id names one body
        raise Conflict(f"job key {body.key!r} names job {job.id}, which is another job", field="/key")
    return job, created


def get(conn: Connection, jobs: JobRepository, job_id: int) -> JobRow:
    job = jobs.get(conn, job_id)
    if job is None:
        raise NotFound(f"no job {job_id}", field="job_id")
    return job


def cancel(conn: Connection, jobs: JobRepository, job_id: int) -> JobRow:
    job = get(conn, jobs, job_id)
    if not jobs.cancel(conn, job_id):
        raise Conflict(f"job {job_id} is {job.state}: only a pending or running job can be cancelled", field="job_id")
    return get(conn, jobs, job_id)


def describe(conn: Connection, jobs: JobRepository, job: JobRow) -> dict[str, Any]:
    """The wire form of a job (JobOut): state, items done / total, errors, timings."""
    p = jobs.progress(conn, job.id)
    end = job.finished_at or (datetime.now(UTC) if job.state == "running" else None)
    run_s = None if job.started_at is None or end is None else round((end - job.started_at).total_seconds(), 3)
    iso = {k: None if v is None else v.isoformat() for k, v in (
        ("created_at", job.created_at), ("started_at", job.started_at), ("finished_at", job.finished_at),
        ("heartbeat_at", job.heartbeat_at))}  # fmt: skip
    return {
        "id": job.id, "key": job.key, "kind": job.kind, "state": job.state, "spec": job.spec,
        "items_total": p.total if job.planned else None, "items_done": p.done, "items_failed": p.failed,
        "errors": [{"item": i, "error": e} for i, e in p.errors], "error": job.error,
        "timings": {**iso, "run_s": run_s, "item_s_mean": None if p.mean_s is None else round(p.mean_s, 4)},
    }  # fmt: skip
