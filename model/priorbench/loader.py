"""Read a PriorBench dataset: frames, GT export, and a torch Dataset + collate for training (docs/priorbench.md).

:class:`BenchReader` (numpy only) opens a built folder and reads any frame by id; :class:`PriorBenchDataset`
(torch) turns frames of one split into training items: the sweep, GT targets (with MapTR's target orders) and
the frame's priors (:func:`frame_priors`: a ``model.priors.vectors.FramePriors``, the one packer's input). The online local priors are assembled here from the retrieval keys: the maps predicted at the
key frames, carried from their ego frame into this frame's (through WGS84, as the service does), clipped to
the window and resampled.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from model.conventions import (
    CENTERLINE,
    CLASS_IDS,
    DEFAULT_WINDOW,
    HD_CLASSES,
    LAYER_HD,
    LAYER_LOCAL,
    LAYER_SD,
    LAYERS,
    LOCAL_MAX_MAPS,
    LOCAL_SEARCH_RADIUS_M,
    NUM_POINTS,
    SECONDS_PER_DAY,
    Window,
)
from model.geometry.frames import GeoPose
from model.priorbench.config import FORMAT, HDEX_OUTDATED, HDEX_PAPER, MANIFEST, READABLE_FORMAT_VERSIONS
from model.priorbench.retrieval import retrieval_keys_wgs84
from model.priorbench.shards import decode_sweep, frame_key
from model.priors.retrieval import RetrievalConfig, to_query_frame_wgs84
from model.priors.vectors import FramePriors, ordered_layers
from model.priors.window import clip_and_resample

HD_MODES = (HDEX_PAPER, HDEX_OUTDATED)
_HD_FIELD = {HDEX_PAPER: "hdp", HDEX_OUTDATED: "hdo"}
MAX_SEARCH_RADIUS_M = 50.0  # retrieval stays inside a split (splits lie at least 100 m apart)


class BenchDataError(ValueError):
    """A folder that is not a PriorBench dataset, or an unknown split / token / mode."""


def frame_token(frame_id: int) -> str:
    return f"f{frame_id:07d}"


@dataclass
class BenchFrame:
    """One frame as stored (ego frame arrays)."""

    frame_id: int
    token: str
    split: str
    trip_id: str
    world: str
    seq: int
    t_ns: int
    pose: GeoPose
    sweep: NDArray[np.float32]  # (N, 5) x, y, z, intensity, time lag (s; 0 in format-1 builds)
    gt_points: NDArray[np.float32]  # (K, P, 2)
    gt_labels: NDArray[np.int64]
    gt_lines: list[NDArray[np.float32]]  # clipped lines before resampling (the evaluator's GT)
    sd_points: NDArray[np.float32]
    hd: dict[str, tuple[NDArray[np.float32], NDArray[np.int64]]]  # mode -> (points, labels)
    pred_points: NDArray[np.float32]  # the map predicted at this frame (stand-in predictor)
    pred_labels: NDArray[np.int64]
    pred_scores: NDArray[np.float32]
    local_keys: NDArray[np.int64]  # frame ids of the retrieved maps, in order


class BenchReader:
    """A built dataset folder; frames by id or token. Shard files open lazily (per process)."""

    def __init__(
        self, root: Path | str, local_predictions: Sequence[Path | str] = (), search_radius_m: float | None = None
    ) -> None:
        """``local_predictions``: files of :func:`save_predictions` whose maps replace the stored stand-in
        predictions as the online local priors (the loop of the paper: a trained mapper's own outputs).
        ``search_radius_m``: retrieve the local priors again with this radius (the paper's rules) instead of
        the stored keys, which were built with the build's radius (5 m)."""
        self.root = Path(root)
        self._override = load_predictions(local_predictions) if local_predictions else None
        path = self.root / MANIFEST
        try:
            self.manifest: dict[str, Any] = json.loads(path.read_text())
        except FileNotFoundError:
            raise BenchDataError(f"{self.root}: not a PriorBench dataset (no {MANIFEST})") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise BenchDataError(f"{path}: unreadable manifest ({exc})") from None
        if self.manifest.get("format") != FORMAT:
            raise BenchDataError(f"{path}: not a PriorBench manifest (format {self.manifest.get('format')!r})")
        version = self.manifest.get("format_version")
        if version not in READABLE_FORMAT_VERSIONS:
            raise BenchDataError(
                f"{path}: format_version {version!r} cannot be read here (readable: {READABLE_FORMAT_VERSIONS}); "
                "rebuild it with `priordrive bench build` or update PriorDrive"
            )
        self._lag = version >= 2  # format 2 frames store the accumulated sweeps' time lags
        win = self.manifest.get("encoding", {}).get("window")
        # The window the build clipped GT and priors to: every reader-side clip uses it too.
        self.window = Window(float(win["range_x"]), float(win["range_y"])) if win else DEFAULT_WINDOW
        shards = self.manifest["shards"]
        self._first = np.array([s["first_frame"] for s in shards], dtype=np.int64)
        self._count = np.array([s["frames"] for s in shards], dtype=np.int64)
        self._open: dict[int, Any] = {}
        self._meta: dict[int, dict[str, np.ndarray]] = {}
        self._pid = os.getpid()
        self._keys: dict[int, NDArray[np.int64]] | None = None
        built = float(self.manifest.get("config", {}).get("retrieval", {}).get("radius_m", LOCAL_SEARCH_RADIUS_M))
        if search_radius_m is not None and search_radius_m != built:
            if not (0.0 < search_radius_m <= MAX_SEARCH_RADIUS_M):
                raise BenchDataError(f"search_radius_m must be in (0, {MAX_SEARCH_RADIUS_M}], got {search_radius_m}")
            self._keys = self._retrieve(search_radius_m)

    def _retrieve(self, radius_m: float) -> dict[int, NDArray[np.int64]]:
        """Every frame's retrieval keys for another radius (splits lie 100 m apart, so none crosses a split)."""
        ids = np.concatenate([np.arange(f, f + c) for f, c in zip(self._first, self._count, strict=True)])
        lat, lon, t, trip = (np.zeros(len(ids)) for _ in range(4))
        for k, fid in enumerate(ids):
            pose, t_ns, ti = self.meta(int(fid))
            lat[k], lon[k], t[k], trip[k] = pose.lat, pose.lon, t_ns / 1e9, ti
        trips = [self.manifest["trips"][int(i)]["id"] for i in trip]
        cfg = RetrievalConfig(radius_m=radius_m, max_maps=LOCAL_MAX_MAPS)
        keys, _ = retrieval_keys_wgs84(lat, lon, trips, t, cfg)
        return {int(fid): ids[k].astype(np.int64) for fid, k in zip(ids, keys, strict=True)}

    @property
    def splits(self) -> list[str]:
        return list(self.manifest["splits"])

    def frame_ids(self, split: str) -> NDArray[np.int64]:
        if split not in self.manifest["splits"]:
            raise BenchDataError(f"--split: {split!r} is not a split of {self.root} (splits: {', '.join(self.splits)})")
        idx = [i for i, s in enumerate(self.manifest["shards"]) if s["split"] == split]
        if not idx:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate([np.arange(self._first[i], self._first[i] + self._count[i]) for i in idx])

    def locate(self, frame_id: int) -> tuple[int, int]:
        s = int(np.searchsorted(self._first, frame_id, side="right")) - 1
        if s < 0 or frame_id >= self._first[s] + self._count[s]:
            raise BenchDataError(f"{self.root}: no frame {frame_id}")
        return s, int(frame_id - self._first[s])

    def _shard(self, s: int) -> Any:
        if os.getpid() != self._pid:  # a forked DataLoader worker: its own file handles
            self._open, self._meta, self._pid = {}, {}, os.getpid()
        if s not in self._open:
            self._open[s] = np.load(self.root / self.manifest["shards"][s]["file"], allow_pickle=False)
            self._meta[s] = {k: self._open[s][k] for k in ("frame_id", "trip", "seq", "t_ns", "pose", "local_keys")}
        return self._open[s]

    def meta(self, frame_id: int) -> tuple[GeoPose, int, int]:
        """The pose, time (ns) and trip index of a frame, without reading its arrays."""
        s, row = self.locate(frame_id)
        self._shard(s)
        m = self._meta[s]
        lat, lon, yaw = (float(v) for v in m["pose"][row])
        return GeoPose(lat, lon, yaw), int(m["t_ns"][row]), int(m["trip"][row])

    def predicted(self, frame_id: int) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
        if self._override is not None:
            if frame_id not in self._override:
                raise BenchDataError(f"{self.root}: frame {frame_id} has no map in the local-prediction files")
            return self._override[frame_id]
        s, row = self.locate(frame_id)
        z = self._shard(s)
        return (z[frame_key(row, "pred_pts")], z[frame_key(row, "pred_lab")].astype(np.int64),
                z[frame_key(row, "pred_score")])  # fmt: skip

    def gt_labels(self, frame_id: int) -> NDArray[np.int64]:
        """A frame's GT label ids alone (no sweep decoded): for counts over a whole build."""
        s, row = self.locate(frame_id)
        return self._shard(s)[frame_key(row, "gt_lab")].astype(np.int64)

    def gt(self, frame_id: int) -> tuple[NDArray[np.int64], list[NDArray[np.float32]]]:
        """A frame's GT label ids and clipped lines alone (no sweep decoded): what the GT exports read."""
        s, row = self.locate(frame_id)
        z = self._shard(s)
        lens = z[frame_key(row, "gt_len")]
        lines = np.split(z[frame_key(row, "gt_line")], np.cumsum(lens)[:-1]) if len(lens) else []
        return z[frame_key(row, "gt_lab")].astype(np.int64), list(lines)

    def frame(self, frame_id: int) -> BenchFrame:
        s, row = self.locate(frame_id)
        z = self._shard(s)
        m = self._meta[s]
        trip = self.manifest["trips"][int(m["trip"][row])]

        def get(field: str) -> np.ndarray:
            return z[frame_key(row, field)]

        gt_labels, gt_lines = self.gt(frame_id)
        lat, lon, yaw = (float(v) for v in m["pose"][row])
        keys = m["local_keys"][row]
        return BenchFrame(
            frame_id=int(frame_id),
            token=frame_token(int(frame_id)),
            split=self.manifest["shards"][s]["split"],
            trip_id=trip["id"],
            world=trip["world"],
            seq=int(m["seq"][row]),
            t_ns=int(m["t_ns"][row]),
            pose=GeoPose(lat, lon, yaw),
            sweep=decode_sweep(get("sweep_xyz"), get("sweep_i"), get("sweep_lag") if self._lag else None),
            gt_points=get("gt_pts"),
            gt_labels=gt_labels,
            gt_lines=gt_lines,
            sd_points=get("sd_pts"),
            hd={mode: (get(f"{f}_pts"), get(f"{f}_lab").astype(np.int64)) for mode, f in _HD_FIELD.items()},
            pred_points=get("pred_pts"),
            pred_labels=get("pred_lab").astype(np.int64),
            pred_scores=get("pred_score"),
            local_keys=keys[keys >= 0].astype(np.int64) if self._keys is None else self._keys[int(frame_id)],
        )

    def token_id(self, token: str) -> int:
        if not (token.startswith("f") and token[1:].isdigit()):
            raise BenchDataError(f"--token: expected a frame token like f0000042, got {token!r}")
        fid = int(token[1:])
        self.locate(fid)
        return fid

    # ---------------------------------------------------------------------------------------- priors
    def local_maps(
        self,
        frame: BenchFrame,
        max_maps: int | None = None,
        window: Window | None = None,
        other_trips_only: bool = False,
    ) -> list[RetrievedMap]:
        """The frame's online local priors: each retrieved map in this frame's ego frame, clipped (to the
        build's window unless ``window`` is given), resampled. ``other_trips_only`` drops the maps of the
        frame's own trip before the cap (the realistic setting: a vehicle has no map of this trip from later)."""
        window = window or self.window
        keys = frame.local_keys
        if other_trips_only:
            trips = self.manifest["trips"]
            keys = np.array([k for k in keys if trips[self.meta(int(k))[2]]["id"] != frame.trip_id], dtype=np.int64)
        keys = keys if max_maps is None else keys[:max_maps]
        out = []
        for k, fid in enumerate(keys):
            pts, labels, scores = self.predicted(int(fid))
            src, t_ns, _ = self.meta(int(fid))
            moved = to_query_frame_wgs84(pts.astype(np.float64), src, frame.pose) if len(pts) else pts
            p, lab, sc = clip_and_resample(moved, labels, scores, window)
            out.append(RetrievedMap(k, int(fid), p, lab, sc, (frame.t_ns - t_ns) / 1e9 / SECONDS_PER_DAY))
        return out


PREDICTIONS_FORMAT = "priorbench-predictions"
Predicted = tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]


def save_predictions(path: Path | str, maps: dict[int, Predicted], producer: str) -> None:
    """Per-frame predicted maps (ego frame, (K, P, 2) points, label ids, scores) as one npz, frame-id keyed."""
    ids = np.array(sorted(maps), dtype=np.int64)
    counts = np.array([len(maps[i][1]) for i in ids], dtype=np.int64)
    pts = [maps[i][0].reshape(-1, NUM_POINTS, 2) for i in ids]
    np.savez_compressed(
        path, format=np.array(PREDICTIONS_FORMAT), producer=np.array(producer), frame_id=ids, count=counts,
        points=np.concatenate(pts).astype(np.float32) if pts else np.zeros((0, NUM_POINTS, 2), np.float32),
        labels=np.concatenate([maps[i][1] for i in ids]).astype(np.int64) if len(ids) else np.zeros(0, np.int64),
        scores=np.concatenate([maps[i][2] for i in ids]).astype(np.float32) if len(ids) else np.zeros(0, np.float32),
    )  # fmt: skip


def load_predictions(paths: Sequence[Path | str]) -> dict[int, Predicted]:
    """Frame id -> predicted map of one or more prediction files. Read once per process and file version:
    training re-opens the val split at every validation, and a full-dataset file is tens of MB."""
    out: dict[int, Predicted] = {}
    for path in paths:
        try:
            st = os.stat(path)
        except OSError as exc:
            raise BenchDataError(f"{path}: unreadable prediction file ({exc})") from None
        out.update(_read_predictions(str(path), st.st_mtime_ns, st.st_size))
    return out


@functools.lru_cache(maxsize=4)
def _read_predictions(path: str, mtime_ns: int, size: int) -> dict[int, Predicted]:
    try:
        z = np.load(path, allow_pickle=False)
        if str(z["format"]) != PREDICTIONS_FORMAT:
            raise BenchDataError(f"{path}: not a PriorBench prediction file")
        bounds = np.concatenate([[0], np.cumsum(z["count"])])
        pts, lab, sc = z["points"], z["labels"], z["scores"]
    except (OSError, KeyError, ValueError) as exc:
        raise BenchDataError(f"{path}: unreadable prediction file ({exc})") from None
    out: dict[int, Predicted] = {}
    for k, fid in enumerate(z["frame_id"]):
        a, b = bounds[k], bounds[k + 1]
        out[int(fid)] = (pts[a:b], lab[a:b].astype(np.int64), sc[a:b])
    return out


@dataclass
class RetrievedMap:
    index: int  # retrieval rank (0 = first retrieved)
    frame_id: int
    points: NDArray[np.float32]
    labels: NDArray[np.int64]
    scores: NDArray[np.float32]
    age_days: float  # query time - the map's time (negative: predicted later, on another trip)


def frame_priors(
    reader: BenchReader,
    frame: BenchFrame,
    layers: Sequence[str] = LAYERS,
    hd_mode: str = HDEX_PAPER,
    max_local_maps: int | None = None,
    window: Window | None = None,
    other_trips_only: bool = False,
) -> FramePriors:
    """A frame's priors of ``layers`` (taken in ``PRIOR_ORDER`` whatever order they are named in) as the one
    packer's input (``model.priors.packing``)."""
    try:
        ordered = ordered_layers(layers)
    except ValueError as e:
        raise BenchDataError(str(e)) from None
    parts: list[FramePriors] = []
    for layer in ordered:
        if layer == LAYER_SD:
            n = len(frame.sd_points)
            parts.append(FramePriors.layer_of(layer, frame.sd_points, np.full(n, CLASS_IDS[CENTERLINE])))
        elif layer == LAYER_HD:
            p, lab = frame.hd[hd_mode]
            parts.append(FramePriors.layer_of(layer, p, lab))
        else:
            for m in reader.local_maps(frame, max_local_maps, window, other_trips_only):
                parts.append(FramePriors.layer_of(layer, m.points, m.labels, m.index, m.scores, m.age_days))
    return FramePriors.concat(parts)


# ------------------------------------------------------------------------------------------------ GT export
def gt_document(reader: BenchReader, split: str) -> dict[str, Any]:
    """The evaluator's GT format (docs/evaluation.md) for every frame of a split: the clipped GT lines."""
    samples = []
    for fid in reader.frame_ids(split):
        labels, lines = reader.gt(int(fid))
        elements = [{"label": HD_CLASSES[int(lab)], "points": np.round(line.astype(np.float64), 4).tolist()}
                    for lab, line in zip(labels, lines, strict=True)]  # fmt: skip
        samples.append({"token": frame_token(int(fid)), "elements": elements})
    return {"samples": samples}


GT_LOCAL_PRODUCER = "ground-truth (diagnostic, never a realistic prior)"


def gt_local_maps(reader: BenchReader, split: str) -> dict[int, Predicted]:
    """Every frame's clipped GT as a local-prior map (resampled, score 1): with ``--local-priors`` and other trips
    only, a mapper is given the other trips' true maps of the place, the most a local layer can hold. A
    diagnostic of how much a mapper takes from its local layer; GT-derived, so never in a realistic row."""
    from model.geometry.resample import resample_polylines

    maps: dict[int, Predicted] = {}
    for fid in reader.frame_ids(split):
        labels, lines = reader.gt(int(fid))
        pts = resample_polylines(lines, NUM_POINTS).astype(np.float32)
        maps[int(fid)] = (pts, labels, np.ones(len(pts), np.float32))
    return maps


def standin_prediction_document(reader: BenchReader, split: str) -> dict[str, Any]:
    """The frames' own stand-in predictions in the evaluator's prediction format (a baseline / smoke test)."""
    samples = []
    for fid in reader.frame_ids(split):
        pts, lab, sc = reader.predicted(int(fid))
        preds = [{"label": HD_CLASSES[int(c)], "points": np.round(p.astype(np.float64), 4).tolist(), "score": float(s)}
                 for p, c, s in zip(pts, lab, sc, strict=True)]  # fmt: skip
        samples.append({"token": frame_token(int(fid)), "predictions": preds})
    return {"samples": samples}


def priors_document(reader: BenchReader, frame: BenchFrame, hd_mode: str = HDEX_PAPER) -> dict[str, Any]:
    """A frame's priors in the prior service's response shape (what ``priordrive plot --priors`` reads)."""

    def items(p: np.ndarray, lab: Sequence[int]) -> list[dict[str, Any]]:
        return [{"class": _class_name(int(c)), "points": np.asarray(q, np.float64).round(4).tolist()}
                for q, c in zip(p, lab, strict=True)]  # fmt: skip

    hd_p, hd_l = frame.hd[hd_mode]
    local = [{"frame": frame_token(m.frame_id), "elements": items(m.points, m.labels.tolist())}
             for m in reader.local_maps(frame)]  # fmt: skip
    return {"layers": {LAYER_SD: items(frame.sd_points, [CLASS_IDS[CENTERLINE]] * len(frame.sd_points)),
                       LAYER_HD: items(hd_p, hd_l.tolist()), LAYER_LOCAL: local}}  # fmt: skip


def _class_name(class_id: int) -> str:
    return next(name for name, i in CLASS_IDS.items() if i == class_id)
