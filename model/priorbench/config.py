"""PriorBench build configuration: the dataset format's constants, world specs, the two presets (``small``,
``full``) and ``--source`` builds (docs/priorbench.md). The build itself is ``model.priorbench.build``."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from model.conventions import DEFAULT_WINDOW, Window
from model.priorbench.hdex import HdExConfig
from model.priorbench.lidar_config import LidarConfig
from model.priorbench.occluders import OccluderConfig
from model.priorbench.sd import SdConfig
from model.priorbench.splits import SplitConfig, WorldSplit
from model.priorbench.standin import StandInConfig
from model.priorbench.trips import TripConfig
from model.priors.retrieval import RetrievalConfig
from model.worlds.loader import detect_format

FORMAT = "priordrive-bench"
# 5: HD-EX map records of one line (meeting end to end, ``model.geometry.join``) share one offset and shift;
# 4: GT dividers and boundaries joined across map records where they meet end to end (model.worlds.gt);
# 3: SD / HD-EX priors cut from their WGS84 records as the store cuts them; 2: accumulated sweeps with a per-point
# time lag (``sweep_lag``), priors cut like GT in the world frame; 1: one sweep, no lag
FORMAT_VERSION = 5
READABLE_FORMAT_VERSIONS = (1, 2, 3, 4, 5)
MANIFEST = "manifest.json"
SOURCE_KINDS = ("av2", "lanelet2", "opendrive", "osm")
SIZES = ("small", "full")
HDEX_PAPER, HDEX_OUTDATED = "paper", "outdated"
MAX_WINDOW_HALF_M = 75.0  # the simulated LiDAR reaches 80 m: a window's half-range stays inside it


class BenchBuildError(ValueError):
    """Bad build input (a source, a size, a split name); the message names the option."""


@dataclass(frozen=True)
class WorldSpec:
    """One map source: ``path`` (absolute, or relative to the data folder), its ``kind``, how it is split, and
    how many routes / trips it gets."""

    path: str
    kind: str
    split: WorldSplit
    num_routes: int = 4
    trips_per_route: int = 3
    route_length_m: float = 400.0


@dataclass(frozen=True)
class BuildConfig:
    size: str
    seed: int
    worlds: tuple[WorldSpec, ...]
    split: SplitConfig = field(default_factory=SplitConfig)
    trips: TripConfig = field(default_factory=TripConfig)
    sd: SdConfig = field(default_factory=SdConfig)
    hdex_paper: HdExConfig = field(default_factory=lambda: HdExConfig(mode=HDEX_PAPER))
    hdex_outdated: HdExConfig = field(default_factory=lambda: HdExConfig(mode=HDEX_OUTDATED))
    standin: StandInConfig = field(default_factory=StandInConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    weather_p: tuple[float, float, float] = (0.8, 0.12, 0.08)  # clear, rain, fog per trip
    occluders: OccluderConfig = field(default_factory=OccluderConfig)
    occluder_anchor_m: float = 40.0  # sampled occluders are redrawn every this far along a trip
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    shard_frames: int = 256
    # The ego window of every frame's GT, priors and stand-in maps (``--window``; the paper's large one is 60 x 30).
    window: Window = DEFAULT_WINDOW

    def seeded(self) -> BuildConfig:
        """Every component's seed set to the build seed (each draws under its own names, so one is enough)."""
        s = self.seed
        return replace(
            self,
            split=replace(self.split, seed=s),
            trips=replace(self.trips, seed=s),
            sd=replace(self.sd, seed=s),
            hdex_paper=replace(self.hdex_paper, seed=s),
            hdex_outdated=replace(self.hdex_outdated, seed=s),
            standin=replace(self.standin, seed=s),
        )


_AV2 = ("3bffdcff-c3a7-38b6-a0f2-64196d130958", "7fab2350-7eaf-3b7e-a39d-6937a4c1bede",
        "adcf7d18-0510-35b0-a2fa-b4cea13a6d76")  # fmt: skip
# Karlsruhe's car lanes form three clusters along the world x axis (about -1600..-1300, -900..-600 and
# +1600..+1700 m): tiles east of this x (the two eastern clusters, ~60 % of the lane length) are test.
_KARLSRUHE_TEST_FROM_X = -1100.0
# Istanbul, McLean (about 1 km across): 300 m tiles, about 40 % of them test (measured on their lane
# centerlines with seed 0: Istanbul 145 test / 1,084 train+val points, McLean 118 / 142).
_TILE_M, _TILE_TEST_FRACTION = 300.0, 0.4
_CARLA = (("Town01", 1), ("Town02", 1), ("Town04", 2), ("Town06", 2), ("Town07", 1), ("Town10HD", 1))
_AACHEN_TRAIN = ("inD_1", "inD_2", "inD_3", "rounD_0", "rounD_1")
_AACHEN_TEST = ("inD_4", "rounD_2")  # one intersection and one roundabout never seen in training
_AV2_FORECASTING_PIT = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"  # Pittsburgh, another block than the sensor logs
_AV2_FORECASTING_ATX = "0a0af725-fbc3-41de-b969-3be718f694e2"  # Austin: a city never seen in training


