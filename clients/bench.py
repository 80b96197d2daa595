"""PriorBench frames through the HTTP API: what ``priordrive predict --server`` and the fleet simulator send.

A frame goes out as a vehicle would send it: its pose, its LiDAR sweep (Arrow IPC), its trip (as a wire id) and
its time; the server fetches the priors from its own store, runs the model and answers ego-frame vectors
(``clients.prior_client.PriorClient.predict``). Answers come back as the evaluator's ``Sample``s, so a remote run
is written and scored by the very code of an in-process one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np

from clients.prior_client import PriorClient
from model.conventions import LABEL_IDS
from model.evaluation.samples import Sample
from model.priorbench.loader import BenchFrame, BenchReader

_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def wire_trip_id(trip_id: str) -> str:
    """PriorBench's trip ids (``world/r00/t01``) as wire ids (``/`` is not an id character)."""
    return trip_id.replace("/", ":")


def frame_time(t_ns: int, shift: timedelta = timedelta(0)) -> datetime:
    """A frame's time as the wire carries it: whole microseconds (what the store keeps), moved by ``shift``."""
    return _EPOCH + timedelta(microseconds=t_ns // 1000) + shift


def pose_of(frame: BenchFrame) -> dict[str, float]:
    return {"lat": frame.pose.lat, "lon": frame.pose.lon, "yaw": frame.pose.yaw}


def answer_sample(token: str, answer: dict[str, Any]) -> Sample:
    """A POST /v1/predict answer as the evaluator's prediction sample (label ids, ego metres, scores)."""
    els = answer["elements"]
    return Sample(token, np.asarray([LABEL_IDS[e["class"]] for e in els], np.int64), [np.asarray(e["points"], np.float64) for e in els],
                  np.asarray([e["score"] for e in els], np.float64))  # fmt: skip


@dataclass(frozen=True)
class RemoteOptions:
    """What a remote prediction asks the server for (None: the server's default)."""

    model: str | None = None
    layers: Sequence[str] | None = None  # [] = no priors


def predict_frame(client: PriorClient, frame: BenchFrame, opts: RemoteOptions, **extra: Any) -> dict[str, Any]:
    """POST /v1/predict for one frame at its own pose, trip and time; ``extra``: more predict options (store,
    upload_id, trip_id, timestamp override)."""
    body: dict[str, Any] = {"trip_id": wire_trip_id(frame.trip_id), "timestamp": frame_time(frame.t_ns).isoformat()}
    body.update(extra)
    layers = list(opts.layers) if opts.layers is not None else None
    return client.predict(pose_of(frame), frame.sweep, model=opts.model, layers=layers, **body)


def predict_split(
    client: PriorClient,
    reader: BenchReader,
    frame_ids: Sequence[int],
    opts: RemoteOptions,
    on_frame: Callable[[], None] | None = None,
) -> list[Sample]:
    """Every frame's answer, in ``frame_ids`` order, as prediction samples (tokens as ``bench export-gt``)."""
    out = []
    for fid in frame_ids:
        f = reader.frame(int(fid))
        out.append(answer_sample(f.token, predict_frame(client, f, opts)))
        if on_frame is not None:
            on_frame()
    return out
