"""Uploads: check limits the schema cannot know, move ego points to WGS84, store once."""

from __future__ import annotations

import hashlib
from datetime import UTC

import numpy as np
import orjson
from sqlalchemy import Connection

from model.geometry import Pose, ego_to_wgs84
from service.problems import Problem
from service.settings import Limits
from service.store import NewElement, NewUpload, Store, StoreConflict
from service.store.records import UploadOutcome
from service.uploads.schemas import UploadIn


def check_limits(body: UploadIn, limits: Limits) -> None:
    if body.timestamp.tzinfo is None:
        raise Problem(422, "Invalid request", "timestamp needs a time zone (e.g. 'Z')", field="/timestamp")
    if len(body.elements) > limits.max_elements_per_upload:
        raise Problem(422, "Invalid request", f"more than {limits.max_elements_per_upload} elements",
                      field="/elements")  # fmt: skip
    max_x = limits.upload_window_x_m + limits.upload_window_slack_m
    max_y = limits.upload_window_y_m + limits.upload_window_slack_m
    for i, el in enumerate(body.elements):
        n = len(el.points)
        if n < limits.min_points_per_element:
            raise Problem(422, "Invalid request", f"fewer than {limits.min_points_per_element} points",
                          field=f"/elements/{i}/points")  # fmt: skip
        if n > limits.max_points_per_element:
            raise Problem(422, "Invalid request", f"more than {limits.max_points_per_element} points",
                          field=f"/elements/{i}/points")  # fmt: skip
        pts = np.asarray(el.points)
        bad = np.flatnonzero((np.abs(pts[:, 0]) > max_x) | (np.abs(pts[:, 1]) > max_y))
        if len(bad):
            j = int(bad[0])
            raise Problem(
                422, "Invalid request",
                f"point {pts[j].tolist()} lies more than {limits.upload_window_slack_m} m outside the ego window "
                f"|x| <= {limits.upload_window_x_m}, |y| <= {limits.upload_window_y_m}",
                field=f"/elements/{i}/points/{j}",
            )  # fmt: skip


def body_hash(body: UploadIn) -> str:
    canonical = body.model_dump(mode="json", by_alias=True)
    return hashlib.sha256(orjson.dumps(canonical, option=orjson.OPT_SORT_KEYS)).hexdigest()


def to_new_upload(body: UploadIn) -> NewUpload:
    pose = Pose(body.pose.lat, body.pose.lon, body.pose.yaw)
    elements: list[NewElement] = []
    if body.elements:
        pts = [np.asarray(el.points, dtype=np.float64) for el in body.elements]
        flat = np.concatenate(pts)
        lon, lat = ego_to_wgs84(pose, flat[:, 0], flat[:, 1])
        lonlat = np.split(np.stack([lon, lat], axis=1), np.cumsum([len(p) for p in pts])[:-1])
        elements = [NewElement(el.cls, ll, el.score) for el, ll in zip(body.elements, lonlat, strict=True)]
    return NewUpload(
        upload_id=body.upload_id,
        vehicle_id=body.vehicle_id,
        trip_id=body.trip_id,
        ts=body.timestamp.astimezone(UTC),
        lat=pose.lat,
        lon=pose.lon,
        yaw=pose.yaw,
        model=body.model,
        body_hash=body_hash(body),
        elements=elements,
    )


def store_upload(store: Store, conn: Connection, body: UploadIn, limits: Limits) -> UploadOutcome:
    check_limits(body, limits)
    try:
        return store.put_upload(conn, to_new_upload(body))
    except StoreConflict as exc:
        raise Problem(409, "Conflict", str(exc), field="/upload_id") from exc