def preset(size: str, seed: int = 0) -> BuildConfig:
    """The two standard builds. ``full``: every map of the data folder; ``small``: three of them, few short
    trips (for tests)."""
    trainval, test = WorldSplit("trainval"), WorldSplit("test")
    karlsruhe = WorldSplit("partial", test_from_x=_KARLSRUHE_TEST_FROM_X)
    if size == "small":
        worlds: tuple[WorldSpec, ...] = (
            WorldSpec("osm/finland-test.osm.pbf", "osm", trainval, 3, 2, 150.0),
            WorldSpec("lanelet2/mapping_example.osm", "lanelet2", karlsruhe, 4, 2, 150.0),
            WorldSpec(f"av2/{_AV2[2]}", "av2", test, 1, 2, 100.0),
        )
        cfg = BuildConfig(size, seed, worlds, split=SplitConfig(tile_m=300.0), trips=TripConfig(replay_rate_hz=2.0))
    elif size == "full":
        # Real geometry of every kind in training, places unseen in training in test (docs/priorbench.md,
        # "The full preset"): surveyed AV2 and Lanelet2 maps split geographically inside each map (Karlsruhe by
        # its clusters, Istanbul and McLean by tiles) or whole (small places: a whole intersection is one place);
        # whole places test-only (the three Pittsburgh logs, Austin, one Aachen intersection and roundabout);
        # designed OpenDRIVE towns and the OSM-synthesized worlds train / val only (test places stay real).
        # Route counts keep the build near 5k frames at ~0.65 MB each (5 accumulated 64-beam sweeps): about
        # 20 minutes of build on this machine.
        tiles = WorldSplit("tiles", test_fraction=_TILE_TEST_FRACTION, tile_m=_TILE_M)
        worlds = (
            WorldSpec("osm/liechtenstein.osm.pbf", "osm", trainval, 2, 3, 400.0),
            WorldSpec("osm/helsinki.osm.pbf", "osm", trainval, 2, 3, 400.0),
            WorldSpec("osm/finland-test.osm.pbf", "osm", trainval, 1, 3, 400.0),
            *(WorldSpec(f"opendrive/carla/{town}.xodr", "opendrive", trainval, n, 3, 300.0) for town, n in _CARLA),
            WorldSpec("lanelet2/mapping_example.osm", "lanelet2", karlsruhe, 5, 3, 300.0),
            WorldSpec("lanelet2/istanbul-autoware.osm", "lanelet2", tiles, 4, 3, 300.0),
            WorldSpec("lanelet2/tfhrc-mclean.osm", "lanelet2", tiles, 3, 3, 300.0),
            WorldSpec("lanelet2/borregas-ave.osm", "lanelet2", trainval, 1, 3, 200.0),
            *(
                WorldSpec(f"lanelet2/aachen-tactics2d/{n}.osm", "lanelet2", trainval, 1, 3, 200.0)
                for n in _AACHEN_TRAIN
            ),
            *(WorldSpec(f"lanelet2/aachen-tactics2d/{n}.osm", "lanelet2", test, 2, 3, 200.0) for n in _AACHEN_TEST),
            WorldSpec(f"av2-forecasting/{_AV2_FORECASTING_PIT}", "av2", trainval, 1, 3, 200.0),
            WorldSpec(f"av2-forecasting/{_AV2_FORECASTING_ATX}", "av2", test, 2, 3, 200.0),
            *(WorldSpec(f"av2/{log}", "av2", test, 1, 3, 300.0) for log in _AV2),
        )
        cfg = BuildConfig(size, seed, worlds)
    else:
        raise BenchBuildError(f"--size: expected one of {', '.join(SIZES)}, got {size!r}")
    return cfg.seeded()


def parse_source(text: str, split: str) -> WorldSpec:
    """``KIND:PATH`` of ``--source`` -> a WorldSpec whose frames all go to ``split``."""
    kind, sep, path = text.partition(":")
    if not sep or kind not in SOURCE_KINDS or not path:
        raise BenchBuildError(f"--source: expected KIND:PATH with KIND one of {', '.join(SOURCE_KINDS)}, got {text!r}")
    p = Path(path)
    if not p.exists():
        raise BenchBuildError(f"--source {text}: no such file or folder: {p}")
    try:
        found = detect_format(p)
    except ValueError as exc:
        raise BenchBuildError(f"--source {text}: {exc}") from None
    if found != kind:
        raise BenchBuildError(f"--source {text}: {p} is a {found} map, not {kind}")
    return WorldSpec(str(p.resolve()), kind, WorldSplit("fixed", fixed=split))


def sources_config(sources: list[str], split: str, seed: int = 0) -> BuildConfig:
    if not sources:
        raise BenchBuildError("--source: give at least one KIND:PATH")
    specs = tuple(parse_source(s, split) for s in sources)
    if not split or not all(c.isalnum() or c in "-_" for c in split):
        raise BenchBuildError(f"--split: a name of letters, digits, '-' and '_' is required, got {split!r}")
    return BuildConfig("custom", seed, specs).seeded()


def parse_window(text: str) -> Window:
    """``--window X,Y``: the window's half-ranges in metres, x forward and y left (the default is 30,15)."""
    try:
        rx, ry = (float(v) for v in text.split(","))
    except ValueError:
        raise BenchBuildError(f"--window: expected X,Y half-ranges in metres such as 60,30, got {text!r}") from None
    if not (0 < rx <= MAX_WINDOW_HALF_M and 0 < ry <= MAX_WINDOW_HALF_M):
        raise BenchBuildError(f"--window: half-ranges must lie in (0, {MAX_WINDOW_HALF_M:g}] m, got {text!r}")
    return Window(rx, ry)
