"""OpenStreetMap extracts (.osm.pbf, or plain .osm XML) read with osmium: the SD layer is real OSM.

SD road centerlines are the ways of the drivable highway classes (``DRIVABLE``; tracks, paths, footways,
cycleways, steps, platforms and construction are not roads for cars), with their tags. A way whose nodes
fall partly outside the extract is kept as its runs of located nodes. With ``synthesize_hd`` the HD layer is
built from these ways by ``model.worlds.synth`` and is called synthesized HD everywhere.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from model.conventions import CENTERLINE, DRIVABLE_HIGHWAYS, LAYER_SD
from model.geometry.frames import GeoPose, wgs84_to_ego
from model.worlds.errors import WorldSourceError
from model.worlds.records import MapElementRecord
from model.worlds.world import (
    NO_HD,
    SYNTHESIZED,
    MapWorld,
    WorldMeta,
    elements_from_records,
    elements_from_xy,
)

F64 = NDArray[np.float64]

LICENCE = "ODbL 1.0, (c) OpenStreetMap contributors"
DRIVABLE = DRIVABLE_HIGHWAYS
KEPT_TAGS = (
    "highway", "lanes", "oneway", "name", "junction", "lanes:forward", "lanes:backward",
    "layer", "bridge", "tunnel", "ref", "maxspeed", "service", "area",
)  # fmt: skip


@dataclass
class OsmWay:
    osm_id: int
    tags: dict[str, str]
    node_ids: NDArray[np.int64]
    lonlat: F64
    xy: F64 = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class OsmData:
    roads: list[OsmWay]
    crossing_ways: list[OsmWay]  # footway=crossing
    crossing_nodes: list[tuple[int, F64, dict[str, str]]]  # highway=crossing: (id, lonlat (2,), tags)
    origin: tuple[float, float] = (0.0, 0.0)  # (lat, lon) of the world frame
    crossing_xy: F64 = field(default_factory=lambda: np.zeros((0, 2)))
    skipped: tuple[tuple[str, int], ...] = ()  # (reason, count) of ways or parts not read (WorldMeta.skipped)


SKIP_SHORT_ROAD = "drivable way (or part) with fewer than 2 nodes inside the extract"
SKIP_SHORT_CROSSING = "crossing way (or part) with fewer than 2 nodes inside the extract"


def _runs(way: Any) -> tuple[list[tuple[list[int], list[tuple[float, float]]]], int]:
    """Runs of consecutive nodes with a location (extract edges cut ways), and how many runs were too short
    for a line (fewer than 2 located nodes: a way that only touches the extract)."""
    runs: list[tuple[list[int], list[tuple[float, float]]]] = [([], [])]
    for n in way.nodes:
        if n.location.valid():
            runs[-1][0].append(n.ref)
            runs[-1][1].append((n.lon, n.lat))
        elif runs[-1][0]:
            runs.append(([], []))
    kept = [r for r in runs if len(r[0]) >= 2]
    return kept, sum(1 for r in runs if 0 < len(r[0]) < 2) + (not kept and not any(r[0] for r in runs))


def read_osm(path: Path) -> OsmData:
    import osmium

    roads: list[OsmWay] = []
    cways: list[OsmWay] = []
    cnodes: list[tuple[int, F64, dict[str, str]]] = []
    skipped: dict[str, int] = {}
    try:
        fp = osmium.FileProcessor(str(path)).with_locations()
        obj: Any
        for obj in fp:
            if obj.is_node():
                if obj.tags.get("highway") == "crossing" and obj.location.valid():
                    cnodes.append((obj.id, np.array([obj.lon, obj.lat]), dict(obj.tags)))
            elif obj.is_way():
                hw = obj.tags.get("highway")
                if hw is None:
                    continue
                road = hw in DRIVABLE and obj.tags.get("area") != "yes"
                crossing = obj.tags.get("footway") == "crossing"
                if not (road or crossing):
                    continue
                tags = {k: obj.tags[k] for k in KEPT_TAGS if k in obj.tags}
                runs, short = _runs(obj)
                if short:
                    key = SKIP_SHORT_ROAD if road else SKIP_SHORT_CROSSING
                    skipped[key] = skipped.get(key, 0) + short
                for ids, ll in runs:
                    w = OsmWay(obj.id, tags, np.asarray(ids, dtype=np.int64), np.asarray(ll, dtype=np.float64))
                    (roads if road else cways).append(w)
    except RuntimeError as exc:  # osmium's reader errors
        raise WorldSourceError(f"{path}: not a readable OSM file ({exc})") from exc
    data = OsmData(roads, cways, cnodes, skipped=tuple(sorted(skipped.items())))
    if not roads:
        raise WorldSourceError(f"{path}: no drivable highway ways")
    allll = np.concatenate([w.lonlat for w in roads])
    lo, hi = allll.min(axis=0), allll.max(axis=0)
    data.origin = (float(lo[1] + hi[1]) / 2.0, float(lo[0] + hi[0]) / 2.0)
    opose = GeoPose(data.origin[0], data.origin[1], 0.0)
    for w in roads + cways:
        x, y = wgs84_to_ego(opose, w.lonlat[:, 0], w.lonlat[:, 1])
        w.xy = np.stack([x, y], axis=1)
    if cnodes:
        nodes_ll = np.stack([c[1] for c in cnodes])
        x, y = wgs84_to_ego(opose, nodes_ll[:, 0], nodes_ll[:, 1])
        data.crossing_xy = np.stack([x, y], axis=1)
    return data


def _version(path: Path) -> str:
    import osmium

    stamp = ""
    try:
        header = osmium.io.Reader(str(path), osmium.osm.osm_entity_bits.NOTHING).header()
        stamp = header.get("osmosis_replication_timestamp", "")
    except RuntimeError:
        pass
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return f"{stamp}-{digest}" if stamp else digest


def sd_records(data: OsmData) -> list[MapElementRecord]:
    return [MapElementRecord(LAYER_SD, CENTERLINE, w.lonlat, {"osm_id": w.osm_id, **w.tags}) for w in data.roads]


def load_osm(path: str | Path, synthesize_hd: bool = False) -> MapWorld:
    """SD centerlines of an OSM extract; with ``synthesize_hd``, plus the synthesized HD layer."""
    path = Path(path)
    data = read_osm(path)
    name = path.name.split(".")[0][:64] or "osm"
    version = _version(path)
    meta = WorldMeta(name=name, source="osm", licence=LICENCE, version=version, hd_provenance=NO_HD,
                     skipped=data.skipped)  # fmt: skip
    records = sd_records(data)
    if not synthesize_hd:
        return MapWorld.from_records(records, meta, origin=data.origin)
    from model.worlds.synth import SYNTH_VERSION
    from model.worlds.synth import synthesize_hd as synth

    meta = WorldMeta(name, "osm", LICENCE, f"{version}+synth{SYNTH_VERSION}", hd_provenance=SYNTHESIZED,
                     skipped=data.skipped)  # fmt: skip
    elements = elements_from_records(data.origin, records) + elements_from_xy(data.origin, synth(data))
    return MapWorld(meta, data.origin, elements)
