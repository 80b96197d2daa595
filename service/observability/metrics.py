"""Prometheus metrics of the service (prometheus-client), correct across uvicorn workers.

Multi-worker: `priordrive serve` points ``PROMETHEUS_MULTIPROC_DIR`` at ``PRIORDRIVE_METRICS_DIR`` (or a fresh
temporary folder), emptied at start, BEFORE any worker imports prometheus-client: every worker then writes its
samples to memory-mapped files there and any worker's ``/metrics`` (or the separate metrics port) sums them.
A process that never sets it (the in-thread test server, an embedding app) keeps them in its own memory.

Only counters and histograms are used: they sum across processes without a per-process mode.
"""

from __future__ import annotations

import os
import re
import time
from typing import Any

from prometheus_client import CONTENT_TYPE_LATEST, REGISTRY, CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.multiprocess import MultiProcessCollector
from sqlalchemy import Engine, event

from service.observability.serving import MULTIPROC_ENV

CONTENT_TYPE = CONTENT_TYPE_LATEST
# Requests that matched no route share one label: paths never become labels (unbounded cardinality).
UNMATCHED = "unmatched"

_LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
# Body sizes from 64 B to 16 MiB in steps of 4x (the body cap is 4 MiB by default).
_SIZE_BUCKETS = tuple(float(64 * 4**i) for i in range(10))
_QUERY_BUCKETS = (0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0)

REQUESTS = Counter("priordrive_http_requests", "HTTP requests by route template and status",
                   ["method", "route", "status"])  # fmt: skip
LATENCY = Histogram("priordrive_http_request_duration_seconds", "HTTP request latency by route template and status",
                    ["method", "route", "status"], buckets=_LATENCY_BUCKETS)  # fmt: skip
REQUEST_BYTES = Histogram("priordrive_http_request_size_bytes", "HTTP request body bytes by route template",
                          ["method", "route"], buckets=_SIZE_BUCKETS)  # fmt: skip
RESPONSE_BYTES = Histogram("priordrive_http_response_size_bytes", "HTTP response body bytes by route template",
                           ["method", "route", "status"], buckets=_SIZE_BUCKETS)  # fmt: skip
QUERY_SECONDS = Histogram("priordrive_store_query_duration_seconds",
                          "Store SQL statement time by operation (first keyword and first table)",
                          ["operation"], buckets=_QUERY_BUCKETS)  # fmt: skip
UPLOADS = Counter("priordrive_uploads", "Vehicle uploads received, by outcome (created | duplicate)", ["outcome"])
ELEMENTS_INGESTED = Counter("priordrive_elements_ingested", "Elements stored through the API, by layer", ["layer"])
AUTH_FAILURES = Counter("priordrive_auth_failures", "Refused requests by reason", ["reason"])
# Only with PRIORDRIVE_DB_READ: where each read unit of work ran (standby | primary_own_write: the caller's write
# was not replayed yet | primary_no_standby: none ok | primary_pinned: key lookups).
DB_READS = Counter("priordrive_db_reads", "Reads with hot standbys configured, by where they ran", ["target"])


def registry() -> CollectorRegistry:
    """The registry to expose: all workers' files in multiprocess mode, else this process's metrics."""
    if os.environ.get(MULTIPROC_ENV):
        reg = CollectorRegistry()
        MultiProcessCollector(reg)
        return reg
    return REGISTRY


def exposition() -> bytes:
    return generate_latest(registry())


def observe_request(method: str, route: str, status: int, seconds: float, req_bytes: int, resp_bytes: int) -> None:
    s = str(status)
    REQUESTS.labels(method, route, s).inc()
    LATENCY.labels(method, route, s).observe(seconds)
    REQUEST_BYTES.labels(method, route).observe(req_bytes)
    RESPONSE_BYTES.labels(method, route, s).observe(resp_bytes)


def observe_upload(created: bool, elements: int, layer: str) -> None:
    UPLOADS.labels("created" if created else "duplicate").inc()
    if created:
        ELEMENTS_INGESTED.labels(layer).inc(elements)


def observe_import(layer: str, elements: int, imported: bool) -> None:
    if imported:
        ELEMENTS_INGESTED.labels(layer).inc(elements)


def observe_db_read(target: str) -> None:
    DB_READS.labels(target).inc()


def observe_auth_failure(reason: str) -> None:
    AUTH_FAILURES.labels(reason).inc()


_VERB = re.compile(r"^\s*(\w+)", re.ASCII)
_TABLE = re.compile(r"\b(?:FROM|INTO|UPDATE|TABLE)\s+\"?(\w+)", re.IGNORECASE | re.ASCII)


def operation(statement: str) -> str:
    """``"select elements"``-like label of a SQL text: bounded (keywords x table names), never the parameters."""
    verb = _VERB.match(statement)
    table = _TABLE.search(statement)
    return f"{verb.group(1).lower() if verb else 'other'} {table.group(1).lower() if table else '-'}"


_START = "priordrive_query_start"


def instrument_engine(engine: Engine) -> None:
    """Time every statement the engine's connections run (cursor level: the driver's round trip included)."""

    @event.listens_for(engine, "before_cursor_execute")
    def _before(conn: Any, cursor: Any, statement: str, params: Any, context: Any, executemany: bool) -> None:
        conn.info.setdefault(_START, []).append(time.perf_counter())

    @event.listens_for(engine, "after_cursor_execute")
    def _after(conn: Any, cursor: Any, statement: str, params: Any, context: Any, executemany: bool) -> None:
        starts = conn.info.get(_START)
        if starts:
            QUERY_SECONDS.labels(operation(statement)).observe(time.perf_counter() - starts.pop())

    @event.listens_for(engine, "handle_error")
    def _failed(ctx: Any) -> None:
        # A failed statement is timed too; its start must not be left for the next statement to pop.
        conn = ctx.connection
        starts = conn.info.get(_START) if conn is not None else None
        if starts:
            QUERY_SECONDS.labels(operation(ctx.statement or "")).observe(time.perf_counter() - starts.pop())
