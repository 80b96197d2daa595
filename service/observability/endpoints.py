"""GET /metrics: the Prometheus text exposition, for ops keys (or on its own port: PRIORDRIVE_METRICS_PORT)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from starlette.concurrency import run_in_threadpool

from service.auth.keys import Role
from service.deps import Principal, require
from service.observability.metrics import CONTENT_TYPE, exposition

router = APIRouter(tags=["system"])


@router.get("/metrics", summary="Prometheus metrics of all workers (ops)", response_class=Response,
            responses={200: {"content": {"text/plain": {}}}})  # fmt: skip
async def metrics(_principal: Principal = require(Role.OPS)) -> Response:
    # Multiprocess mode reads every worker's files: off the event loop.
    return Response(await run_in_threadpool(exposition), media_type=CONTENT_TYPE)
