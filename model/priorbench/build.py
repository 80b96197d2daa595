"""Build a PriorBench dataset: trips through real maps, one frame per pose, shards + manifest (docs/priorbench.md).

Per frame: the simulated LiDAR sweep, the pose, trip and time, the ground truth (resampled targets and the
clipped lines the evaluator resamples), the SD prior and the HD-EX prior in both modes (cut from the layers' WGS84
records the way the service cuts a stored layer: ``model.priors.window.MapLayer``), the frame's own online
map from the predictor (the STAND-IN predictor until the mapper exists) and the local-prior retrieval keys:
the frames whose maps a vehicle at this frame retrieves (the paper's rules, ``model.priorbench.retrieval``).
The loader (``model.priorbench.loader``) assembles the packed priors from these.

Every draw is keyed by (seed, names) through :func:`model.priorbench.common.rng_for`, and nothing reads the
clock, so the same seed and sources give byte-identical shards.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from model.conventions import (
    CLASS_IDS,
    HD_CLASSES,
    LAYER_HD,
    LAYER_SD,
    LOCAL_MAX_MAPS,
    NUM_POINTS,
)
from model.priorbench.common import Vectors, rng_for
from model.priorbench.config import (
    FORMAT,
    FORMAT_VERSION,
    HDEX_OUTDATED,
    HDEX_PAPER,
    MANIFEST,
    BenchBuildError,
    BuildConfig,
    WorldSpec,
)
from model.priorbench.lidar import SweepAt, accumulation_poses, simulate_frame
from model.priorbench.lidar_config import WEATHER_MODES, LidarConfig
from model.priorbench.occluders import Occluders, OccluderTracks, load_av2_tracks, sample_occluders
from model.priorbench.predictor import FrameInput, Predictor
from model.priorbench.prior_worlds import frame_prior, prior_layer, replace_name, resolve_source, world_priors
from model.priorbench.retrieval import retrieval_keys_wgs84
from model.priorbench.shards import (
    COMPRESS_LEVEL,
    SWEEP_COMPRESS_LEVEL,
    SWEEP_INTENSITY_LEVELS,
    SWEEP_LAG_STEP_S,
    SWEEP_XYZ_SCALE_M,
    encode_lag,
    encode_sweep,
    frame_key,
    write_npz,
)
from model.priorbench.splits import SPLITS, TEST, assign_splits
from model.priorbench.standin import StandInPredictor
from model.priorbench.trips import REPLAYED, Trip, make_trips
from model.priors.window import MapLayer
from model.worlds.gt import frame_gt
from model.worlds.loader import load_world
from model.worlds.world import MapWorld


# ------------------------------------------------------------------------------------------------ worlds
@dataclass
class _World:
    spec: WorldSpec
    world: MapWorld
    name: str  # unique within the build
    trips: list[Trip]
    tracks: OccluderTracks | None
    sd_derived: bool = False
    sd: MapWorld | None = None
    hdex: dict[str, MapWorld] = field(default_factory=dict)
    layers: dict[str, MapLayer] = field(default_factory=dict)  # "sd" and the HD-EX modes, as the store holds them


def _load(spec: WorldSpec, cfg: BuildConfig, taken: set[str]) -> _World:
    path = resolve_source(spec.path)
    if not path.exists():
        raise BenchBuildError(f"map source not found: {path} (set PRIORDRIVE_DATA_DIR or pass --source)")
    world = load_world(path, synthesize_hd=spec.kind == "osm")
    name, k = world.meta.name, 1
    while name in taken:  # two sources of one name (two copies of a map): keep trip ids unique
        name, k = f"{world.meta.name}~{k}", k + 1
    taken.add(name)
    world = replace_name(world, name)
    tcfg = replace(cfg.trips, num_routes=spec.num_routes, trips_per_route=spec.trips_per_route,
                   route_length_m=spec.route_length_m)  # fmt: skip
    tracks = load_av2_tracks(path, world) if spec.kind == "av2" else None
    return _World(spec, world, name, make_trips(world, tcfg), tracks)


def _weather(cfg: BuildConfig, trip: Trip) -> str:
    u = rng_for(cfg.seed, "weather", trip.trip_id).random()
    return WEATHER_MODES[int(np.searchsorted(np.cumsum(cfg.weather_p), u, side="right").clip(0, 2))]


# ------------------------------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class _FrameRef:
    world: int  # index into the build's worlds
    trip: int  # index into the build's trip table
    seq: int  # pose index within the trip
    split: str


def _occluders(w: _World, trip: Trip, i: int, cfg: BuildConfig) -> Occluders:
    if trip.source == REPLAYED and w.tracks is not None:
        return w.tracks.at(int(trip.timestamps_ns[i]))
    # Redrawn every occluder_anchor_m of travel: traffic stays put between anchors, trips differ.
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(trip.x), np.diff(trip.y)))])
    anchor = int(s[i] // cfg.occluder_anchor_m)
    a = int(np.searchsorted(s, anchor * cfg.occluder_anchor_m))
    return sample_occluders(w.world, trip.pose(a), rng_for(trip.seed, "occluders", anchor), cfg.occluders)


def _sweeps(w: _World, trip: Trip, i: int, occ: Occluders, cfg: BuildConfig) -> list[SweepAt]:
    """The sweeps frame ``i`` accumulates: poses interpolated back along the trip, and the occluders then
    (a replayed log's tracked boxes of that time; sampled boxes moved back along their headings)."""
    out = []
    for frame, lag in accumulation_poses(trip.times_s, trip.x, trip.y, trip.yaw_world, i, cfg.lidar):
        if trip.source == REPLAYED and w.tracks is not None:
            boxes = w.tracks.at(int(trip.timestamps_ns[i]) - round(lag * 1e9))
        else:
            boxes = occ.moved(-lag)
        out.append(SweepAt(frame, lag, boxes))
    return out


def _ego_boxes(occ: Occluders, frame: tuple[float, float, float]) -> np.ndarray:
    e = occ.transformed(*frame)
    return np.column_stack([e.xy, e.yaw, e.size[:, :2]]) if len(e) else np.zeros((0, 5))


def _vectors(prefix: str, v: Vectors, row: int, out: dict[str, np.ndarray], scores: bool = False) -> None:
    out[frame_key(row, f"{prefix}_pts")] = v.points.astype(np.float32).reshape(-1, NUM_POINTS, 2)
    out[frame_key(row, f"{prefix}_lab")] = v.labels.astype(np.int8)
    if scores:
        out[frame_key(row, f"{prefix}_score")] = v.scores.astype(np.float32)


def _frame_arrays(w: _World, trip: Trip, i: int, row: int, cfg: BuildConfig, predictor: Predictor,
                  out: dict[str, np.ndarray]) -> None:  # fmt: skip
    pose = trip.pose(i)
    win = cfg.window
    gt = frame_gt(w.world, pose, win)
    occ = _occluders(w, trip, i, cfg)
    frame = trip.world_pose(i)
    lidar = replace(cfg.lidar, weather=_weather(cfg, trip))
    sweep = simulate_frame(w.world, _sweeps(w, trip, i, occ, cfg), lidar, rng_for(cfg.seed, "lidar", trip.trip_id, i))
    xyz, inten = encode_sweep(sweep.points)
    out[frame_key(row, "sweep_xyz")] = xyz
    out[frame_key(row, "sweep_i")] = inten
    out[frame_key(row, "sweep_lag")] = encode_lag(sweep.lag)
    _vectors("gt", Vectors.from_gt(gt), row, out)
    lines = [np.asarray(p, dtype=np.float32).reshape(-1, 2) for p in gt.polylines]
    out[frame_key(row, "gt_line")] = np.concatenate(lines) if lines else np.zeros((0, 2), np.float32)
    out[frame_key(row, "gt_len")] = np.array([len(p) for p in lines], dtype=np.int32)
    out[frame_key(row, "sd_pts")] = frame_prior(w.layers[LAYER_SD], pose, win).points.astype(np.float32)
    _vectors("hdp", frame_prior(w.layers[HDEX_PAPER], pose, win), row, out)
    _vectors("hdo", frame_prior(w.layers[HDEX_OUTDATED], pose, win), row, out)
    pred = predictor(FrameInput(f"{trip.trip_id}/{i}", pose, gt, _ego_boxes(occ, frame)))
    _vectors("pred", pred, row, out, scores=True)


# ------------------------------------------------------------------------------------------------ build
@dataclass
class BuildResult:
    out: Path
    manifest: dict[str, Any]


def build_bench(
    cfg: BuildConfig,
    out: Path | str,
    predictor: Predictor | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BuildResult:
    """Write the dataset of ``cfg`` into the folder ``out`` (created; shards of an earlier build there are
    replaced). ``progress(done, total)`` is called per frame. ``predictor`` defaults to the stand-in."""
    out = Path(out)
    predictor = predictor or StandInPredictor(cfg.standin, cfg.window)
    taken: set[str] = set()
    worlds = [_load(spec, cfg, taken) for spec in cfg.worlds]
    trips: list[Trip] = []
    trip_world: list[int] = []
    refs: list[_FrameRef] = []
    dropped = 0
    for wi, w in enumerate(worlds):
        for trip in w.trips:
            ti = len(trips)
            trips.append(trip)
            trip_world.append(wi)
            splits = assign_splits(w.name, np.stack([trip.x, trip.y], axis=1), w.spec.split, cfg.split)
            for i, s in enumerate(splits):
                if s is None:
                    dropped += 1
                else:
                    refs.append(_FrameRef(wi, ti, i, str(s)))
    order = {s: k for k, s in enumerate([*SPLITS, *sorted({r.split for r in refs} - set(SPLITS))])}
    refs.sort(key=lambda r: (order[r.split], r.world, r.trip, r.seq))  # frame id = position in this order
    lat = np.array([trips[r.trip].lat[r.seq] for r in refs])
    lon = np.array([trips[r.trip].lon[r.seq] for r in refs])
    times = np.array([trips[r.trip].times_s[r.seq] for r in refs])
    keys, dists = retrieval_keys_wgs84(lat, lon, [trips[r.trip].trip_id for r in refs], times, cfg.retrieval)

    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.npz"):
        old.unlink()
    by_split: dict[str, list[int]] = defaultdict(list)
    for fid, r in enumerate(refs):
        by_split[r.split].append(fid)
    shards: list[dict[str, Any]] = []
    shard_of = np.zeros(len(refs), dtype=np.int64)
    plan: list[tuple[str, list[int]]] = []
    for split in sorted(by_split, key=order.__getitem__):
        ids = by_split[split]
        for k in range(0, len(ids), cfg.shard_frames):
            plan.append((split, ids[k : k + cfg.shard_frames]))
    for si, (_, ids) in enumerate(plan):
        shard_of[ids] = si
    # World-level priors once per world, in world order (deterministic, each seeded by its names).
    for w in worlds:
        prior, w.hdex = world_priors(w.world, cfg.sd, {HDEX_PAPER: cfg.hdex_paper, HDEX_OUTDATED: cfg.hdex_outdated})
        w.sd, w.sd_derived = prior.world, prior.derived
        w.layers = {LAYER_SD: prior_layer(prior.world, LAYER_SD),
                    **{mode: prior_layer(hd, LAYER_HD) for mode, hd in w.hdex.items()}}  # fmt: skip
    done = 0
    for si, (split, ids) in enumerate(plan):
        arrays = _shard_meta(ids, refs, trips, keys, dists, cfg)
        for row, fid in enumerate(ids):
            r = refs[fid]
            _frame_arrays(worlds[r.world], trips[r.trip], r.seq, row, cfg, predictor, arrays)
            done += 1
            if progress is not None:
                progress(done, len(refs))
        name = f"{split}-{sum(1 for s, _ in plan[:si] if s == split):05d}.npz"
        write_npz(out / name, arrays)
        shards.append({"file": name, "split": split, "first_frame": ids[0], "frames": len(ids),
                       "bytes": (out / name).stat().st_size, "sha256": _sha256(out / name)})  # fmt: skip
    manifest = _manifest(cfg, worlds, trips, trip_world, refs, shards, dropped, keys, predictor)
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=False) + "\n")
    return BuildResult(out, manifest)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _shard_meta(ids: list[int], refs: list[_FrameRef], trips: list[Trip], keys: list[np.ndarray],
                dists: list[np.ndarray], cfg: BuildConfig) -> dict[str, np.ndarray]:  # fmt: skip
    m = cfg.retrieval.max_maps
    local = np.full((len(ids), m), -1, dtype=np.int64)
    local_d = np.full((len(ids), m), np.nan, dtype=np.float32)
    for row, fid in enumerate(ids):
        local[row, : len(keys[fid])] = keys[fid]
        local_d[row, : len(dists[fid])] = dists[fid]
    tr = [trips[refs[f].trip] for f in ids]
    seq = [refs[f].seq for f in ids]
    return {
        "frame_id": np.asarray(ids, dtype=np.int64),
        "world": np.array([refs[f].world for f in ids], dtype=np.int16),
        "trip": np.array([refs[f].trip for f in ids], dtype=np.int32),
        "seq": np.asarray(seq, dtype=np.int32),
        "t_ns": np.array([t.timestamps_ns[i] for t, i in zip(tr, seq, strict=True)], dtype=np.int64),
        "pose": np.array([(t.lat[i], t.lon[i], t.yaw[i]) for t, i in zip(tr, seq, strict=True)], dtype=np.float64),
        "world_pose": np.array([t.world_pose(i) for t, i in zip(tr, seq, strict=True)], dtype=np.float64),
        "local_keys": local,
        "local_dist": local_d,
    }


