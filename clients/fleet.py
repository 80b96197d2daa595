"""The fleet simulator: vehicles drive PriorBench trips through a running server, over HTTP only, lap after lap.

Each vehicle (a thread with its own vehicle key) drives its share of the split's trips in order; every frame is
one POST /v1/predict with ``store=true``: the server fetches the priors itself (SD, HD and the local maps earlier
laps uploaded), runs the model, and keeps the answer and its sweep as this vehicle's upload. A lap is a new drive
of each trip (trip id ``<trip>.L<lap>``), so the maps of earlier laps are other trips' maps to it.

Between laps ops run the batch jobs: ``reencode`` (the stored uploads re-run with the priors the store holds now)
and ``consolidate`` (the crowd layer), POST /v1/jobs, polled at GET /v1/jobs/{id}. A server without the jobs
endpoints (404) is noted and the step skipped. Per lap the uploaded maps (the answers, as stored) are scored
against the frames' ground truth with the evaluator (``model.evaluation``); after a lap's ``consolidate`` the
``crowd`` layer it built (GET /v1/priors ``layers=crowd``), copied as the prediction, is scored too. Each job has
its own idempotency key (run, lap, kind): the server answers a repeated key with the first job.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import httpx
import numpy as np

from clients.bench import answer_sample, pose_of, wire_trip_id
from clients.prior_client import PriorClient, PriorServiceError
from model.conventions import HD_CLASSES, LABEL_IDS, LAYER_CROWD, SERVED_LAYERS
from model.evaluation.evaluator import EvalResult, evaluate
from model.evaluation.samples import Sample
from model.priorbench.loader import BenchReader

JOB_KINDS = ("reencode", "consolidate")
_JOB_DONE = ("done", "succeeded", "completed", "finished")
_JOB_FAILED = ("failed", "error", "cancelled", "canceled")
_BBOX_MARGIN_DEG = 0.001  # about 100 m: a window's priors reach past the poses
_RETRIES = 5  # 503 (inference queue full, timeouts) is retried after Retry-After, up to this many times
_ID_MAX = 64  # wire ShortId


class FleetError(Exception):
    """The run cannot go on (no frames, a server that refuses the vehicles' keys, a job that failed)."""


@dataclass(frozen=True)
class FleetConfig:
    split: str
    laps: int
    vehicles: int
    max_frames: int | None = None  # at most this many frames per lap (the first frames of every trip)
    rate_hz: float = 0.0  # frames per second per vehicle; 0 = as fast as the server answers
    model: str | None = None  # a served model's name (None: the server's default)
    job_timeout_s: float = 600.0
    job_poll_s: float = 0.5
    crowd: bool = False  # also feed the crowd layer to the model, as its nearest local map (POST /v1/predict layers)


@dataclass
class LapResult:
    lap: int
    frames: int
    errors: int
    result: EvalResult
    seconds: float
    priors_per_layer: dict[str, float]  # mean prior vectors fetched per frame, per layer
    local_maps: float  # mean local maps per frame
    predictions: list[Sample] = field(default_factory=list)  # the uploaded maps, one per frame
    crowd: EvalResult | None = None  # the crowd layer after this lap's consolidate, copied as the prediction
    jobs: dict[str, str] = field(default_factory=dict)  # kind -> what happened after this lap

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "lap": self.lap,
            "mAP": round(100 * self.result.map, 2),
            "AP": {c: round(100 * self.result.ap[c], 2) for c in HD_CLASSES},
            "frames": self.frames,
            "errors": self.errors,
            "fps": round(self.frames / self.seconds, 3) if self.seconds > 0 else None,
            "priors_per_frame": {k: round(v, 2) for k, v in self.priors_per_layer.items()},
            "local_maps_per_frame": round(self.local_maps, 3),
            "jobs": self.jobs,
        }
        if self.crowd is not None:
            out["crowd_mAP"] = round(100 * self.crowd.map, 2)
        return out


