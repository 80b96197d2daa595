"""Service settings (pydantic-settings; environment variables with prefix ``PRIORDRIVE_``)."""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from model.conventions import (
    DEFAULT_WINDOW,
    LOCAL_MAX_MAPS,
    LOCAL_SEARCH_RADIUS_M,
    NUM_POINTS,
    WINDOW_SLACK_M,
)

DEFAULT_DB_URL = "sqlite:///./priordrive.db"


class Limits(BaseSettings):
    """Every limit the API enforces; published as numbers by GET /v1/capabilities."""

    model_config = SettingsConfigDict(env_prefix="PRIORDRIVE_LIMIT_")

    max_body_bytes: int = 4 * 1024 * 1024
    max_elements_per_upload: int = 500
    max_points_per_element: int = 1000
    min_points_per_element: int = 2
    upload_window_x_m: float = DEFAULT_WINDOW.range_x
    upload_window_y_m: float = DEFAULT_WINDOW.range_y
    upload_window_slack_m: float = WINDOW_SLACK_M
    max_range_x_m: float = 120.0
    max_range_y_m: float = 60.0
    default_range_x_m: float = DEFAULT_WINDOW.range_x
    default_range_y_m: float = DEFAULT_WINDOW.range_y
    default_points: int = NUM_POINTS
    min_points: int = 2
    max_points: int = 200
    default_search_radius_m: float = LOCAL_SEARCH_RADIUS_M
    max_search_radius_m: float = 50.0
    default_max_local: int = LOCAL_MAX_MAPS
    max_max_local: int = 20
    elements_default_limit: int = 100
    elements_max_limit: int = 10_000
    # Like the OpenStreetMap API's map call: refuse boxes over 0.25 square degrees.
    elements_max_bbox_deg2: float = 0.25
    max_id_length: int = 128


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PRIORDRIVE_", env_nested_delimiter="__")

    db: str = Field(default=DEFAULT_DB_URL, description="SQLAlchemy URL: sqlite:///file.db or postgresql+psycopg://...")
    # Where `priordrive serve` listens (its --host / --port / --workers override these).
    host: str = "127.0.0.1"
    port: int = 8000
    workers: int = Field(default=1, ge=1)
    # Key lookups are cached this long in each worker: a revoked key stops working within this time.
    key_cache_ttl_s: float = 30.0
    db_pool_size: int = 8
    # Hot standbys for GET endpoints (docs/scaling.md): comma-separated PostgreSQL URLs; writes, key lookups and
    # the fallback use `db`. A standby more than db_read_max_lag_s behind (or unreachable) is skipped and
    # GET /v1/health says degraded; each worker checks them every db_read_check_interval_s.
    db_read: str | None = Field(default=None, description="hot standby URLs for reads, comma-separated")
    db_read_max_lag_s: float = Field(default=5.0, gt=0)
    db_read_check_interval_s: float = Field(default=1.0, gt=0)
    # Observability (docs/api.md "Metrics and logs"): prometheus multiprocess folder (emptied at start; a
    # temporary one when unset), a separate unauthenticated metrics port (else GET /metrics for ops keys),
    # the request log's format.
    metrics_dir: str | None = None
    metrics_port: int | None = None
    log_format: Literal["json", "text"] = "json"
    limits: Limits = Field(default_factory=Limits)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
