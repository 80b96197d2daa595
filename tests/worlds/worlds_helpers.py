"""Helpers for the map-world tests: hand-made worlds (the real-data fixture is in conftest.py)."""

from __future__ import annotations

from typing import Any

import numpy as np

from model.worlds.world import MapWorld, WorldMeta

ORIGIN = (49.0, 8.4)
META = WorldMeta(name="handmade", source="test", licence="test", version="1")


def make_world(items: list[tuple[str, str, Any, dict[str, Any]]], origin: tuple[float, float] = ORIGIN) -> MapWorld:
    return MapWorld.from_xy(META, origin, [(la, c, np.asarray(xy, dtype=float), a) for la, c, xy, a in items])


def line(*pts: tuple[float, float]) -> np.ndarray:
    return np.asarray(pts, dtype=float)


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return line((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))
