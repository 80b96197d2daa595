"""Builders for request bodies and records used across tests."""

from __future__ import annotations

from typing import Any


def upload_body(
    upload_id: str = "veh42-trip7-000123",
    vehicle_id: str = "veh42",
    trip_id: str = "trip7",
    lat: float = 47.14,
    lon: float = 9.52,
    yaw: float = 0.3,
    timestamp: str = "2026-12-12T10:00:00Z",
    elements: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    if elements is None:
        elements = [{"class": "divider", "points": [[5.0, -2.0], [25.0, -2.1]], "score": 0.91}]
    return {
        "upload_id": upload_id, "vehicle_id": vehicle_id, "trip_id": trip_id, "timestamp": timestamp,
        "pose": {"lat": lat, "lon": lon, "yaw": yaw}, "model": "priordrive-lidar-v1", "elements": elements,
    }  # fmt: skip


def table_counts(live: Any) -> dict[str, int]:
    """Stored uploads, and stored elements: imported rows plus the parts of every upload's geometry, as the
    live server's requests see them."""
    from sqlalchemy import text

    parts = "ST_NumGeometries(geoms)" if live.backend.name == "postgis" else "json_array_length(classes)"
    with live.tx(write=False) as c:
        uploads = int(c.execute(text("SELECT COUNT(*) FROM uploads")).scalar_one())
        local = int(c.execute(text(f"SELECT COALESCE(SUM({parts}), 0) FROM uploads")).scalar_one())
        imported = int(c.execute(text("SELECT COUNT(*) FROM elements")).scalar_one())
    return {"uploads": uploads, "elements": imported + local}
