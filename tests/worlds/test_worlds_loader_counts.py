"""Where the loaders' hard-coded counts (test_worlds_loaders.py, test_cli.py) come from: each is recounted here
straight from the source file, with another reader than the loader's (json, pyarrow, ElementTree, a plain
osmium pass), so a loader that starts dropping or duplicating elements fails here and not only on a pin.

Counts without a second source (AV2 dividers/boundaries and all Lanelet2 lines, which the loaders assemble
from lane marks) stay pinned in test_worlds_loaders.py with that said there.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from model.conventions import DRIVABLE_HIGHWAYS
from model.worlds.loader import load_world
from model.worlds.stats import world_stats

AV2_A = "av2/3bffdcff-c3a7-38b6-a0f2-64196d130958"


def test_av2_counts_from_the_raw_archive(data: Path) -> None:
    import pyarrow.feather as feather

    log = data / AV2_A
    (archive,) = (log / "map").glob("log_map_archive_*.json")
    raw = json.loads(archive.read_text())
    w = load_world(log)
    c = world_stats(w)["counts"]
    assert c["lane_centerline"] == len(raw["lane_segments"]) == 211
    assert c["ped_crossing"] == len(raw["pedestrian_crossings"]) == 14
    assert w.trajectory is not None
    assert len(w.trajectory) == feather.read_table(log / "city_SE3_egovehicle.feather").num_rows == 2692


def test_lanelet2_centerlines_are_its_lanelets(data: Path) -> None:
    root = ET.parse(data / "lanelet2/mapping_example.osm").getroot()
    lanelets = sum(
        1 for r in root.iter("relation") if any(t.get("k") == "type" and t.get("v") == "lanelet" for t in r.iter("tag"))
    )
    c = world_stats(load_world(data / "lanelet2/mapping_example.osm"))["counts"]
    assert c["lane_centerline"] == lanelets == 371  # every lanelet, of any subtype


def _drivable_runs(path: Path) -> int:
    """Drivable highway ways (not areas) as runs of >= 2 consecutive nodes inside the extract: one osmium
    pass with node locations, counted here rather than by the loader."""
    import osmium

    n = 0
    way: Any
    for way in osmium.FileProcessor(str(path), osmium.osm.NODE | osmium.osm.WAY).with_locations():
        if not way.is_way() or way.tags.get("highway") not in DRIVABLE_HIGHWAYS or way.tags.get("area") == "yes":
            continue
        run = 0
        for node in way.nodes:
            run = run + 1 if node.location.valid() else 0
            n += run == 2  # a run counts once it has its second located node
    return n


@pytest.mark.parametrize(
    ("name", "count"),
    [("liechtenstein", 3942), ("finland-test", 207)],  # finland-test: 215 ways, cut by the extract to 207 runs
)
def test_osm_centerlines_are_the_drivable_ways(data: Path, name: str, count: int) -> None:
    path = data / f"osm/{name}.osm.pbf"
    assert world_stats(load_world(path))["counts"]["centerline"] == _drivable_runs(path) == count
