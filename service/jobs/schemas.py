"""Wire schemas of the batch jobs (POST /v1/jobs, GET /v1/jobs[/{id}], DELETE /v1/jobs/{id})."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Literal

from pydantic import AwareDatetime, BaseModel, Field, field_validator

from service.wire import TEXT_PATTERN, Finite, Identifier, Strict

JobKind = Literal["reencode", "consolidate"]
JobState = Literal["pending", "running", "done", "failed", "cancelled"]
TILE_PATTERN = r"^[0-9]{1,2}/[0-9]{1,7}/[0-9]{1,7}$"


class JobIn(Strict):
    kind: JobKind = Field(description="reencode: re-run a served mapper over the region's stored uploads that "
                          "have a sweep; consolidate: rebuild the crowd consensus layer of the region")  # fmt: skip
    bbox: list[Finite] | None = Field(
        default=None, min_length=4, max_length=4, description="[min_lon, min_lat, max_lon, max_lat], WGS84 degrees"
    )
    tiles: list[str] | None = Field(default=None, min_length=1, max_length=64,
                                    description="web-mercator tiles 'z/x/y' (reencode; instead of bbox)")  # fmt: skip
    model: str | None = Field(default=None, min_length=1, max_length=128, pattern=TEXT_PATTERN,
                              description="reencode: a served model's name (GET /v1/models; default: the server's "
                              "default model)")  # fmt: skip
    since: AwareDatetime | None = Field(default=None, description="reencode: only uploads with frames from then on")
    key: Identifier | None = Field(
        default=None,
        description="the job's idempotency key (default: the job's content): the same key again returns the first "
        "job, whatever its state; give a new key (e.g. a lap number) to run the same region again",
    )

    @field_validator("since")
    @classmethod
    def _utc(cls, v: datetime | None) -> datetime | None:
        # 0001-01-01T00:00:00+01:00 is a valid RFC 3339 time with no UTC datetime: 422 here, not a 500 later.
        try:
            return None if v is None else v.astimezone(UTC)
        except OverflowError:
            raise ValueError("since is out of range in UTC") from None


class JobTimings(BaseModel):
    created_at: AwareDatetime
    started_at: AwareDatetime | None = None
    finished_at: AwareDatetime | None = None
    heartbeat_at: AwareDatetime | None = None
    run_s: float | None = Field(None, description="from start to finish (or to now, while running)")
    item_s_mean: float | None = Field(None, description="mean seconds per finished item")


class JobError(BaseModel):
    item: int = Field(description="the item (an upload's row id for reencode; 0: the region)")
    error: str


class JobOut(BaseModel):
    id: int
    key: str
    kind: JobKind
    state: JobState
    spec: dict[str, object] = Field(description="the job as submitted (model resolved)")
    items_total: int | None = Field(None, description="known once the runner has listed the items")
    items_done: int
    items_failed: int
    errors: list[JobError] = Field(description="the first failed items")
    error: str | None = Field(None, description="why the job failed as a whole")
    timings: JobTimings


class JobsOut(BaseModel):
    jobs: list[JobOut]