# ------------------------------------------------------------------------------------------------ manifest
_LICENCE_USE = {
    "av2": "non-commercial research and evaluation only (Argoverse 2 Terms of Use); derived data inherits it",
    "lanelet2": "BSD-3-Clause: keep the notice",
    "opendrive": "as its licence file (the CARLA towns: MIT, keep the copyright notice)",
    "osm": "ODbL 1.0: attribute OpenStreetMap contributors; derived databases (synthesized HD, frames) are ODbL",
}


def _manifest(cfg: BuildConfig, worlds: list[_World], trips: list[Trip], trip_world: list[int],
              refs: list[_FrameRef], shards: list[dict[str, Any]], dropped: int, keys: list[np.ndarray],
              predictor: Predictor) -> dict[str, Any]:  # fmt: skip
    frames = Counter(r.split for r in refs)
    trip_frames: dict[int, Counter[str]] = defaultdict(Counter)
    world_frames: dict[int, Counter[str]] = defaultdict(Counter)
    for r in refs:
        trip_frames[r.trip][r.split] += 1
        world_frames[r.world][r.split] += 1
    n_keys = np.array([len(k) for k in keys]) if keys else np.zeros(0)
    splits = {
        s: {
            "frames": frames[s],
            "trips": sum(1 for c in trip_frames.values() if c[s]),
            "worlds": [w.name for wi, w in enumerate(worlds) if world_frames[wi][s]],
            "shards": [sh["file"] for sh in shards if sh["split"] == s],
        }
        for s in sorted(frames, key=lambda s: (SPLITS.index(s) if s in SPLITS else len(SPLITS), s))
    }
    pred_name = type(predictor).__name__
    standin = isinstance(predictor, StandInPredictor)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "size": cfg.size,
        "seed": cfg.seed,
        "counts": {
            "frames": len(refs),
            "trips": len(trip_frames),
            "worlds": len(worlds),
            "frames_dropped_in_split_gaps": dropped,
            "frames_with_local_priors": int((n_keys > 0).sum()),
            "local_priors_per_frame_mean": round(float(n_keys.mean()), 3) if len(n_keys) else 0.0,
            "bytes": sum(sh["bytes"] for sh in shards),
        },
        "splits": splits,
        "seeds": {
            "build": cfg.seed,
            "note": "every draw is keyed by (seed, component, names): trips, occluders, weather, LiDAR noise, "
            "SD, HD-EX, splits and the stand-in predictor",
        },
        "shards": shards,
        "worlds": [
            {
                "name": w.name,
                "source": w.world.meta.source,
                "kind": w.spec.kind,
                "path": w.spec.path,
                "version": w.world.meta.version,
                "licence": w.world.meta.licence,
                "hd_provenance": w.world.meta.hd_provenance,
                "sd_provenance": "derived from HD lanes" if w.sd_derived else "OpenStreetMap",
                "split_rule": asdict(w.spec.split),
                "frames": dict(world_frames[wi]),
            }
            for wi, w in enumerate(worlds)
        ],
        "trips": [
            {
                "id": t.trip_id,
                "world": worlds[trip_world[ti]].name,
                "source": t.source,
                "route": t.route,
                "weather": _weather(cfg, t),
                "poses": len(t),
                "frames": dict(trip_frames[ti]),
            }
            for ti, t in enumerate(trips)
        ],
        "predictor": {
            "name": pred_name,
            "stand_in": standin,
            "note": "STAND-IN predictor: degraded ground truth, not a mapping model" if standin else "",
            "config": asdict(cfg.standin) if standin else None,
        },
        "sensor": {
            **cfg.lidar.manifest(),
            "note": "each frame holds its last sweeps_accumulated sweeps (rate_hz apart) simulated at the trip's "
            "poses of those times (interpolated back along the trip; fewer at a trip's start) and carried into "
            "the frame's ego frame; moving occluders move between sweeps; one point per voxel_m voxel (newest)",
        },
        "config": _jsonable(asdict(cfg)),
        "fields": FIELDS,
        "encoding": {
            "sweep_xyz": f"int16, metres = value * {SWEEP_XYZ_SCALE_M}",
            "sweep_i": f"uint8, intensity = value / {SWEEP_INTENSITY_LEVELS}",
            "sweep_lag": f"uint8, time lag behind the frame's own sweep, seconds = value * {SWEEP_LAG_STEP_S}",
            "points": f"float32 (K, {NUM_POINTS}, 2) ego frame metres, x forward, y left",
            "labels": f"int8 ids of model.conventions.CLASS_IDS {CLASS_IDS}",
            "zip": f"deflate level {COMPRESS_LEVEL} (sweep members {SWEEP_COMPRESS_LEVEL}), fixed member time stamps "
            "(byte-identical rebuilds)",
            "window": asdict(cfg.window),
            "local_keys": f"int64 (N, {cfg.retrieval.max_maps}) frame ids, -1 padding (max {LOCAL_MAX_MAPS})",
        },
        "data_card": _data_card(worlds, standin, cfg.lidar),
    }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    return x


