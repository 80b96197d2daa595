"""Wires metrics and request logs into an app: one call from service.app.create_app."""

from __future__ import annotations

from fastapi import FastAPI
from sqlalchemy import Engine

from service.observability.endpoints import router
from service.observability.metrics import instrument_engine
from service.observability.middleware import RequestObserver
from service.settings import Settings


def install(app: FastAPI, settings: Settings, engine: Engine) -> None:
    """Call after every other middleware: the observer must be the outermost layer."""
    instrument_engine(engine)
    if settings.metrics_port is None:
        # With a metrics port, `priordrive serve` exposes them there, without a key; the API does not.
        app.include_router(router)
    app.add_middleware(RequestObserver)
