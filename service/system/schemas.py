"""Wire schemas of GET /v1/health and GET /v1/capabilities."""

from __future__ import annotations

from pydantic import BaseModel


class HealthOut(BaseModel):
    status: str
    database: str


class FrameInfo(BaseModel):
    x: str
    y: str
    units: str
    pose_yaw: str


class ClassInfo(BaseModel):
    hd: list[str]
    all: list[str]


class CapabilitiesOut(BaseModel):
    api: str
    limits: dict[str, float]
    classes: ClassInfo
    layers: list[str]
    points_per_element: int
    frame: FrameInfo
