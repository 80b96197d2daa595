"""SD road centerlines from an OpenStreetMap file (osmium): one record per drivable highway way."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import osmium
from numpy.typing import NDArray

from model.conventions import DRIVABLE_HIGHWAYS, SD_TAGS


@dataclass(frozen=True)
class SdRoad:
    osm_id: int
    lonlat: NDArray[np.float64]  # (N, 2)
    tags: dict[str, str]


def read_sd_roads(path: str | Path) -> Iterator[SdRoad]:
    """Drivable ways with at least two located nodes; tags limited to ``SD_TAGS``."""
    fp = (
        osmium.FileProcessor(str(path), osmium.osm.NODE | osmium.osm.WAY)
        .with_locations()
        .with_filter(osmium.filter.EntityFilter(osmium.osm.WAY))
        .with_filter(osmium.filter.KeyFilter("highway"))
    )
    for obj in fp:
        if not isinstance(obj, osmium.osm.Way):
            continue
        highway = obj.tags.get("highway")
        if highway not in DRIVABLE_HIGHWAYS or obj.tags.get("area") == "yes":
            continue
        pts = [(n.lon, n.lat) for n in obj.nodes if n.location.valid()]
        if len(pts) < 2:
            continue
        tags = {k: obj.tags[k] for k in SD_TAGS if k in obj.tags}
        yield SdRoad(int(obj.id), np.asarray(pts, dtype=np.float64), tags)
