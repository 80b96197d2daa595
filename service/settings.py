"""Service settings (pydantic-settings; environment variables with prefix ``PRIORDRIVE_``)."""

from __future__ import annotations

import secrets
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
    # What one upload may hold, for its 60 m x 30 m ego window: a real online map has tens of elements of
    # 20 points (MapTR: 50 queries x 20 points = 1,000 vertices); these leave twice that, not 400 x 1,000. The
    # vertex cap is what bounds a priors answer's work (20 local maps x 2,000 vertices to transform and clip).
    max_elements_per_upload: int = 100
    max_points_per_element: int = 1000
    min_points_per_element: int = 2
    max_vertices_per_upload: int = 2000
    # Vertices per metre of an element's length (beyond its first two): 5 = one every 20 cm.
    max_vertices_per_m: float = 5.0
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
    # Frame timestamps: at most this far in the future (clock skew) and this far in the past.
    max_future_skew_s: float = 300.0
    max_timestamp_age_s: float = 10 * 365 * 24 * 3600.0  # 10 years: logs replayed late are fine, 1970 is not
    # Local priors: at most this many of the k maps from any one vehicle (one vehicle cannot fill the slots).
    max_local_per_vehicle: int = 1
    # Every GET /v1/priors answer is bounded, whatever was uploaded or imported there: elements per SD / HD
    # layer, elements per local map, points in the whole answer, bytes of the answer (then `truncated`).
    max_answer_elements_per_layer: int = 2000
    max_answer_elements_per_local_map: int = 200
    max_answer_points: int = 40_000
    max_answer_bytes: int = 1_000_000

    # POST /v1/predict, /v1/encode and sweeps: points per sweep, body bytes of those endpoints (a 5-column float32
    # sweep is 20 bytes a point), vectors per /v1/encode call, stored sweeps (compressed bytes each).
    max_sweep_points: int = 300_000
    max_sweep_body_bytes: int = 8 * 1024 * 1024
    max_encode_vectors: int = 512
    max_stored_sweeps: int = 100_000
    max_stored_sweep_bytes: int = 20 * 1024**3


class Timeouts(BaseSettings):
    """How long the service waits on a client or the database before it answers (seconds)."""

    model_config = SettingsConfigDict(env_prefix="PRIORDRIVE_TIMEOUT_")

    # A request body that has not fully arrived in this time is answered 408 (slow or stalled clients).
    body_read_s: float = 10.0
    # Any request not answered in this time gets 503 + Retry-After (a hung database); health has its own.
    request_s: float = 10.0
    health_s: float = 0.8
    # PostgreSQL: connecting (libpq connect_timeout, whole seconds), one statement (server side), waiting for a
    # pooled connection, and an idle transaction.
    db_connect_s: int = 2
    db_statement_s: float = 5.0
    db_pool_s: float = 2.0
    retry_after_s: int = 5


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
    timeouts: Timeouts = Field(default_factory=Timeouts)
    # Key of the opaque ids a vehicle sees for other vehicles' uploads (HMAC-SHA256); `priordrive serve` sets one
    # for all its workers when unset, else each process draws its own (ids then differ between processes).
    opaque_id_key: str = Field(default_factory=lambda: secrets.token_hex(16))
    # Inference (POST /v1/predict, /v1/encode): the models each worker loads once (shipped names under weights/
    # or checkpoint folders; the first is the default), torch's CPU threads, the pool's threads and how many
    # more requests may wait for them before a 503 with Retry-After.
    models: list[str] = Field(default_factory=lambda: ["priordrive"])
    torch_threads: int = Field(default=1, ge=1)
    inference_workers: int = Field(default=1, ge=1)
    inference_queue: int = Field(default=4, ge=0)

    # Batch jobs (service/jobs/, POST /v1/jobs): the runner thread of a server (`priordrive serve` turns it on;
    # else `priordrive jobs run`), how often it looks for pending jobs, after how long without a heartbeat a
    # running job counts as orphaned (its runner killed) and is taken over, uploads per Ray task.
    jobs_runner: bool = False
    jobs_poll_s: float = Field(default=2.0, gt=0)
    jobs_stale_s: float = Field(default=120.0, ge=0)
    jobs_chunk: int = Field(default=4, ge=1)
    # A lock file: of the runner threads configured with the same file (on one host), only the one holding its lock
    # runs jobs -- `priordrive serve` gives its workers one, so N workers make one runner and at most one local
    # Ray, not N. Unset: every runner thread polls (claims stay atomic either way).
    jobs_runner_lock: str | None = None
    # Ray: a cluster's address (`auto`: the one `ray start` made on this host; unset: a private local one is
    # started, lazily, when the first reencode job runs), the CPUs a local one may use (this box has 2),
    # re-encoding actors per job (one model load each).
    ray_address: str | None = None
    ray_num_cpus: int | None = Field(default=2, ge=1)
    ray_workers: int = Field(default=1, ge=1)
    # The crowd consensus layer (model/priors/consensus.py, `consolidate` jobs): Chamfer distance to match
    # elements of different maps, distinct vehicles an element needs, a vehicle's weight cap, recency half-life.
    crowd_match_m: float = Field(default=1.5, gt=0)
    crowd_min_vehicles: int = Field(default=2, ge=1)
    crowd_vehicle_weight_cap: float = Field(default=1.0, gt=0)
    crowd_half_life_days: float = Field(default=30.0, gt=0)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