def plan_trips(reader: BenchReader, split: str, max_frames: int | None) -> list[list[int]]:
    """The split's frames grouped by trip, in drive order. ``max_frames``: that many in all, taken round-robin
    over the trips (the first frames of every trip: each place a lap drives, every lap drives again)."""
    trips: dict[str, list[int]] = {}
    for fid in reader.frame_ids(split):
        trips.setdefault(reader.manifest["trips"][reader.meta(int(fid))[2]]["id"], []).append(int(fid))
    plan = list(trips.values())
    if max_frames is None:
        return plan
    take = [0] * len(plan)
    left = min(max_frames, sum(len(t) for t in plan))
    while left:
        for i, t in enumerate(plan):
            if left and take[i] < len(t):
                take[i] += 1
                left -= 1
    return [t[:k] for t, k in zip(plan, take, strict=True) if k]


def ground_truth(reader: BenchReader, frame_ids: Sequence[int]) -> list[Sample]:
    out = []
    for fid in frame_ids:
        f = reader.frame(fid)
        out.append(Sample(f.token, f.gt_labels, [ln.astype(np.float64) for ln in f.gt_lines]))
    return out


def split_regions(reader: BenchReader, frame_ids: Sequence[int]) -> list[list[float]]:
    """[min_lon, min_lat, max_lon, max_lat] of the frames' poses per world, with a margin: the regions the jobs
    run on (one box around places far apart would pass the server's bound on a job's region)."""
    by_world: dict[str, list[Any]] = {}
    for fid in frame_ids:
        pose, _, trip = reader.meta(fid)
        by_world.setdefault(reader.manifest["trips"][trip]["world"], []).append(pose)
    m = _BBOX_MARGIN_DEG
    return [[min(p.lon for p in ps) - m, min(p.lat for p in ps) - m, max(p.lon for p in ps) + m,
             max(p.lat for p in ps) + m] for _, ps in sorted(by_world.items())]  # fmt: skip


