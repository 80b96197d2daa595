"""Running the served models: priors for a pose from the store (the code of GET /v1/priors), the Predictor,
vectors back in the ego frame; optionally the answer kept as the vehicle's upload (POST /v1/uploads' rules).

Called from the inference pool's threads; each store access is its own unit of work (``tx``), so no
transaction stays open while the model runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from datetime import UTC, datetime
from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray
from sqlalchemy import Connection

from model.conventions import CLASS_IDS, HD_CLASSES, LAYER_CROWD, LAYER_HD, LAYER_LOCAL, LOCAL_MAX_MAPS, NUM_POINTS
from model.geometry import GeoPose, resample_polyline
from model.mapper.predictor import FrameInput, Predictor
from model.priors.vectors import PRIOR_ORDER, FramePriors
from service.errors import InvalidInput
from service.inference.schemas import EncodeIn, PredictOptions
from service.priors.service import PriorQuery, Viewer, gather, model_priors, prior_counts
from service.repositories import Store
from service.settings import Limits
from service.uploads.schemas import UploadIn
from service.uploads.service import put_sweep, store_upload

Transactions = Callable[..., AbstractContextManager[Connection]]
_DECIMALS = 3  # served to the millimetre, as GET /v1/priors
_SCORE_DECIMALS = 5


def _layers(predictor: Predictor, asked: list[str] | None, hd_mode: str, field: str = "/layers") -> frozenset[str]:
    layers = frozenset(predictor.layers if asked is None else asked)
    if LAYER_CROWD in layers and LAYER_LOCAL not in predictor.layers:
        raise InvalidInput(f"crowd is fed as a local map: model {predictor.name} takes none "
                           f"({', '.join(predictor.layers) or 'no priors'})", field=field)  # fmt: skip
    extra = layers - set(predictor.layers) - {LAYER_CROWD}
    if extra:
        raise InvalidInput(f"{', '.join(sorted(extra))} not among model {predictor.name}'s prior layers "
                           f"({', '.join(predictor.layers) or 'none'})", field=field)  # fmt: skip
    return layers - {LAYER_HD} if hd_mode == "off" else layers


def _query(
    predictor: Predictor, limits: Limits, pose: GeoPose, layers: frozenset[str], trip_id: str | None, viewer: Viewer
) -> PriorQuery:
    """The priors the model was trained with: its window, its local-map count and radius (else the defaults)."""
    radius = predictor.search_radius_m or limits.default_search_radius_m
    max_local = predictor.max_local_maps if predictor.max_local_maps is not None else limits.default_max_local
    return PriorQuery(pose, predictor.window, layers, NUM_POINTS, radius, max_local, trip_id, None, viewer)


def fetch_priors(
    tx: Transactions, store: Store, q: PriorQuery, now: datetime
) -> tuple[FramePriors | None, dict[str, Any]]:
    if not q.layers:
        return None, {"counts": {}, "local_uploads": []}
    with tx(write=False) as conn:
        g = gather(conn, store, q, now=now, causal_own_trip=True)
    return model_priors(g, q.layers), prior_counts(g, q.layers, q.viewer)


def elements_of(
    labels: NDArray[np.int64], scores: NDArray[np.float32], points: NDArray[np.float32]
) -> list[dict[str, Any]]:
    """Predicted vectors in the upload element shape (points to the millimetre)."""
    pts = np.round(points.astype(np.float64), _DECIMALS)
    return [{"class": HD_CLASSES[int(c)], "points": p.tolist(), "score": round(float(s), _SCORE_DECIMALS)}
            for c, s, p in zip(labels, scores, pts, strict=True)]  # fmt: skip


def predict(
    tx: Transactions, store: Store, limits: Limits, predictor: Predictor, opts: PredictOptions,
    sweep: NDArray[np.float32], viewer: Viewer, queued_s: float = 0.0,
) -> dict[str, Any]:  # fmt: skip
    t0 = time.perf_counter()
    now = opts.timestamp.astimezone(UTC) if opts.timestamp else datetime.now(UTC)
    pose = GeoPose(opts.pose.lat, opts.pose.lon, opts.pose.yaw)
    if opts.store:
        if viewer.vehicle_id is None:
            raise InvalidInput("store: only a vehicle key keeps its answers as uploads", field="/store")
        missing = [f for f, v in (("upload_id", opts.upload_id), ("trip_id", opts.trip_id)) if v is None]
        if missing:
            raise InvalidInput(f"store needs {' and '.join(missing)}", field=f"/{missing[0]}")
    q = _query(predictor, limits, pose, _layers(predictor, opts.layers, opts.hd_mode), opts.trip_id, viewer)
    priors, used = fetch_priors(tx, store, q, now)
    t1 = time.perf_counter()
    pred = predictor.predict([FrameInput(sweep, priors)])[0]
    t2 = time.perf_counter()
    elements = elements_of(pred.labels, pred.scores, pred.points)
    stored = None
    if opts.store:
        body = UploadIn.model_validate_json(orjson.dumps({
            "upload_id": opts.upload_id, "vehicle_id": viewer.vehicle_id, "trip_id": opts.trip_id,
            "timestamp": now.isoformat(), "pose": opts.pose.model_dump(), "model": predictor.model_id,
            "elements": elements,
        }, option=orjson.OPT_SERIALIZE_NUMPY))  # fmt: skip
        with tx(write=True) as conn:  # the upload and its sweep land together, or neither
            outcome = store_upload(conn, store, body, limits)
            assert viewer.vehicle_id is not None
            put_sweep(conn, store, outcome.row.upload_id, viewer.vehicle_id, sweep, limits)
        stored = {"upload_id": outcome.row.upload_id, "created": outcome.created}
    t3 = time.perf_counter()
    fed = min(len(priors), predictor.cfg.max_prior_vectors) if priors is not None else 0
    return {
        "model": predictor.model_id,
        "frame": {"x": "forward", "y": "left", "range_x": predictor.cfg.range_x, "range_y": predictor.cfg.range_y},
        "elements": elements,
        "priors": {**used, "fed": fed},
        "timing_ms": {k: round(v * 1e3, 2) for k, v in (("queue", queued_s), ("priors", t1 - t0),
                      ("inference", t2 - t1), ("store", t3 - t2), ("total", queued_s + t3 - t0))},
        "stored": stored,
    }  # fmt: skip


def _vectors_priors(body: EncodeIn) -> tuple[FramePriors, list[int]]:
    """Given vectors -> FramePriors in PRIOR_ORDER (a stable sort), resampled to P points; their input indices."""
    vecs = body.vectors or []
    rank = {name: i for i, name in enumerate(PRIOR_ORDER)}
    order = sorted(
        range(len(vecs)), key=lambda i: (rank[vecs[i].layer], vecs[i].local_index if vecs[i].layer == "local" else 0)
    )
    parts = []
    for i in order:
        v = vecs[i]
        pts = resample_polyline(np.asarray(v.points, dtype=np.float64), NUM_POINTS)
        with np.errstate(over="ignore", invalid="ignore"):  # the model reads float32: a value past it is refused
            if not np.isfinite(pts.astype(np.float32)).all():
                raise InvalidInput("a coordinate past float32's range (or a segment too long to resample)",
                                   field=f"/vectors/{i}/points")  # fmt: skip
        local = v.layer == LAYER_LOCAL
        if local and v.local_index >= LOCAL_MAX_MAPS:
            raise InvalidInput(f"local_index must be below {LOCAL_MAX_MAPS}", field=f"/vectors/{i}/local_index")
        parts.append(FramePriors.layer_of(v.layer, pts[None], np.array([CLASS_IDS[v.cls]]),
                                          v.local_index if local else -1,
                                          None if v.score is None else np.array([v.score]),
                                          v.age_days if local else None))  # fmt: skip
    return FramePriors.concat(parts), order


def encode(
    tx: Transactions, store: Store, limits: Limits, predictor: Predictor, body: EncodeIn, viewer: Viewer
) -> tuple[NDArray[np.float32], NDArray[np.float32] | None, list[int], dict[str, float]]:
    t0 = time.perf_counter()
    if (body.vectors is None) == (body.pose is None):
        raise InvalidInput("give either vectors or a pose", field="/vectors")
    if body.vectors is not None:
        if len(body.vectors) > limits.max_encode_vectors:
            raise InvalidInput(f"more than {limits.max_encode_vectors} vectors", field="/vectors")
        priors, index = _vectors_priors(body)
    else:
        assert body.pose is not None
        pose = GeoPose(body.pose.lat, body.pose.lon, body.pose.yaw)
        q = _query(predictor, limits, pose, _layers(predictor, body.layers, "latest"), body.trip_id, viewer)
        fetched, _ = fetch_priors(tx, store, q, datetime.now(UTC))
        priors = fetched if fetched is not None else FramePriors.empty()
        index = list(range(len(priors)))
    t1 = time.perf_counter()
    try:
        vec, pts = predictor.encode(priors, per_point=body.per_point)
    except ValueError as e:
        raise InvalidInput(str(e), field="/model") from None
    t2 = time.perf_counter()
    n = int(vec.shape[0])
    timing = {"priors": round((t1 - t0) * 1e3, 2), "encode": round((t2 - t1) * 1e3, 2)}
    return vec.numpy().astype(np.float32), None if pts is None else pts.numpy().astype(np.float32), index[:n], timing
