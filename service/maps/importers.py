"""Map imports: GeoJSON or a ``MapWorld`` (model/worlds: OSM, Argoverse 2, Lanelet2) -> ``NewElement`` records
-> the store, in the caller's transaction.

Idempotent per (source, version): re-importing the same content is a no-op, other content under an existing
version is refused. A new file format is a loader in model/worlds/, not a reader here.
"""

from __future__ import annotations

import gzip
import hashlib
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from sqlalchemy import Connection

from model.conventions import ALL_CLASSES, LAYER_HD, LAYER_SD, RING_CLASSES, SD_CLASSES
from model.worlds import MapWorld
from model.worlds.world import SYNTHESIZED
from service.errors import InvalidInput
from service.repositories import Store
from service.store import NewElement
from service.store.records import ImportResult

MAP_LAYERS = (LAYER_SD, LAYER_HD)
# HD maps may carry lane centerlines besides the three element classes.
_LAYER_CLASSES = {LAYER_SD: SD_CLASSES, LAYER_HD: ALL_CLASSES}


class MapImportError(InvalidInput):
    """A map that cannot be imported; the message names the feature and field. ``pointer``: that place as a JSON
    pointer into the FeatureCollection ("features[3].geometry: ..." -> "/features/3/geometry"), else ""."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message, field)
        m = _WHERE.match(message)
        self.pointer = "" if m is None else re.sub(r"\[(\d+)\]", r"/\1", m.group(1)).replace(".", "/")
        self.pointer = self.pointer if self.pointer.startswith("/") or not self.pointer else "/" + self.pointer


_WHERE = re.compile(r"^(features\[\d+\](?:\.\w+|\[\d+\])*)")


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _coords(raw: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(raw)
    except (TypeError, ValueError):
        raise MapImportError(f"{where}: coordinates must be numbers") from None
    if arr.dtype.kind not in "iuf":  # strict: "9.52" (a string) or true is no coordinate
        raise MapImportError(f"{where}: coordinates must be numbers")
    arr = arr.astype(np.float64)
    if arr.ndim != 2 or arr.shape[1] < 2 or len(arr) < 2:
        raise MapImportError(f"{where}: need at least 2 positions of [lon, lat]")
    arr = arr[:, :2]
    if not np.isfinite(arr).all():
        raise MapImportError(f"{where}: non-finite coordinate")
    if (np.abs(arr[:, 0]) > 180).any() or (np.abs(arr[:, 1]) > 90).any():
        raise MapImportError(f"{where}: longitude/latitude out of range")
    return arr


def geojson_records(data: Any, layer: str) -> list[NewElement]:
    """Features with a ``class`` property; LineString, MultiLineString, Polygon (exterior ring) geometries."""
    if layer not in MAP_LAYERS:
        raise MapImportError(f"layer must be one of {', '.join(MAP_LAYERS)}")
    if (
        not isinstance(data, dict)
        or data.get("type") != "FeatureCollection"
        or not isinstance(data.get("features"), list)
    ):
        raise MapImportError("not a GeoJSON FeatureCollection (need type and features)")
    allowed = _LAYER_CLASSES[layer]
    out: list[NewElement] = []
    for i, feat in enumerate(data["features"]):
        where = f"features[{i}]"
        if not isinstance(feat, dict) or not isinstance(feat.get("geometry"), dict):
            raise MapImportError(f"{where}: not a Feature with a geometry")
        props = feat.get("properties") or {}
        cls = props.get("class")
        if cls not in allowed:
            raise MapImportError(f"{where}.properties.class: {cls!r} is not a {layer} class ({', '.join(allowed)})")
        attrs = {k: v for k, v in props.items() if k != "class"} or None
        geom = feat["geometry"]
        kind, coords = geom.get("type"), geom.get("coordinates")
        if kind == "LineString":
            lines = [_coords(coords, f"{where}.geometry")]
        elif kind == "MultiLineString" and isinstance(coords, list):
            lines = [_coords(c, f"{where}.geometry[{j}]") for j, c in enumerate(coords)]
        elif kind == "Polygon" and isinstance(coords, list) and coords:
            ring = _coords(coords[0], f"{where}.geometry exterior ring")
            if len(ring) < 4 or not np.array_equal(ring[0], ring[-1]):
                raise MapImportError(f"{where}.geometry: a polygon ring needs >= 4 positions, first = last")
            lines = [ring]
        else:
            raise MapImportError(
                f"{where}.geometry.type: {kind!r} not supported (LineString, MultiLineString, Polygon)"
            )
        for line in lines:
            if cls in RING_CLASSES and not np.array_equal(line[0], line[-1]):
                line = np.concatenate([line, line[:1]])
            out.append(NewElement(cls, line, None, attrs))
    return out


def read_geojson(path: Path) -> Any:
    raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    try:
        return orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        raise MapImportError(f"{path}: malformed JSON ({exc})") from None


@dataclass(frozen=True)
class LayerImport:
    """One layer of a world, as one (source, version) of the store."""

    source: str
    layer: str
    version: str
    licence: str
    records: list[NewElement]


def world_imports(world: MapWorld, source: str | None = None) -> list[LayerImport]:
    """The SD and HD layers of a world as store imports: ``<name>-sd`` and ``<name>-hd`` (``-synth-hd``
    when the HD layer is synthesized), so each source holds one layer and versions stay per layer."""
    meta = world.meta
    base = source or f"{meta.source}-{meta.name}"
    by_layer: dict[str, list[NewElement]] = {}
    for r in world.to_records():
        by_layer.setdefault(r.layer, []).append(NewElement(r.cls, r.lonlat, None, r.attributes or None))
    out = []
    for layer, records in sorted(by_layer.items(), key=lambda kv: kv[0] != LAYER_SD):
        synthesized = layer == LAYER_HD and meta.hd_provenance == SYNTHESIZED
        # The SD layer is the file's own content: its version drops the synthesizer's "+synthN" suffix.
        version = meta.version if synthesized else meta.version.split("+synth")[0]
        suffix = "synth-hd" if synthesized else layer
        out.append(LayerImport(f"{base}-{suffix}"[:64], layer, version[:64], meta.licence, records))
    return out


def run_world_import(
    conn: Connection, store: Store, imports: list[LayerImport], progress: Callable[[int], None] | None = None
) -> list[ImportResult]:
    """Every layer of one world in the caller's transaction: all of them land, or none."""
    for imp in imports:
        _check_names(imp.source, imp.version)
    return [store.maps.import_map(conn, i.source, i.layer, i.version, i.records, i.licence, progress) for i in imports]


def _check_names(source: str, version: str) -> None:
    if not (1 <= len(source) <= 64) or not all(c.isalnum() or c in "._-" for c in source):
        raise MapImportError("source must be 1-64 characters of letters, digits, '.', '_' or '-'")
    if not (1 <= len(version) <= 64):
        raise MapImportError("version must be 1-64 characters")


def run_import(
    conn: Connection,
    store: Store,
    source: str,
    layer: str,
    version: str,
    records: Iterable[NewElement],
    licence: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> ImportResult:
    recs = list(records)
    if not recs:
        raise MapImportError("nothing to import: no elements found")
    _check_names(source, version)
    return store.maps.import_map(conn, source, layer, version, recs, licence, progress)
