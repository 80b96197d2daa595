"""``load_world(path)``: one entry point that recognises the source format."""

from __future__ import annotations

from pathlib import Path

from model.worlds.errors import WorldSourceError
from model.worlds.world import MapWorld

FORMATS = (
    "an Argoverse 2 folder (sensor log or motion-forecasting scenario), a Lanelet2 .osm file, an OpenDRIVE .xodr "
    "file, or an OpenStreetMap .osm.pbf / .osm file"
)


def detect_format(path: Path) -> str:
    """``"av2"``, ``"lanelet2"``, ``"opendrive"`` or ``"osm"``; raises WorldSourceError when it is none of them.

    Both AV2 layouts are ``"av2"`` (one kind for ``--source av2:...``); ``model.worlds.av2.av2_layout``
    tells a sensor log from a forecasting scenario."""
    if not path.exists():
        raise WorldSourceError(f"{path}: no such file or folder")
    if path.is_dir():
        from model.worlds.av2 import av2_layout

        if av2_layout(path) is not None:
            return "av2"
        raise WorldSourceError(
            f"{path}: a folder but not an Argoverse 2 log (no map/log_map_archive_*.json) nor a forecasting "
            "scenario (no log_map_archive_*.json beside a scenario_*.parquet)"
        )
    name = path.name.lower()
    if name.endswith(".xodr"):
        return "opendrive"
    if name.endswith(".osm.pbf") or name.endswith(".pbf"):
        return "osm"
    if name.endswith(".osm"):
        with path.open("rb") as f:
            head = f.read(1 << 20)
        if b"lanelet" in head or _mentions_lanelet(path):
            return "lanelet2"
        return "osm"
    raise WorldSourceError(f"{path}: unknown map format (expected {FORMATS})")


def _mentions_lanelet(path: Path) -> bool:
    """Lanelet relations come after all nodes and ways; look through the whole file, in blocks."""
    tail = b""
    with path.open("rb") as f:
        while block := f.read(1 << 20):
            if b"'lanelet'" in tail + block or b'"lanelet"' in tail + block:
                return True
            tail = block[-16:]
    return False


def load_world(path: str | Path, synthesize_hd: bool = False) -> MapWorld:
    """Load a map source as a MapWorld. ``synthesize_hd`` (OSM only) adds the synthesized HD layer."""
    path = Path(path)
    fmt = detect_format(path)
    if synthesize_hd and fmt != "osm":
        raise WorldSourceError(f"{path}: --synthesize-hd applies to OpenStreetMap sources only, this is {fmt}")
    if fmt == "av2":
        from model.worlds.av2 import load_av2

        return load_av2(path)
    if fmt == "opendrive":
        from model.worlds.opendrive import load_opendrive

        return load_opendrive(path)
    if fmt == "lanelet2":
        from model.worlds.lanelet2_osm import load_lanelet2

        return load_lanelet2(path)
    from model.worlds.osm import load_osm

    return load_osm(path, synthesize_hd=synthesize_hd)
