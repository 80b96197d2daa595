"""Plain records passed in and out of the store (geometry as (N, 2) lon/lat float64 arrays)."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

LonLat = NDArray[np.float64]


@dataclass(frozen=True)
class NewElement:
    cls: str
    lonlat: LonLat
    score: float | None = None
    attributes: dict[str, Any] | None = None


@dataclass(frozen=True)
class UploadFields:
    """What an upload says of itself: the vehicle's idempotency key, trip, time, pose, producer, content hash."""

    upload_id: str
    vehicle_id: str
    trip_id: str
    ts: datetime
    lat: float
    lon: float
    yaw: float
    model: str
    body_hash: str


@dataclass(frozen=True)
class NewUpload(UploadFields):
    elements: list[NewElement]


@dataclass(frozen=True)
class UploadRow(UploadFields):
    """A stored upload: its row id, when it arrived, how many elements it holds."""

    pk: int
    received_at: datetime
    element_count: int


# Which maps of the uploads GET /v1/elements lists (``map=``): the vehicles' raw maps, each upload's newest map
# (what GET /v1/priors serves: its newest optimized version, else the raw one), or every optimized version.
MAP_RAW, MAP_NEWEST, MAP_OPTIMIZED = "raw", "newest", "optimized"
LISTED_MAPS: tuple[str, ...] = (MAP_RAW, MAP_NEWEST, MAP_OPTIMIZED)


@dataclass(frozen=True)
class ServedMap:
    """The map of an upload that is served (``UploadRepository.newest_maps``): ``version`` 0 the raw map, n >= 1
    the n-th optimized one; ``producer`` the upload's model or the optimizing model's id; ``job_id`` the reencode
    job that wrote it (None for the raw map); its elements in order and their bounding boxes (minlon, minlat,
    maxlon, maxlat rows)."""

    version: int
    producer: str
    job_id: int | None
    elements: list[ElementRow]
    bounds: NDArray[np.float64]


class ElementKey(NamedTuple):
    """Where an element sits in ``MapRepository.list_elements`` order: imported map elements (phase 0) by id, then
    upload elements (phase 1) by (upload row id, position in the upload) -- or, listing every optimized map
    (phase 2), by (``upload_maps`` row id, position in that map)."""

    phase: int
    id: int
    pos: int = 0


@dataclass(frozen=True)
class ElementRow:
    """A stored element. Imported: ``id`` is its row id. From an upload: ``id`` = ``upload_pk`` is its upload's
    row id, ``upload_id`` that upload's public id and ``index`` its position in the upload."""

    id: int
    layer: str
    cls: str
    wkb: bytes
    score: float | None
    attributes: dict[str, Any] | None
    upload_pk: int | None = None
    source: str | None = None
    version: str | None = None
    upload_id: str | None = None
    index: int = 0
    # Provenance for GET /v1/elements (set by MapRepository.list_elements): the upload's vehicle, trip and frame time,
    # or the imported version's import time.
    vehicle_id: str | None = None
    trip_id: str | None = None
    timestamp: datetime | None = None
    # Which map of its upload an upload element belongs to (listings): 0 the raw map, n >= 1 the n-th optimized
    # map; who made it (the upload's model, or the optimizing model's id) and, for an optimized map, which job;
    # the upload's newest map version (0: none optimized yet). ``map_pk``: the optimized map's row id, set only
    # when listing by map (phase 2 keys).
    map_version: int | None = None
    producer: str | None = None
    job_id: int | None = None
    latest_version: int | None = None
    map_pk: int | None = None

    @property
    def key(self) -> ElementKey:
        if self.upload_pk is None:
            return ElementKey(0, self.id)
        if self.map_pk is not None:
            return ElementKey(2, self.map_pk, self.index)
        return ElementKey(1, self.upload_pk, self.index)


@dataclass(frozen=True)
class KeyRow:
    id: int
    role: str
    vehicle_id: str | None
    revoked: bool


@dataclass(frozen=True)
class ImportResult:
    source: str
    version: str
    layer: str
    elements: int
    status: str  # "imported" | "unchanged"
    version_id: int


@dataclass(frozen=True)
class BBox:
    minlon: float
    minlat: float
    maxlon: float
    maxlat: float

    @property
    def area_deg2(self) -> float:
        return (self.maxlon - self.minlon) * (self.maxlat - self.minlat)


@dataclass
class UploadOutcome:
    row: UploadRow
    created: bool
    extra: dict[str, Any] = field(default_factory=dict)


class StoreConflict(Exception):
    """The same idempotency key (upload id, or source + version) with different content."""
