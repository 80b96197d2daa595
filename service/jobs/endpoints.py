from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from sqlalchemy import Connection

from service.auth.keys import Role
from service.deps import ReadConn, UnitOfWorkRoute, WriteConn, require, state
from service.jobs import service
from service.jobs.schemas import JobIn, JobOut, JobsOut, JobState
from service.problems import FastJSON
from service.routing import created_answer, created_or_found, json_body, openapi_body

# Every jobs endpoint is for ops: the role is checked once for the router, before any body or parameter.
router = APIRouter(prefix="/v1", tags=["jobs"], dependencies=[require(Role.OPS)], route_class=UnitOfWorkRoute)
_MAX_LISTED = 100
JobId = Annotated[int, Path(ge=1, le=2**62)]


@router.post(
    "/jobs",
    **created_or_found(JobOut, "a job with this key exists: that job (the first submitted)"),
    summary="Submit a batch job (ops): reencode a region's uploads with a served model, or consolidate its crowd layer",
    openapi_extra=openapi_body(JobIn),
)
def post_job(
    request: Request,
    body: JobIn = Depends(json_body(JobIn)),
    conn: Connection = WriteConn,
) -> Response:
    st = state(request)
    model = st.models.get(body.model, field="/model").name if body.kind == "reencode" else None
    job, created = service.submit(conn, st.store.jobs, body, st.settings.limits, model)
    return created_answer(service.describe(conn, st.store.jobs, job), created)


@router.get("/jobs", response_model=JobsOut, summary="Jobs, newest first (ops)")
def list_jobs(
    request: Request,
    state_: JobState | None = Query(None, alias="state", description="only jobs in this state"),
    limit: int = Query(20, ge=1, le=_MAX_LISTED),
    conn: Connection = ReadConn,
) -> Response:
    jobs = state(request).store.jobs
    return FastJSON({"jobs": [service.describe(conn, jobs, j) for j in jobs.listed(conn, state_, limit)]})


@router.get("/jobs/{job_id}", response_model=JobOut, responses={404: {"description": "no such job"}},
            summary="A job: state, items done / total, errors, timings (ops)")  # fmt: skip
def get_job(request: Request, job_id: JobId, conn: Connection = ReadConn) -> Response:
    jobs = state(request).store.jobs
    return FastJSON(service.describe(conn, jobs, service.get(conn, jobs, job_id)))


@router.delete(
    "/jobs/{job_id}",
    response_model=JobOut,
    responses={404: {"description": "no such job"}, 409: {"description": "the job has finished"}},
    summary="Cancel a pending or running job (ops); items already written stay",
)
def delete_job(request: Request, job_id: JobId, conn: Connection = WriteConn) -> Response:
    jobs = state(request).store.jobs
    return FastJSON(service.describe(conn, jobs, service.cancel(conn, jobs, job_id)))
