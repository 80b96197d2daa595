"""The FastAPI application factory."""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import torch
from fastapi import FastAPI

from service import problems
from service.auth.keys import KeyCache
from service.bodylimit import BodyLimit
from service.deadline import Deadline
from service.deps import AppState
from service.elements.endpoints import router as elements_router
from service.inference.endpoints import router as inference_router
from service.inference.pool import InferencePool
from service.inference.registry import ModelRegistry
from service.jobs.endpoints import router as jobs_router
from service.maps.endpoints import router as maps_router
from service.observability.install import install as install_observability
from service.observability.metrics import instrument_engine
from service.priors.endpoints import router as priors_router
from service.repositories import Store
from service.routing import openapi_document
from service.settings import Settings, get_settings
from service.store import make_engine, upgrade_schema
from service.store.engine import DbTimeouts, is_sqlite
from service.store.replicas import Databases, read_urls
from service.system.endpoints import router as system_router
from service.uploads.endpoints import router as uploads_router
from service.viewer import install as install_viewer

DESCRIPTION = """Crowd-sourced vector map priors for online HD mapping (PriorDrive).

Vehicles upload their online local maps (ego frame); anyone with a key gets the fused SD / HD / local priors
for a pose in its own ego frame (x forward, y left, metres). Errors are RFC 9457 problem+json naming the field.
Auth: `Authorization: Bearer <key>` (roles vehicle, researcher, ops)."""


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    if is_sqlite(settings.db):
        # The embedded default creates or upgrades its schema on start; PostGIS uses `priordrive db upgrade`.
        upgrade_schema(settings.db)
    t = settings.timeouts
    engine = make_engine(settings.db, settings.db_pool_size, DbTimeouts(t.db_connect_s, t.db_statement_s, t.db_pool_s))
    databases = Databases(engine, read_urls(settings.db_read), settings.db_read_max_lag_s,
                          settings.db_read_check_interval_s, settings.db_pool_size)  # fmt: skip
    torch.set_num_threads(settings.torch_threads)
    models = ModelRegistry.load(settings.models)  # once per worker; WeightsError: the worker does not start
    pool = InferencePool(settings.inference_workers, settings.inference_queue, settings.torch_threads)
    jobs_thread = None
    if settings.jobs_runner:
        from service.jobs.runner import RunnerThread

        jobs_thread = RunnerThread(make_engine(settings.db, 2), settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        databases.start()  # the standbys' monitor (no-op without PRIORDRIVE_DB_READ)
        if jobs_thread is not None:
            jobs_thread.start()
        yield
        if jobs_thread is not None:
            jobs_thread.stop()
        pool.shutdown()
        databases.dispose()
        engine.dispose()

    app = FastAPI(title="PriorDrive prior service", version="1", description=DESCRIPTION, lifespan=lifespan)
    app.state.priordrive = AppState(settings, engine, databases, Store(engine.dialect.name),
                                    KeyCache(settings.key_cache_ttl_s), models, pool)  # fmt: skip
    problems.install(app, settings.timeouts.retry_after_s)
    for router in (
        uploads_router,
        priors_router,
        elements_router,
        maps_router,
        system_router,
        inference_router,
        jobs_router,
    ):
        app.include_router(router)
    install_viewer(app)
    app.add_middleware(BodyLimit, max_bytes=settings.limits.max_body_bytes, read_timeout_s=t.body_read_s,
                       sweep_bytes=settings.limits.max_sweep_body_bytes,
                       sweep_paths=("/v1/predict", "/v1/uploads/"))  # fmt: skip
    # Outside the body limit: the deadline also covers a body that is read slowly (that one gets 408 first).
    app.add_middleware(Deadline, seconds=t.request_s, retry_after_s=t.retry_after_s,
                       per_path={"/v1/health": t.health_s + 0.15})  # fmt: skip
    install_observability(app, settings, engine)  # last: the outermost middleware
    for standby in databases.standbys:
        instrument_engine(standby.engine)
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = openapi_document(generate(), settings.limits)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def app_from_env() -> FastAPI:
    """Entry point for uvicorn workers (``--factory``): settings come from PRIORDRIVE_* variables."""
    app = create_app(Settings())
    # The worker's start-up objects (imports, weights, the app: ~270k) live as long as it does; frozen, they
    # are left out of every later full collection, which otherwise walks them all (~0.1 s inside a request).
    gc.collect()
    gc.freeze()
    return app
