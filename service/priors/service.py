"""Fused priors for a pose: SD + latest HD map versions + nearby earlier uploads, all in the query's ego frame."""

from __future__ import annotations

import hashlib
import hmac
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import orjson
from sqlalchemy import Connection

from model.conventions import (
    CLASS_IDS,
    LAYER_CROWD,
    LAYER_HD,
    LAYER_LOCAL,
    LAYER_SD,
    RING_CLASSES,
    SECONDS_PER_DAY,
    Window,
)
from model.geometry import GeoPose, clip_elements, lines_to_ego, lonlat_bbox_of_window, wgs84_to_ego
from model.geometry.frames import metres_to_degrees_lat, metres_to_degrees_lon
from model.priors import retrieval
from model.priors.vectors import FramePriors, ordered_layers
from model.priors.window import resample_groups
from service.repositories import Store
from service.settings import Limits
from service.store import BBox, ElementRow, UploadRow
from service.store.geometry import decode_lines

# Coordinates are served to the millimetre.
_DECIMALS = 3


@dataclass(frozen=True)
class PriorQuery:
    pose: GeoPose
    window: Window
    layers: frozenset[str]
    points: int
    search_radius_m: float
    max_local: int
    trip_id: str | None
    max_age_s: float | None
    viewer: Viewer = field(default_factory=lambda: Viewer(None, 0, b""))


@dataclass(frozen=True)
class Viewer:
    """Who asks. A vehicle (``vehicle_id`` set) sees its own uploads' ids and, for other vehicles' uploads,
    opaque ids: stable for this key, unlinkable across keys. Researchers and ops (``vehicle_id`` None) see all."""

    vehicle_id: str | None
    key_id: int
    secret: bytes

    def ids(self, u: UploadRow) -> tuple[str, str, str]:
        """(upload_id, vehicle_id, trip_id) as this viewer may see them."""
        if self.vehicle_id is None or u.vehicle_id == self.vehicle_id:
            return u.upload_id, u.vehicle_id, u.trip_id
        return (self._opaque("u", u.vehicle_id, u.upload_id), self._opaque("v", u.vehicle_id),
                self._opaque("t", u.vehicle_id, u.trip_id))  # fmt: skip

    def _opaque(self, kind: str, *parts: str) -> str:
        msg = "\x00".join((str(self.key_id), kind, *parts)).encode()
        return f"{kind}-{hmac.new(self.secret, msg, hashlib.sha256).hexdigest()[:16]}"


def rank_uploads(
    pose: GeoPose,
    others: list[UploadRow],
    same: list[UploadRow],
    radius_m: float,
    max_local: int,
    max_per_vehicle: int | None = None,
    own_same: bool = False,
) -> list[tuple[UploadRow, float]]:
    """The paper's retrieval (``model.priors.retrieval.rank_local``, the one implementation): other trips
    nearest first (at equal distance the newest upload), then the same trip latest first, within the radius. With
    ``max_per_vehicle``, a vehicle's maps past that many are passed over (one vehicle with many trip ids at
    the query point cannot fill every slot); PriorBench ranks without it. ``own_same``: the same-trip maps
    are the caller's own (a vehicle's query), exempt from that cap."""
    cands = others + same
    if not cands:
        return []
    x, y = wgs84_to_ego(pose, [u.lon for u in cands], [u.lat for u in cands])
    ranked = retrieval.rank_local(
        (0.0, 0.0),
        same[0].trip_id if same else None,
        np.stack([x, y], axis=1),
        [u.trip_id for u in cands],
        [u.ts.timestamp() for u in cands],
        radius_m=radius_m,
        max_maps=len(cands) if max_per_vehicle is not None else max_local,
        tiebreak=[-u.pk for u in cands],  # at equal distance the newest upload first
    )
    out: list[tuple[UploadRow, float]] = []
    taken: dict[str, int] = {}
    for i, d in zip(ranked.index, ranked.distance, strict=True):
        u = cands[i]
        if max_per_vehicle is not None and not (own_same and i >= len(others)):
            if taken.get(u.vehicle_id, 0) >= max_per_vehicle:
                continue
            taken[u.vehicle_id] = taken.get(u.vehicle_id, 0) + 1
        out.append((u, float(d)))
        if len(out) >= max_local:
            break
    return out


