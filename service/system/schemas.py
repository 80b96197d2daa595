"""Wire schemas of GET /v1/health and GET /v1/capabilities."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

# A read standby's state (service/store/replicas.py); reads use only "ok" ones.
ReplicaState = Literal["unknown", "ok", "lagging", "paused", "unreachable", "not_standby"]


class ReplicaOut(BaseModel):
    replica: int  # position in PRIORDRIVE_DB_READ
    host: str
    state: ReplicaState
    lag_s: float | None  # at least this far behind the primary
    lag_bytes: int | None  # WAL bytes not yet replayed
    checked_s_ago: float | None
    error: str | None


class HealthOut(BaseModel):
    status: Literal["ok", "degraded"]
    database: str
    replicas: list[ReplicaOut]  # empty without PRIORDRIVE_DB_READ


class FrameInfo(BaseModel):
    x: str
    y: str
    units: str
    pose_yaw: str


class ClassInfo(BaseModel):
    hd: list[str]
    all: list[str]


class SweepsInfo(BaseModel):
    stored: int
    bytes: int


class CapabilitiesOut(BaseModel):
    api: str
    limits: dict[str, float]
    classes: ClassInfo
    layers: list[str] = Field(description="the layers GET /v1/priors (layers=) and GET /v1/elements (layer=) take")
    points_per_element: int
    frame: FrameInfo
    sweeps: SweepsInfo | None  # null while the database is unreachable
