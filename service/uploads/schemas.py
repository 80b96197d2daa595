"""Wire schemas of POST /v1/uploads."""

from __future__ import annotations

from datetime import UTC, datetime

from pydantic import AwareDatetime, Field, field_validator

from service.wire import TEXT_PATTERN, Finite, HdClass, Identifier, Point2, Pose, ShortId, Strict


class UploadElement(Strict):
    cls: HdClass = Field(alias="class", description="ped_crossing | divider | boundary")
    points: list[Point2] = Field(description="ego frame [x forward, y left] metres; ped crossings as rings")
    score: Finite | None = Field(default=None, ge=0.0, le=1.0)


class UploadIn(Strict):
    upload_id: Identifier = Field(description="idempotency key, unique per vehicle (other vehicles' ids are theirs)")
    vehicle_id: ShortId
    trip_id: ShortId
    timestamp: AwareDatetime = Field(
        description="RFC 3339 with a time zone; within limits.max_future_skew_s ahead of the server's clock and "
        "limits.max_timestamp_age_s behind it"
    )
    pose: Pose
    model: str = Field(min_length=1, max_length=128, pattern=TEXT_PATTERN, description="producing model")
    elements: list[UploadElement]

    @field_validator("timestamp")
    @classmethod
    def _utc(cls, v: datetime) -> datetime:
        # 0001-01-01T00:00:00+01:00 is a valid RFC 3339 time that has no UTC datetime.
        try:
            v.astimezone(UTC)
        except OverflowError:
            raise ValueError("timestamp is out of range in UTC") from None
        return v


class UploadOut(Strict):
    upload_id: str
    elements: int
    received_at: AwareDatetime
