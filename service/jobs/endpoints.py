from __future__ import annotations

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from sqlalchemy import Connection

from service.auth.keys import Role
from service.deps import Principal, ReadConn, WriteConn, require, state
from service.jobs import service
from service.jobs.schemas import JobIn, JobOut, JobsOut, JobState
from service.problems import FastJSON
from service.routing import json_body, openapi_body

router = APIRouter(prefix="/v1", tags=["jobs"])
_MAX_LISTED = 100


@router.post(
    "/jobs",
    status_code=201,
    response_model=JobOut,
    responses={200: {"model": JobOut, "description": "a job with this key exists: that job (the first submitted)"}},
    summary="Submit a batch job (ops): reencode a region's uploads with a served model, or consolidate its crowd layer",
    openapi_extra=openapi_body(JobIn),
)
def post_job(
    request: Request,
    _p: Principal = require(Role.OPS),
    body: JobIn = Depends(json_body(JobIn)),
    conn: Connection = WriteConn,
) -> Response:
    st = state(request)
    model = st.models.get(body.model, field="/model").name if body.kind == "reencode" else None
    job, created = service.submit(conn, st.store.jobs, body, st.settings.limits, model)
    return FastJSON(service.describe(conn, st.store.jobs, job), status_code=201 if created else 200)


@router.get("/jobs", response_model=JobsOut, summary="Jobs, newest first (ops)")
def list_jobs(
    request: Request,
    state_: JobState | None = Query(None, alias="state", description="only jobs in this state"),
    limit: int = Query(20, ge=1, le=_MAX_LISTED),
    _p: Principal = require(Role.OPS),
    conn: Connection = ReadConn,
) -> Response:
    jobs = state(request).store.jobs
    return FastJSON({"jobs": [service.describe(conn, jobs, j) for j in jobs.listed(conn, state_, limit)]})


@router.get("/jobs/{job_id}", response_model=JobOut, responses={404: {"description": "no such job"}},
            summary="A job: state, items done / total, errors, timings (ops)")  # fmt: skip
def get_job(
    request: Request,
    job_id: int = Path(ge=1, le=2**62),
    _p: Principal = require(Role.OPS),
    conn: Connection = ReadConn,
) -> Response:
    jobs = state(request).store.jobs
    return FastJSON(service.describe(conn, jobs, service.get(conn, jobs, job_id)))


@router.delete(
    "/jobs/{job_id}",
    response_model=JobOut,
    responses={404: {"description": "no such job"}, 409: {"description": "the job has finished"}},
    summary="Cancel a pending or running job (ops); items already written stay",
)
def delete_job(
    request: Request,
    job_id: int = Path(ge=1, le=2**62),
    _p: Principal = require(Role.OPS),
    conn: Connection = WriteConn,
) -> Response:
    jobs = state(request).store.jobs
    return FastJSON(service.describe(conn, jobs, service.cancel(conn, jobs, job_id)))
