"""Wire schemas of GET /v1/models, POST /v1/predict and POST /v1/encode."""

from __future__ import annotations

import json
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import AwareDatetime, BaseModel, Field

from model.conventions import LAYERS, SERVED_LAYERS, SWEEP_COLUMNS, SWEEP_OPTIONAL
from service.uploads.schemas import UploadElement
from service.wire import AnyClass, Finite, Identifier, Point2, Pose, ShortId, Strict

ARROW_STREAM = "application/vnd.apache.arrow.stream"
REQUEST_METADATA = b"request"  # the Arrow schema's metadata key holding the JSON options
COLUMNS = SWEEP_COLUMNS + SWEEP_OPTIONAL
Layer = Literal[LAYERS]  # type: ignore[valid-type]
PredictLayer = Literal[SERVED_LAYERS]  # type: ignore[valid-type]  # crowd: fed to the model as a local map
HD_MODES = ("latest", "off")


class ModelOut(BaseModel):
    name: str
    model_id: str = Field(description="name@first 12 hex digits of the weights' sha256: the producer answers name")
    config_hash: str = Field(description="sha256 of the canonical JSON config")
    prior_layers: list[str]
    window: dict[str, float]
    parameters: int
    points: int
    max_prior_vectors: int
    hd_mode: str = Field(description="the HD-EX mode the model was trained with (PriorBench)")
    model_card: str = Field(description="the model card's first paragraph")
    default: bool


class ModelsOut(BaseModel):
    models: list[ModelOut]


class PredictOptions(Strict):
    """POST /v1/predict without its sweep (the JSON part of a binary request)."""

    pose: Pose
    model: str | None = Field(None, max_length=256, description="a served model's name (default: the first)")
    layers: list[PredictLayer] | None = Field(
        None,
        description="prior layers to fetch (default: all the model takes); crowd: the crowd consensus layer as the "
        "nearest local map, for a model that takes local maps",
    )
    hd_mode: Literal[HD_MODES] = Field("latest", description="latest: the newest version of each HD source; off: no HD")  # type: ignore[valid-type]
    trip_id: ShortId | None = Field(None, description="the caller's trip, for local prior ordering (and store)")
    timestamp: AwareDatetime | None = Field(None, description="the sweep's time (default: now); ages of local maps")
    store: bool = Field(False, description="also keep the answer as this vehicle's upload (POST /v1/uploads rules)")
    upload_id: Identifier | None = Field(None, description="with store: the upload's idempotency key")


class PredictIn(PredictOptions):
    """The JSON form (tests, small sweeps): the sweep as rows [x, y, z, intensity(, time_lag)]."""

    sweep: list[list[Finite]]


class PriorsUsed(BaseModel):
    counts: dict[str, int] = Field(description="prior vectors fetched per layer (before the model's vector cap)")
    local_uploads: list[str] = Field(description="the local maps' upload ids, in retrieval order")
    fed: int = Field(description="vectors the model took (at most its max_prior_vectors)")


class Stored(BaseModel):
    upload_id: str
    created: bool


class PredictOut(BaseModel):
    model: str
    frame: dict[str, str | float]
    elements: list[UploadElement] = Field(description="predicted vectors in the ego frame, the upload element shape")
    priors: PriorsUsed
    timing_ms: dict[str, float] = Field(description="priors, queue, inference, store, total")
    stored: Stored | None = None


class EncodeVector(Strict):
    cls: AnyClass = Field(alias="class")
    points: list[Point2] = Field(min_length=1)
    layer: Layer = "hd"
    local_index: int = Field(0, ge=0, description="layer local: which retrieved map (0 = nearest)")
    score: Finite | None = Field(None, ge=0.0, le=1.0)
    age_days: Finite | None = Field(None, ge=0.0)


class EncodeIn(Strict):
    """Either ``vectors`` (ego frame) or a ``pose`` (then the store's fused priors for it)."""

    model: str | None = Field(None, max_length=256)
    vectors: list[EncodeVector] | None = None
    pose: Pose | None = None
    layers: list[Layer] | None = None
    trip_id: ShortId | None = None
    per_point: bool = Field(False, description="also each point token's embedding")
    format: Literal["json", "npy"] = Field("json", description="npy: one .npy (V, D) float32 body (per_point: V, P, D)")


class EncodeOut(BaseModel):
    model: str
    dim: int
    vectors: int = Field(description="vectors encoded (in the packer's order, at most max_prior_vectors)")
    index: list[int] = Field(description="per embedding: the input vector's index (pose form: the fused order)")
    embeddings: list[list[float]]
    point_embeddings: list[list[list[float]]] | None = None
    timing_ms: dict[str, float]


def sweep_to_arrow(sweep: NDArray[np.float32], options: dict[str, Any]) -> bytes:
    """The binary form of POST /v1/predict: one record batch of float32 columns (``COLUMNS``, 4 or 5 of them),
    the JSON options in the schema's metadata (what the client sends; the server reads it back)."""
    import pyarrow as pa

    names = list(COLUMNS[: sweep.shape[1]])
    schema = pa.schema([(n, pa.float32()) for n in names], metadata={REQUEST_METADATA: json.dumps(options).encode()})
    batch = pa.record_batch([pa.array(np.ascontiguousarray(sweep[:, i], np.float32)) for i in range(len(names))],
                            schema=schema)  # fmt: skip
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, schema) as w:
        w.write_batch(batch)
    return bytes(sink.getvalue().to_pybytes())