def _post_retrying(call: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """``call``, again after a 503 (the inference queue full, a request past its time), backing off."""
    for attempt in range(_RETRIES):
        try:
            return call()
        except PriorServiceError as e:
            if e.status != 503:
                raise
            time.sleep(1.0 + attempt)
    return call()


class Fleet:
    """``vehicle_keys``: one vehicle key per vehicle (a key shared by two vehicles makes them one vehicle to the
    store); ``ops_key``: for the jobs (None: the job steps are skipped with a note)."""

    def __init__(
        self,
        base_url: str,
        vehicle_keys: Sequence[str],
        ops_key: str | None,
        reader_factory: Callable[[], BenchReader],
        cfg: FleetConfig,
        log: Callable[[str], None] = print,
        timeout_s: float = 120.0,
    ) -> None:
        if cfg.laps < 1 or cfg.vehicles < 1:
            raise FleetError("--laps and --vehicles: at least 1")
        if not vehicle_keys:
            raise FleetError("--key: at least one vehicle key")
        self.base_url, self.cfg, self.log, self.timeout_s = base_url, cfg, log, timeout_s
        self.keys = [vehicle_keys[v % len(vehicle_keys)] for v in range(cfg.vehicles)]
        self.ops_key = ops_key
        self.reader_factory = reader_factory
        reader = reader_factory()
        self.trips = plan_trips(reader, cfg.split, cfg.max_frames)
        self.frame_ids = [fid for t in self.trips for fid in t]
        if not self.frame_ids:
            raise FleetError(f"--split: no frames in {cfg.split!r}")
        self.gt = ground_truth(reader, self.frame_ids)
        self.poses = {fid: reader.meta(fid)[0] for fid in self.frame_ids}
        self.regions = split_regions(reader, self.frame_ids)
        self._jobs_missing: set[str] = set()
        self.run_id = uuid.uuid4().hex[:12]  # names this run's jobs
        self.layers: list[str] | None = None  # the model's own layers (the server's default) ...
        if cfg.crowd:  # ... and the crowd layer with them
            with PriorClient(base_url, self.keys[0], timeout=timeout_s) as c:
                served = {m["name"]: m for m in c.models()}
            m = served.get(cfg.model) if cfg.model else next(iter(served.values()), None)
            if m is None:
                raise FleetError(f"--model: {cfg.model} is not served (served: {', '.join(served) or 'none'})")
            self.layers = [*m["prior_layers"], LAYER_CROWD]

    # ------------------------------------------------------------------------------------------- one lap
    def _drive(self, v: int, lap: int, answers: dict[str, Any], errors: list[str], tick: Callable[[], None]) -> None:
        reader = self.reader_factory()  # one per thread: shard files are not shared across threads
        period = 1.0 / self.cfg.rate_hz if self.cfg.rate_hz > 0 else 0.0
        with PriorClient(self.base_url, self.keys[v], timeout=self.timeout_s) as client:
            for trip in self.trips[v :: self.cfg.vehicles]:
                for fid in trip:
                    t0 = time.monotonic()
                    f = reader.frame(fid)
                    opts = {"model": self.cfg.model, "store": True, "upload_id": f"L{lap}-{f.token}",
                            "trip_id": f"{wire_trip_id(f.trip_id)}.L{lap}"[-_ID_MAX:], "layers": self.layers}  # fmt: skip
                    try:
                        answers[f.token] = _post_retrying(partial(client.predict, pose_of(f), f.sweep, **opts))
                    except (PriorServiceError, httpx.HTTPError) as e:
                        errors.append(f"{f.token}: {e}")
                    tick()
                    if period:
                        time.sleep(max(0.0, period - (time.monotonic() - t0)))

    def lap(self, lap: int, tick: Callable[[], None]) -> LapResult:
        answers: dict[str, Any] = {}
        errors: list[str] = []
        t0 = time.monotonic()
        threads = [threading.Thread(target=self._drive, args=(v, lap, answers, errors, tick), daemon=True)
                   for v in range(min(self.cfg.vehicles, len(self.trips)))]  # fmt: skip
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        seconds = time.monotonic() - t0
        if errors and not answers:
            raise FleetError(f"lap {lap}: every frame failed, e.g. {errors[0]}")
        for e in errors[:3]:
            self.log(f"lap {lap}: {e}")
        # A frame without an answer is scored as an empty map (it counts against recall, as a missed upload).
        preds = [answer_sample(s.token, answers.get(s.token, {"elements": []})) for s in self.gt]
        got = [a["priors"] for a in answers.values()]
        per_layer = {k: float(np.mean([g["counts"].get(k, 0) for g in got])) if got else 0.0 for k in SERVED_LAYERS}
        local = float(np.mean([len(g["local_uploads"]) for g in got])) if got else 0.0
        return LapResult(lap, len(answers), len(errors), evaluate(self.gt, preds), seconds, per_layer, local, preds)

    # ------------------------------------------------------------------------------------------- ops
    def _job(self, ops: PriorClient, body: dict[str, Any]) -> str:
        kind = body["kind"]
        if kind in self._jobs_missing:
            return "skipped (no /v1/jobs)"
        try:
            job = ops.submit_job(body)
        except PriorServiceError as e:
            if e.status not in (404, 405):
                raise
            self._jobs_missing.add(kind)
            self.log(f"note: the server has no {kind} job (POST /v1/jobs answered {e.status}): step skipped")
            return "skipped (no /v1/jobs)"
        job_id = job.get("id", job.get("job_id"))
        if job_id is None:
            raise FleetError(f"POST /v1/jobs answered no job id: {job}")
        deadline = time.monotonic() + self.cfg.job_timeout_s
        while True:
            state = str(job.get("state", "")).lower()
            if state in _JOB_DONE:
                return f"{state} ({_items(job)})"
            if state in _JOB_FAILED:
                raise FleetError(f"{kind} job {job_id} {state}: {job.get('errors') or job.get('error') or job}")
            if time.monotonic() > deadline:
                raise FleetError(f"{kind} job {job_id} not done after {self.cfg.job_timeout_s:.0f} s ({_items(job)})")
            time.sleep(self.cfg.job_poll_s)
            job = ops.job(job_id)

    def run_jobs(self, lap: int) -> dict[str, str]:
        """reencode, then consolidate, over the driven region after ``lap``; what happened to each. Each job has
        its own idempotency key (this run, this lap): the same body again would be the first job again."""
        if self.ops_key is None:
            return {k: "skipped (no ops key)" for k in JOB_KINDS}
        done: dict[str, str] = {}
        with PriorClient(self.base_url, self.ops_key, timeout=self.timeout_s) as ops:
            model = self.cfg.model
            if model is None:
                model = next((m["name"] for m in ops.models() if m.get("default")), None)
            for kind in JOB_KINDS:  # every region re-encoded before any is consolidated
                states = []
                for r, bbox in enumerate(self.regions):
                    body: dict[str, Any] = {"kind": kind, "bbox": bbox, "key": self._job_key(lap, f"{kind}-r{r}")}
                    if kind == "reencode":
                        body["model"] = model
                    states.append(self._job(ops, body))
                done[kind] = states[0] if len(set(states)) == 1 else ", ".join(states)
        return done

    def _job_key(self, lap: int, kind: str) -> str:
        return f"fleet-{self.run_id}-lap{lap}-{kind}"

    def crowd_passthrough(self) -> EvalResult | None:
        """The crowd layer at every frame's pose copied as the prediction (None: the server serves no crowd
        layer)."""
        key = self.ops_key or self.keys[0]
        preds = []
        with PriorClient(self.base_url, key, timeout=self.timeout_s) as c:
            for s, fid in zip(self.gt, self.frame_ids, strict=True):
                p = self.poses[fid]
                try:
                    doc = c.priors(p.lat, p.lon, p.yaw, layers="crowd")
                except PriorServiceError as e:
                    if e.status in (400, 404, 422):
                        return None
                    raise
                els = _elements(doc.get("layers", {}).get("crowd", []))
                preds.append(Sample(s.token, [LABEL_IDS[e["class"]] for e in els],
                                    [np.asarray(e["points"], np.float64) for e in els],
                                    [_score(e) for e in els]))  # fmt: skip
        return evaluate(self.gt, preds)

    # ------------------------------------------------------------------------------------------- the run
    def check_server(self) -> None:
        """The server answers the vehicles' key and serves the asked model (before any frame is sent)."""
        with PriorClient(self.base_url, self.keys[0], timeout=self.timeout_s) as c:
            served = [m["name"] for m in c.models()]
        if self.cfg.model is not None and self.cfg.model not in served:
            raise FleetError(f"--model: {self.cfg.model!r} is not served (served: {', '.join(served)})")

    def run(self, tick: Callable[[], None] = lambda: None) -> list[LapResult]:
        self.check_server()
        laps: list[LapResult] = []
        for lap in range(1, self.cfg.laps + 1):
            res = self.lap(lap, tick)
            if lap < self.cfg.laps:  # between laps: the batch jobs, then the crowd layer they built
                res.jobs = self.run_jobs(lap)
                if "consolidate" not in self._jobs_missing and self.ops_key is not None:
                    res.crowd = self.crowd_passthrough()
            laps.append(res)
            self.log(f"lap {lap}: mAP {100 * res.result.map:.2f} over {res.frames} frames in {res.seconds:.1f} s")
        return laps


def _items(job: dict[str, Any]) -> str:
    items = job.get("items")
    if isinstance(items, dict):
        return f"{items.get('done')}/{items.get('total')} items"
    return f"{job.get('items_done', '?')}/{job.get('items_total', '?')} items"


def _elements(layer: Any) -> list[dict[str, Any]]:
    """A served layer's HD elements: a list of elements, or of maps that hold ``elements``."""
    out: list[dict[str, Any]] = []
    for item in layer if isinstance(layer, list) else []:
        if isinstance(item, dict) and "elements" in item:
            out += _elements(item["elements"])
        elif isinstance(item, dict) and item.get("class") in LABEL_IDS and "points" in item:
            out.append(item)
    return out


def _score(element: dict[str, Any]) -> float:
    """A served element's confidence: its score, a consensus element's mean observed score, else 1 (a map)."""
    if element.get("score") is not None:
        return float(element["score"])
    provenance = element.get("attributes") or {}
    return float(provenance.get("mean_score", 1.0)) if isinstance(provenance, dict) else 1.0