FIELDS = {
    "frame_id": "global frame id (shard-level, one row per frame)",
    "world": "index into manifest worlds",
    "trip": "index into manifest trips",
    "seq": "pose index within the trip",
    "t_ns": "time stamp, Unix ns (synthesized trips: days apart; AV2 logs: the log's own)",
    "pose": "lat, lon (degrees), yaw (radians, ENU, 0 = east)",
    "world_pose": "x, y (metres), yaw in the world's tangent plane",
    "local_keys": "frame ids whose predicted maps are this frame's online local priors, in retrieval order",
    "local_dist": "their distances (metres)",
    "ROW.sweep_xyz / ROW.sweep_i / ROW.sweep_lag": "LiDAR points of the accumulated sweeps, ego frame, with their "
    "time lag, quantised (see encoding; format version 1 has no sweep_lag: one sweep)",
    "ROW.gt_pts / ROW.gt_lab": "GT targets resampled to 20 points, labels 0 ped_crossing, 1 divider, 2 boundary",
    "ROW.gt_line / ROW.gt_len": "GT clipped lines before resampling (concatenated, points per element)",
    "ROW.sd_pts": "SD prior: road centerlines (class centerline)",
    "ROW.hdp_pts / ROW.hdp_lab": "HD-EX prior, paper mode",
    "ROW.hdo_pts / ROW.hdo_lab": "HD-EX prior, outdated mode",
    "ROW.pred_pts / ROW.pred_lab / ROW.pred_score": "the map predicted at this frame (stand-in predictor)",
}