def _precut(ego: list[np.ndarray], rows: list[Any], window: Window, limits: Limits, points: int) -> bool:
    """Bound the clipping work before it is done (in place): a piece inside the window starts at an element's
    first vertex or at a segment that enters it, i.e. has an end outside and a bounding box meeting the window.
    Counting those per element (numpy, linear in vertices) bounds each element's pieces from above; an element
    is cut at the vertex where its group (map layer, or local map) or the whole answer runs out of pieces, and
    the rest of the group is dropped. Without it a zigzag upload costs GEOS ~100k pieces (2.5 s) to clip.
    True if anything was cut."""
    if not ego:
        return False
    counts = np.fromiter((len(e) for e in ego), dtype=np.intp, count=len(ego))
    flat = np.concatenate(ego) if counts.sum() else np.zeros((0, 2))
    rx, ry = window.range_x, window.range_y
    inside = (np.abs(flat[:, 0]) <= rx) & (np.abs(flat[:, 1]) <= ry)  # (N,)
    a, b = flat[:-1], flat[1:]  # (N-1, 2) segments, including the jumps between elements
    meets = (
        (np.minimum(a[:, 0], b[:, 0]) <= rx) & (np.maximum(a[:, 0], b[:, 0]) >= -rx)
        & (np.minimum(a[:, 1], b[:, 1]) <= ry) & (np.maximum(a[:, 1], b[:, 1]) >= -ry)
    )  # fmt: skip
    enters = np.concatenate([[0], np.cumsum(~(inside[:-1] & inside[1:]) & meets)])  # (N,) entering segments so far
    starts = np.cumsum(counts) - counts
    budget = max(limits.max_answer_points // points, 0)
    used: dict[Any, int] = {}
    cut = False
    for i, (row, n) in enumerate(zip(rows, counts.tolist(), strict=True)):
        if n == 0:
            continue
        local = row.upload_pk is not None
        group = ("local", row.upload_pk) if local else ("map", row.layer)
        cap = limits.max_answer_elements_per_local_map if local else limits.max_answer_elements_per_layer
        room = min(cap - used.get(group, 0), budget)
        s0 = int(starts[i])
        upper = int(enters[s0 + n - 1] - enters[s0]) + 1  # pieces of this element, at most
        if room <= 0:
            ego[i] = ego[i][:0]
            cut = True
            continue
        if upper > room:
            cut = True
            if row.cls in RING_CLASSES:  # a ring cut open is no ring: leave it out
                ego[i] = ego[i][:0]
                continue
            # The first vertex after which `room` entering segments have been passed.
            k = int(np.searchsorted(enters[s0 : s0 + n] - enters[s0], room, side="left"))
            ego[i] = ego[i][: max(k, 1)]
            upper = room
        used[group] = used.get(group, 0) + upper
        budget -= upper
    return cut


def _cap_parts(rows: list[Any], clipped: list[list[np.ndarray]], limits: Limits, points: int) -> bool:
    """Bound the answer in place, before any resampling: at most ``max_answer_elements_per_layer`` pieces per
    map layer, ``max_answer_elements_per_local_map`` per local map, and ``max_answer_points`` points in all
    (map layers first, then local maps in rank order). A line that leaves and re-enters the window is one piece
    per stay, so a zigzag upload would otherwise answer thousands of elements. True if anything was cut."""
    budget = max(limits.max_answer_points // points, 0)
    per_group: dict[Any, int] = {}
    cut = False
    for row, parts in zip(rows, clipped, strict=True):
        if not parts:
            continue
        group = ("local", row.upload_pk) if row.upload_pk is not None else ("map", row.layer)
        cap = limits.max_answer_elements_per_local_map if row.upload_pk is not None else (
            limits.max_answer_elements_per_layer)  # fmt: skip
        keep = min(len(parts), cap - per_group.get(group, 0), budget)
        if keep < len(parts):
            cut = True
            del parts[max(keep, 0) :]
        per_group[group] = per_group.get(group, 0) + len(parts)
        budget -= len(parts)
    return cut


def answer_bytes(answer: dict[str, Any], max_bytes: int) -> bytes:
    """The answer as JSON, at most ``max_bytes``: when over (long attributes, many pieces), every element list
    is cut by the overshoot and ``truncated`` is set, until it fits."""
    body = orjson.dumps(answer, option=orjson.OPT_SERIALIZE_NUMPY)
    layers = answer["layers"]
    for _ in range(8):  # each round keeps about max_bytes / size of every list: it fits in a round or two
        if len(body) <= max_bytes:
            return body
        keep = max_bytes / len(body) * 0.9
        lists = [layers[n] for n in (LAYER_SD, LAYER_HD, LAYER_CROWD) if n in layers]
        lists += [m["elements"] for m in layers.get(LAYER_LOCAL, [])]
        for lst in lists:
            del lst[int(len(lst) * keep) :]
        answer["truncated"] = True
        body = orjson.dumps(answer, option=orjson.OPT_SERIALIZE_NUMPY)
    for name in layers:
        layers[name] = []
    return orjson.dumps(answer, option=orjson.OPT_SERIALIZE_NUMPY)


@dataclass
class Gathered:
    """A pose's priors as fetched and bounded, before they become a wire document or the model's input."""

    now: datetime
    picked: list[tuple[UploadRow, float]]  # local maps, in retrieval order, with their distances
    owners: list[ElementRow]  # the stored element of each part
    parts: np.ndarray  # (M, P, 2) float64 ego frame metres, clipped to the window and resampled
    truncated: bool  # a bound of the answer cut something
    served: dict[int, tuple[int, str]] = field(default_factory=dict)  # upload pk -> (map version, producer)


def gather(
    conn: Connection,
    store: Store,
    q: PriorQuery,
    limits: Limits | None = None,
    now: datetime | None = None,
    causal_own_trip: bool = False,
    skip_own_trip: bool = False,
) -> Gathered:
    """Map layers and the ranked local maps around ``q.pose``, in its ego frame, bounded, clipped and resampled.
    ``causal_own_trip``: maps of the caller's own trip only from strictly before ``now`` (a frame at time
    ``now`` being mapped: not its own answer, as PriorBench's retrieval). ``skip_own_trip``: none of the caller's
    own trip (a stored upload re-encoded: never its own trip's maps)."""
    limits = limits or Limits()
    now = now or datetime.now(UTC)
    pose, window = q.pose, q.window

    map_layers = [name for name in (LAYER_SD, LAYER_HD, LAYER_CROWD) if name in q.layers]
    map_rows = (
        store.maps.map_elements(conn, BBox(*lonlat_bbox_of_window(pose, window)), map_layers) if map_layers else []
    )

    picked: list[tuple[UploadRow, float]] = []
    local_rows: list[ElementRow] = []
    served: dict[int, tuple[int, str]] = {}
    if LAYER_LOCAL in q.layers and q.max_local > 0:
        r = q.search_radius_m * 1.01 + 0.01
        dlat = metres_to_degrees_lat(r)
        dlon = metres_to_degrees_lon(r, pose.lat)
        box = BBox(pose.lon - dlon, pose.lat - dlat, pose.lon + dlon, pose.lat + dlat)
        min_ts = now - timedelta(seconds=q.max_age_s) if q.max_age_s is not None else None
        lon_scale = math.cos(math.radians(pose.lat))
        per_vehicle = limits.max_local_per_vehicle
        others, same = store.uploads.nearby_uploads(
            conn, box, pose.lon, pose.lat, lon_scale, q.trip_id, min_ts, limit=2 * q.max_local + 4,
            per_vehicle=per_vehicle, vehicle_id=q.viewer.vehicle_id,
        )  # fmt: skip
        if skip_own_trip:
            same = []
        elif causal_own_trip:
            same = [u for u in same if u.ts < now]
        picked = rank_uploads(pose, others, same, q.search_radius_m, q.max_local, per_vehicle,
                            own_same=q.viewer.vehicle_id is not None)  # fmt: skip
        local_rows, served = store.uploads.served_maps(conn, [u.pk for u, _ in picked])

    rows = list(map_rows) + list(local_rows)
    ego = lines_to_ego(pose, decode_lines([r.wkb for r in rows]))
    truncated = _precut(ego, rows, window, limits, q.points)
    clipped = clip_elements(ego, [r.cls in RING_CLASSES for r in rows], window)
    truncated = _cap_parts(rows, clipped, limits, q.points) or truncated

    owners = [row for row, parts in zip(rows, clipped, strict=True) for _ in parts]
    flat = [p for parts in clipped for p in parts]
    groups = [(LAYER_LOCAL, r.upload_pk) if r.upload_pk is not None else (r.layer, None) for r in owners]
    resampled = resample_groups(flat, groups, q.points)  # per layer / local map, as PriorBench resamples them
    return Gathered(now, picked, owners, resampled, truncated, served)


def fused_priors(conn: Connection, store: Store, q: PriorQuery, limits: Limits | None = None) -> dict[str, Any]:
    """The GET /v1/priors document of a pose."""
    g = gather(conn, store, q, limits)
    now, pose, window, picked, owners, truncated = g.now, q.pose, q.window, g.picked, g.owners, g.truncated
    layers: dict[str, list[Any]] = {
        name: [] for name in (LAYER_SD, LAYER_HD, LAYER_LOCAL, LAYER_CROWD) if name in q.layers
    }
    # Kept as numpy: orjson serializes (contiguous) arrays natively, far faster than lists of floats.
    resampled = np.round(g.parts, _DECIMALS)
    by_upload: dict[int, list[dict[str, Any]]] = {u.pk: [] for u, _ in picked}
    for row, pts in zip(owners, resampled, strict=True):
        if row.upload_pk is not None:
            by_upload[row.upload_pk].append({"class": row.cls, "points": pts, "score": row.score})
        else:
            el: dict[str, Any] = {"class": row.cls, "points": pts, "source": row.source, "version": row.version}
            if row.attributes:
                el["attributes"] = row.attributes
            layers[row.layer].append(el)
    if LAYER_LOCAL in layers:
        local = []
        for u, d in picked:
            upload_id, vehicle_id, trip_id = q.viewer.ids(u)
            version, producer = g.served.get(u.pk, (0, u.model))
            local.append({
                "upload_id": upload_id, "vehicle_id": vehicle_id, "trip_id": trip_id, "model": u.model,
                "version": version, "producer": producer,
                "distance_m": round(d, _DECIMALS), "age_s": round((now - u.ts).total_seconds(), 3),
                "elements": by_upload[u.pk],
            })  # fmt: skip
        layers[LAYER_LOCAL] = local
    return {
        "pose": {"lat": pose.lat, "lon": pose.lon, "yaw": pose.yaw},
        "frame": {
            "x": "forward",
            "y": "left",
            "range_x": window.range_x,
            "range_y": window.range_y,
            "points": q.points,
        },  # fmt: skip
        "layers": layers,
        "truncated": truncated,
    }


def _scores(rows: list[ElementRow]) -> np.ndarray:
    """Elements' scores as the model takes them: an imported map's elements (no score) count as sure."""
    return np.array([1.0 if r.score is None else float(r.score) for r in rows])


def _crowd_map(g: Gathered) -> FramePriors | None:
    """The gathered crowd layer as one local map (rank 0): its elements' mean scores, aged by its newest
    ``last_seen``; None without crowd elements."""
    idx = [i for i, r in enumerate(g.owners) if r.upload_pk is None and r.layer == LAYER_CROWD]
    if not idx:
        return None
    rows = [g.owners[i] for i in idx]
    seen = [datetime.fromisoformat(str(a["last_seen"])) for a in (r.attributes or {} for r in rows) if "last_seen" in a]
    age = (g.now - max(seen)).total_seconds() / SECONDS_PER_DAY if seen else 0.0
    cls = np.array([CLASS_IDS[r.cls] for r in rows], dtype=np.int64)
    return FramePriors.layer_of(LAYER_LOCAL, g.parts[idx], cls, 0, _scores(rows), age)


def model_priors(g: Gathered, layers: frozenset[str]) -> FramePriors:
    """The gathered priors as the model's input (``model.priors.packing``'s one path): ``PRIOR_ORDER``, local
    maps by retrieval rank with their scores and ages (days before ``g.now``); coordinates unrounded. With
    ``crowd`` in ``layers`` the crowd layer is the nearest local map (rank 0; the uploads' maps follow it):
    a consensus of many vehicles' maps of the place, for a model that takes local maps."""
    crowd = _crowd_map(g) if LAYER_CROWD in layers else None
    first = 0 if crowd is None else 1
    rank = {u.pk: first + k for k, (u, _) in enumerate(g.picked)}
    ts = {u.pk: u.ts for u, _ in g.picked}
    parts: list[FramePriors] = []
    for layer in ordered_layers(sorted(layers - {LAYER_CROWD})):
        if layer == LAYER_LOCAL:
            if crowd is not None:
                parts.append(crowd)
            for u, _ in g.picked:
                idx = [i for i, r in enumerate(g.owners) if r.upload_pk == u.pk]
                age = (g.now - ts[u.pk]).total_seconds() / SECONDS_PER_DAY
                parts.append(FramePriors.layer_of(layer, g.parts[idx], np.array([CLASS_IDS[g.owners[i].cls] for i in idx]),
                                                  rank[u.pk], _scores([g.owners[i] for i in idx]), age))  # fmt: skip
        else:
            idx = [i for i, r in enumerate(g.owners) if r.upload_pk is None and r.layer == layer]
            parts.append(FramePriors.layer_of(layer, g.parts[idx], np.array([CLASS_IDS[g.owners[i].cls] for i in idx],
                                                                            dtype=np.int64)))  # fmt: skip
    return FramePriors.concat(parts, int(g.parts.shape[1]))


def prior_counts(g: Gathered, layers: frozenset[str], viewer: Viewer) -> dict[str, Any]:
    """What a prediction used: element counts per layer and the local maps' upload ids (retrieval order) as
    ``viewer`` may see them."""
    out: dict[str, Any] = {name: 0 for name in ordered_layers(sorted(layers - {LAYER_CROWD}))}
    if LAYER_CROWD in layers:
        out[LAYER_CROWD] = 0
    for r in g.owners:
        out[LAYER_LOCAL if r.upload_pk is not None else r.layer] += 1
    return {"counts": out, "local_uploads": [viewer.ids(u)[0] for u, _ in g.picked]}
