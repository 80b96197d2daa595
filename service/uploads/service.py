"""Uploads: check limits the schema cannot know, move ego points to WGS84, store once."""

from __future__ import annotations

import hashlib
import zlib
from datetime import UTC, datetime, timedelta
from itertools import chain

import numpy as np
import orjson
from sqlalchemy import Connection

from model.conventions import NUM_POINTS
from model.geometry import GeoPose, ego_to_wgs84
from service.errors import Conflict, InvalidInput, NotFound, StoreFull
from service.repositories import Store
from service.settings import Limits
from service.store import NewElement, NewUpload, StoreConflict
from service.store.records import UploadOutcome
from service.uploads.schemas import UploadIn


def _points(body: UploadIn) -> tuple[np.ndarray, np.ndarray]:
    """All points of all elements as one (N, 2) array, and each element's point count."""
    counts = np.fromiter((len(el.points) for el in body.elements), dtype=np.intp, count=len(body.elements))
    # A flat float iterator: half the time of np.array over nested tuples (no shape discovery).
    coords = chain.from_iterable(chain.from_iterable(el.points for el in body.elements))
    flat = np.fromiter(coords, dtype=np.float64, count=2 * int(counts.sum())).reshape(-1, 2)
    return flat, counts


def check_timestamp(body: UploadIn, limits: Limits, now: datetime | None = None) -> None:
    """A frame time in the future would rank as the newest map for ever (negative ages pass ``max_age_s``)."""
    now = now or datetime.now(UTC)
    ts = body.timestamp.astimezone(UTC)
    if ts > now + timedelta(seconds=limits.max_future_skew_s):
        raise InvalidInput(f"timestamp {body.timestamp.isoformat()} is more than {limits.max_future_skew_s} s ahead "
                           "of the server's clock", field="/timestamp")  # fmt: skip
    if ts < now - timedelta(seconds=limits.max_timestamp_age_s):
        raise InvalidInput(f"timestamp {body.timestamp.isoformat()} is more than {limits.max_timestamp_age_s} s "
                           "old", field="/timestamp")  # fmt: skip


def check_limits(body: UploadIn, limits: Limits, flat: np.ndarray, counts: np.ndarray) -> None:
    if len(body.elements) > limits.max_elements_per_upload:
        raise InvalidInput(f"more than {limits.max_elements_per_upload} elements", field="/elements")
    if len(flat) > limits.max_vertices_per_upload:
        raise InvalidInput(f"{len(flat)} points in all, more than {limits.max_vertices_per_upload} per upload",
                           field="/elements")  # fmt: skip
    for i in np.flatnonzero((counts < limits.min_points_per_element) | (counts > limits.max_points_per_element))[:1]:
        few = counts[i] < limits.min_points_per_element
        msg = f"fewer than {limits.min_points_per_element}" if few else f"more than {limits.max_points_per_element}"
        raise InvalidInput(f"{msg} points", field=f"/elements/{i}/points")
    max_x = limits.upload_window_x_m + limits.upload_window_slack_m
    max_y = limits.upload_window_y_m + limits.upload_window_slack_m
    bad = np.flatnonzero((np.abs(flat[:, 0]) > max_x) | (np.abs(flat[:, 1]) > max_y))
    if len(bad):
        k = int(bad[0])
        i = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        j = k - int(np.cumsum(counts)[i - 1] if i else 0)
        raise InvalidInput(
            f"point {flat[k].tolist()} lies more than {limits.upload_window_slack_m} m outside the ego window "
            f"|x| <= {limits.upload_window_x_m}, |y| <= {limits.upload_window_y_m}",
            field=f"/elements/{i}/points/{j}",
        )  # fmt: skip
    _check_density(limits, flat, counts)


def _check_density(limits: Limits, flat: np.ndarray, counts: np.ndarray) -> None:
    """Past ``NUM_POINTS`` (a mapper's element), at most ``max_vertices_per_m`` points per metre of an element's
    length beyond its first two: a line that
    zigzags in place, or piles its points up, is refused (each of its pieces in a window costs a whole element)."""
    if not len(flat):
        return
    seg = np.hypot(*np.diff(flat, axis=0).T)  # (N-1,) lengths, including the jumps between elements
    ends = np.cumsum(counts)
    starts = ends - counts
    csum = np.concatenate([[0.0], np.cumsum(seg)])
    length = csum[ends - 1] - csum[starts]  # (E,) metres along each element
    # A mapper's element has NUM_POINTS points however short it is: the density bound starts above that.
    bad = np.flatnonzero((counts > NUM_POINTS) & (counts - 2 > limits.max_vertices_per_m * length))
    if len(bad):
        i = int(bad[0])
        raise InvalidInput(f"{int(counts[i])} points along {float(length[i]):.3g} m: more than "
                           f"{limits.max_vertices_per_m} points per metre", field=f"/elements/{i}/points")  # fmt: skip