def _data_card(worlds: list[_World], standin: bool, lidar: LidarConfig) -> dict[str, Any]:
    sources = []
    for w in worlds:
        m = w.world.meta
        sources.append({"world": w.name, "source": m.source, "licence": m.licence,
                        "use": _LICENCE_USE.get(w.spec.kind, "see the licence")})  # fmt: skip
    real = ["map geometry of every source (AV2 and Lanelet2 surveyed HD, OpenStreetMap roads)"]
    if any(w.spec.kind == "opendrive" for w in worlds):
        real.append("OpenDRIVE worlds: designed HD maps (simulator towns, virtual places), not surveyed")
    if any(w.spec.kind == "av2" for w in worlds):
        real.append("AV2 ego poses, replayed as their own trips ('replayed log')")
        if any(w.tracks is not None for w in worlds):
            real.append("AV2 tracked objects (annotations.feather) as occluders of replayed frames")
    derived = [
        "ground truth: clipped and resampled from the HD layer (MapTR rules, docs/worlds.md)",
        "HD-EX priors: the HD layer offset per line (paper) and changed (outdated), seeded",
    ]
    if any(w.sd_derived for w in worlds):
        derived.append("SD priors of HD-only maps: road lines derived from HD lanes, smoothly offset (marked derived)")
    cfg_lidar_text = (
        f"{lidar.name}: {lidar.num_units} unit(s) x {lidar.beams_per_unit} beams at {lidar.rate_hz:g} Hz, "
        f"{lidar.sweeps} sweep(s) accumulated per frame with a per-point time lag, voxel {lidar.voxel_m:g} m"
    )
    synthesized = [
        "trips along lane centerlines (speeds, start times, routes)",
        "occluder boxes of synthesized trips (sampled along lanes)",
        f"LiDAR sweeps (ray-cast onto a flat road with curbs, boxes and weather; not a real sensor): {cfg_lidar_text}",
    ]
    if any(w.world.meta.hd_provenance == "synthesized HD" for w in worlds):
        synthesized.append("HD layer of OpenStreetMap worlds (synthesized HD, docs/worlds.md): their GT too")
    if standin:
        synthesized.append("online local priors: maps of a STAND-IN predictor (degraded GT), not of a model")
    return {"sources": sources, "real": real, "derived": derived, "synthesized": synthesized,
            "hd_classes": list(HD_CLASSES), "splits": f"geographic (docs/priorbench.md); test: {TEST}"}  # fmt: skip