def body_hash(body: UploadIn, flat: np.ndarray, counts: np.ndarray) -> str:
    """Hash of the parsed body (not its bytes): the same upload re-sent with other whitespace is the same."""
    head = body.model_dump(mode="json", exclude={"elements"})
    h = hashlib.sha256(orjson.dumps(head, option=orjson.OPT_SORT_KEYS))
    h.update(orjson.dumps([[el.cls, el.score] for el in body.elements]))
    h.update(counts.astype("<i8").tobytes())
    h.update(flat.astype("<f8").tobytes())
    return h.hexdigest()


def to_new_upload(body: UploadIn, flat: np.ndarray, counts: np.ndarray) -> NewUpload:
    pose = GeoPose(body.pose.lat, body.pose.lon, body.pose.yaw)
    elements: list[NewElement] = []
    if len(flat):
        lon, lat = ego_to_wgs84(pose, flat[:, 0], flat[:, 1])
        lonlat = np.split(np.stack([lon, lat], axis=1), np.cumsum(counts)[:-1])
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
        body_hash=body_hash(body, flat, counts),
        elements=elements,
    )


def store_upload(
    conn: Connection, store: Store, body: UploadIn, limits: Limits, now: datetime | None = None
) -> UploadOutcome:
    """``now``: the clock the timestamp is checked against (default the server's; a replay passes its log's)."""
    check_timestamp(body, limits, now)
    flat, counts = _points(body)
    check_limits(body, limits, flat, counts)
    try:
        return store.uploads.put_upload(conn, to_new_upload(body, flat, counts))
    except StoreConflict as exc:
        raise Conflict(str(exc), field="/upload_id") from exc


SWEEP_CODEC = "zlib-f32le"  # the (N, C) float32 array, little endian, row-major, zlib-compressed


def put_sweep(conn: Connection, store: Store, upload_id: str, vehicle_id: str, sweep: np.ndarray,
              limits: Limits) -> bool:  # fmt: skip
    """Attach a checked sweep to this vehicle's upload, compressed; True when stored now (False: the same one was)."""
    # Upload ids are the vehicle's own (another vehicle's upload of the same id is not observable): not found.
    row = store.uploads.get_upload(conn, vehicle_id, upload_id)
    if row is None:
        raise NotFound(f"no upload {upload_id!r} of vehicle {vehicle_id!r}", field="upload_id")
    raw = np.ascontiguousarray(sweep, dtype="<f4").tobytes()
    data = zlib.compress(raw, 6)
    count, total = store.uploads.sweep_stats(conn)
    if count >= limits.max_stored_sweeps or total + len(data) > limits.max_stored_sweep_bytes:
        raise StoreFull(f"the sweep store is full ({count} sweeps, {total} bytes; limits max_stored_sweeps, "
                        f"max_stored_sweep_bytes)", field="/")  # fmt: skip
    try:
        return store.uploads.put_sweep(conn, row.pk, int(sweep.shape[0]), int(sweep.shape[1]), SWEEP_CODEC, data,
                                       hashlib.sha256(raw).hexdigest())  # fmt: skip
    except StoreConflict as exc:
        raise Conflict(str(exc), field="upload_id") from exc


def get_sweep(conn: Connection, store: Store, upload_id: str, vehicle_id: str | None = None) -> np.ndarray:
    """An upload's sweep (ops); ``vehicle_id`` picks one when several vehicles used the id (else 409)."""
    if vehicle_id is not None:
        found = store.uploads.get_upload(conn, vehicle_id, upload_id)
        rows = [] if found is None else [found]
    else:
        rows = store.uploads.uploads_with_id(conn, upload_id)
        if len(rows) > 1:
            raise Conflict(f"{len(rows)} vehicles have an upload {upload_id!r}: give vehicle_id", field="vehicle_id")
    row = rows[0] if rows else None
    got = None if row is None else store.uploads.get_sweep(conn, row.pk)
    if got is None:
        raise NotFound(f"no sweep for upload {upload_id!r}", field="upload_id")
    n, c, codec, data = got
    if codec != SWEEP_CODEC:  # written by a newer server
        raise InvalidInput(f"sweep codec {codec!r} is unknown here", field="upload_id")
    return np.frombuffer(zlib.decompress(data), dtype="<f4").reshape(n, c).astype(np.float32)
