"""Sources of vector-map patches for UVE pre-training.

A source is anything with ``len()`` and ``[i] -> PriorMap`` (:class:`PatchSource`); the map-worlds data can plug
in by implementing it. Built in: procedurally generated road patches (``synthetic:N[:SEED]``), patches cut from
real map files (``world:N[:SEED]:PATHS``) and files.

File formats (both hold a list of patches; a patch is a list of vectors, ego frame, metres):

- JSON: ``{"format": "priordrive-uve-patches", "version": 1, "patches": [{"vectors": [{"points": [[x, y], ...],
  "cls": "divider", "layer": "hd", "local_index": 0, "score": null, "age": null}, ...]}, ...]}``; ``cls`` is a
  class name or id of ``model.conventions.CLASS_IDS``; ``layer`` one of ``sd``/``hd``/``local``; the last four
  keys are optional.
- NPZ (``allow_pickle=False``): ``points`` (N, 2) float, ``vector_offsets`` (n_vec + 1) int into points,
  ``patch_offsets`` (n_patch + 1) int into vectors, ``cls`` (n_vec) int, ``layer`` (n_vec) str,
  ``local_index`` (n_vec) int, ``score`` and ``age`` (n_vec) float with NaN = absent.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import shapely

from model.conventions import (
    BOUNDARY,
    CENTERLINE,
    CLASS_IDS,
    DEFAULT_WINDOW,
    DIVIDER,
    HD_CLASSES,
    LAYER_HD,
    LAYER_LOCAL,
    LAYER_SD,
    LOCAL_MAX_MAPS,
    PED_CROSSING,
    Window,
)
from model.geometry.clip import clip_elements
from model.uve.packing import PriorMap, PriorVector
from model.worlds.gt import frame_gt
from model.worlds.loader import detect_format
from model.worlds.poses import sample_poses
from model.worlds.world import MapWorld

FILE_FORMAT = "priordrive-uve-patches"
FILE_VERSION = 1
SYNTHETIC_PREFIX = "synthetic:"
WORLD_PREFIX = "world:"


@runtime_checkable
class PatchSource(Protocol):
    """Random-access collection of vector-map patches in the ego frame."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> PriorMap: ...


@dataclass(frozen=True)
class RoadParams:
    """Ranges of the procedural road generator (metres, radians)."""

    lane_width: tuple[float, float] = (3.0, 3.75)
    lanes_per_side: tuple[int, int] = (1, 2)
    max_curvature: float = 1.0 / 60.0
    lateral_offset: float = 8.0  # road centre passes within this distance of the ego, across travel
    heading_spread: float = 0.5  # main road heading ~ U(-spread, spread) around ego x
    shoulder: float = 0.5
    p_crossing: float = 0.6
    crossing_width: tuple[float, float] = (3.0, 5.0)
    p_second_road: float = 0.35
    sd_offset_std: float = 1.5  # OpenStreetMap centerlines are metres off the surveyed road
    p_local: float = 0.4  # an HD element is relabelled as coming from an online local map
    step: float = 1.0  # sampling step of generated curves
    half_length: float = 60.0  # generated curves span [-half_length, half_length] along the road


class SyntheticPatches:
    """Road-like patches: one road (sometimes a crossing second one) with boundaries, lane dividers, ped
    crossings and an offset SD centerline, clipped to the window. Patch ``i`` depends only on (seed, i)."""

    def __init__(self, n: int, seed: int = 0, window: Window = DEFAULT_WINDOW, params: RoadParams | None = None):
        self.n, self.seed, self.window, self.params = n, seed, window, params or RoadParams()

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> PriorMap:
        if not 0 <= index < self.n:
            raise IndexError(index)
        return _synthetic_patch(np.random.default_rng([self.seed, index]), self.window, self.params)


def _road(rng: np.random.Generator, p: RoadParams, heading: float, offset: np.ndarray) -> dict:
    s = np.arange(-p.half_length, p.half_length + p.step / 2, p.step)
    kappa = rng.uniform(-p.max_curvature, p.max_curvature)
    theta = heading + kappa * s
    # Integrate the heading (ds = step) and centre the curve on ``offset`` at s = 0.
    xy = np.cumsum(np.stack([np.cos(theta), np.sin(theta)], axis=1) * p.step, axis=0)
    xy = xy - xy[len(s) // 2] + offset
    normal = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    w = rng.uniform(*p.lane_width)
    left, right = (int(rng.integers(p.lanes_per_side[0], p.lanes_per_side[1] + 1)) for _ in range(2))
    lines = {
        BOUNDARY: [xy + normal * (left * w + p.shoulder), xy - normal * (right * w + p.shoulder)],
        DIVIDER: [xy + normal * (k * w) for k in range(-right + 1, left)],
    }
    half_l, half_r = left * w + p.shoulder, right * w + p.shoulder
    polygon = shapely.Polygon(np.concatenate([xy + normal * half_l, (xy - normal * half_r)[::-1]]))
    return {
        "center": xy,
        "normal": normal,
        "theta": theta,
        "lines": lines,
        "polygon": polygon,
        "half": (half_l, half_r),
    }


def _crossing(rng: np.random.Generator, p: RoadParams, road: dict, window: Window) -> np.ndarray:
    """A closed rectangle across the road at a random station inside the window."""
    inside = np.flatnonzero(
        (np.abs(road["center"][:, 0]) < window.range_x) & (np.abs(road["center"][:, 1]) < window.range_y)
    )
    i = int(rng.choice(inside)) if len(inside) else len(road["center"]) // 2
    c, n, th = road["center"][i], road["normal"][i], road["theta"][i]
    t = np.array([np.cos(th), np.sin(th)]) * rng.uniform(*p.crossing_width) / 2
    hl, hr = road["half"]
    ring = np.array([c + n * hl - t, c + n * hl + t, c - n * hr + t, c - n * hr - t])
    return np.concatenate([ring, ring[:1]])


def _cut(lines: list[np.ndarray], polygon: shapely.Geometry) -> list[np.ndarray]:
    """Parts of ``lines`` outside ``polygon`` (a boundary stops where another road begins)."""
    out: list[np.ndarray] = []
    for line in lines:
        rest = shapely.difference(shapely.LineString(line), polygon)
        out += [np.asarray(g.coords) for g in shapely.get_parts(rest) if g.length > 0]
    return out


def _as_prior(cls: str, piece: np.ndarray, rng: np.random.Generator, p: RoadParams) -> PriorVector:
    """SD centerlines stay SD; an HD element is sometimes relabelled as an online local-map element (with a
    score and an age in days), so that pre-training sees every source layer."""
    if cls == CENTERLINE:
        return PriorVector(piece, cls, layer=LAYER_SD)
    if rng.random() < p.p_local:
        return PriorVector(
            piece,
            cls,
            layer=LAYER_LOCAL,
            local_index=int(rng.integers(LOCAL_MAX_MAPS)),
            score=float(rng.uniform(0.3, 1.0)),
            age=float(rng.exponential(30.0)),
        )
    return PriorVector(piece, cls, layer=LAYER_HD, age=float(rng.exponential(365.0)))


def _synthetic_patch(rng: np.random.Generator, window: Window, p: RoadParams) -> list[PriorVector]:
    main = _road(
        rng,
        p,
        rng.uniform(-p.heading_spread, p.heading_spread),
        np.array([rng.uniform(-window.range_x, window.range_x) / 2, rng.uniform(-1, 1) * p.lateral_offset]),
    )
    roads = [main]
    if rng.random() < p.p_second_road:
        roads.append(
            _road(
                rng,
                p,
                main["theta"][len(main["theta"]) // 2] + rng.uniform(np.pi / 3, 2 * np.pi / 3),
                np.array([rng.uniform(-0.6, 0.6) * window.range_x, 0.0]),
            )
        )
    elems: list[tuple[str, np.ndarray]] = []
    for i, road in enumerate(roads):
        others = [r["polygon"] for j, r in enumerate(roads) if j != i]
        for cls in (BOUNDARY, DIVIDER):
            lines = road["lines"][cls]
            if others:
                lines = _cut(lines, shapely.union_all(others))
            elems += [(cls, line) for line in lines]
        if rng.random() < p.p_crossing:
            elems.append((PED_CROSSING, _crossing(rng, p, road, window)))
        sd = road["center"] + rng.normal(0.0, p.sd_offset_std, 2)
        elems.append((CENTERLINE, sd[:: max(1, int(rng.integers(3, 8)))]))  # SD lines are sparse
    parts = clip_elements([e[1] for e in elems], [e[0] == PED_CROSSING for e in elems], window)
    vectors = [_as_prior(cls, piece, rng, p) for (cls, _), pieces in zip(elems, parts, strict=True) for piece in pieces]
    order = rng.permutation(len(vectors))
    return [vectors[i] for i in order]


class WorldPatches:
    """Patches cut from real map worlds (``model.worlds``) at poses along their lane centerlines: the HD layer
    as the frame's ground truth (MapTR vectorization), the SD layer clipped to the window, HD elements
    relabelled as local-map elements as in the generated source. Patch ``i`` depends only on (seed, i).

    Only train-split places belong here (the OSM worlds): pre-training on the test maps would be training on
    the test split."""

    def __init__(self, worlds: Sequence[MapWorld], n: int, seed: int = 0, window: Window = DEFAULT_WINDOW,
                 params: RoadParams | None = None):  # fmt: skip
        if not worlds:
            raise ValueError("no worlds to cut patches from")
        self.worlds, self.n, self.seed, self.window = list(worlds), n, seed, window
        self.params = params or RoadParams()
        self._poses = [sample_poses(w, n, seed=seed + k) for k, w in enumerate(self.worlds)]

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> PriorMap:
        if not 0 <= index < self.n:
            raise IndexError(index)
        k = index % len(self.worlds)  # interleave worlds so that a held-out tail has all of them
        world, pose = self.worlds[k], self._poses[k][index]
        rng = np.random.default_rng([self.seed, index])
        gt = frame_gt(world, pose, self.window)
        elems = [(HD_CLASSES[int(label)], line) for label, line in zip(gt.labels, gt.polylines, strict=True)]
        x0, y0, yaw = world.pose_to_world(pose)
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s], [s, c]])  # ego = (world - origin) @ rot
        reach = float(np.hypot(self.window.range_x, self.window.range_y))
        sd = [(e.xy - (x0, y0)) @ rot for e in world.near(pose, reach, layer=LAYER_SD)]
        elems += [(CENTERLINE, piece) for parts in clip_elements(sd, [False] * len(sd), self.window) for piece in parts]
        vectors = [_as_prior(cls, np.asarray(line), rng, self.params) for cls, line in elems]
        return [vectors[i] for i in rng.permutation(len(vectors))]


class ListSource:
    """Patches held in memory (what the file loaders return)."""

    def __init__(self, patches: Sequence[PriorMap]):
        self.patches = list(patches)

    def __len__(self) -> int:
        return len(self.patches)

    def __getitem__(self, index: int) -> PriorMap:
        return self.patches[index]


def _vector_to_json(v: PriorVector) -> dict:
    return {
        "points": np.asarray(v.points, dtype=float).tolist(),
        "cls": v.cls,
        "layer": v.layer,
        "local_index": v.local_index,
        "score": v.score,
        "age": v.age,
    }


def save_patches(path: str | Path, patches: Sequence[PriorMap]) -> None:
    """Write patches as ``.json`` or ``.npz`` (by suffix) in the documented format."""
    path = Path(path)
    if path.suffix == ".json":
        doc = {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "patches": [{"vectors": [_vector_to_json(v) for v in patch]} for patch in patches],
        }
        path.write_text(json.dumps(doc))
        return
    if path.suffix != ".npz":
        raise ValueError(f"unsupported patch file suffix {path.suffix!r} (use .json or .npz)")
    vecs = [v for patch in patches for v in patch]
    pts = [np.asarray(v.points, dtype=np.float64).reshape(-1, 2) for v in vecs]
    np.savez_compressed(
        path,
        points=np.concatenate(pts) if pts else np.zeros((0, 2)),
        vector_offsets=np.concatenate([[0], np.cumsum([len(q) for q in pts])]).astype(np.int64),
        patch_offsets=np.concatenate([[0], np.cumsum([len(p) for p in patches])]).astype(np.int64),
        cls=np.array([CLASS_IDS[v.cls] if isinstance(v.cls, str) else int(v.cls) for v in vecs], dtype=np.int64),
        layer=np.array([v.layer for v in vecs], dtype="<U8"),
        local_index=np.array([v.local_index for v in vecs], dtype=np.int64),
        score=np.array([np.nan if v.score is None else v.score for v in vecs], dtype=np.float64),
        age=np.array([np.nan if v.age is None else v.age for v in vecs], dtype=np.float64),
    )


def _opt(x: float) -> float | None:
    return None if np.isnan(x) else float(x)


def load_patches(path: str | Path) -> ListSource:
    path = Path(path)
    if path.suffix == ".json":
        doc = json.loads(path.read_text())
        if doc.get("format") != FILE_FORMAT or doc.get("version") != FILE_VERSION:
            raise ValueError(f"{path}: not a {FILE_FORMAT} v{FILE_VERSION} file")
        return ListSource(
            [
                [
                    PriorVector(
                        np.asarray(v["points"], dtype=np.float64),
                        v["cls"],
                        v.get("layer", LAYER_HD),
                        int(v.get("local_index", 0)),
                        v.get("score"),
                        v.get("age"),
                    )
                    for v in patch["vectors"]
                ]
                for patch in doc["patches"]
            ]
        )
    if path.suffix != ".npz":
        raise ValueError(f"unsupported patch file suffix {path.suffix!r} (use .json or .npz)")
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    vo, po = d["vector_offsets"], d["patch_offsets"]
    vecs = [
        PriorVector(
            d["points"][vo[i] : vo[i + 1]],
            int(d["cls"][i]),
            str(d["layer"][i]),
            int(d["local_index"][i]),
            _opt(d["score"][i]),
            _opt(d["age"][i]),
        )
        for i in range(len(vo) - 1)
    ]
    return ListSource([vecs[po[j] : po[j + 1]] for j in range(len(po) - 1)])


def open_source(spec: str, window: Window = DEFAULT_WINDOW) -> PatchSource:
    """``synthetic:N[:SEED]`` (generated), ``world:N[:SEED]:PATH[,PATH...]`` (cut from map files; OpenStreetMap
    files get their synthesized HD layer) or a path to a ``.json`` / ``.npz`` patch file."""
    if spec.startswith(SYNTHETIC_PREFIX):
        parts = spec[len(SYNTHETIC_PREFIX) :].split(":")
        try:
            n, seed = int(parts[0]), int(parts[1]) if len(parts) > 1 else 0
        except (ValueError, IndexError) as e:
            raise ValueError(f"bad synthetic source {spec!r}; expected synthetic:N or synthetic:N:SEED") from e
        if n <= 0 or len(parts) > 2:
            raise ValueError(f"bad synthetic source {spec!r}")
        return SyntheticPatches(n, seed, window)
    if spec.startswith(WORLD_PREFIX):
        return _open_worlds(spec, window)
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"no patch file {path}")
    return load_patches(path)


def _open_worlds(spec: str, window: Window) -> WorldPatches:
    from model.worlds.loader import load_world

    parts = spec[len(WORLD_PREFIX) :].split(":", 2)
    try:
        n = int(parts[0])
        seed = int(parts[1]) if len(parts) == 3 else 0
        paths = parts[-1].split(",")
    except ValueError as e:
        raise ValueError(f"bad world source {spec!r}; expected world:N[:SEED]:PATH[,PATH...]") from e
    if n <= 0 or len(parts) < 2 or not all(paths):
        raise ValueError(f"bad world source {spec!r}; expected world:N[:SEED]:PATH[,PATH...]")
    for path in paths:
        if not Path(path).exists():
            raise FileNotFoundError(f"no map file {path}")
    worlds = [load_world(path, synthesize_hd=detect_format(Path(path)) == "osm") for path in paths]
    return WorldPatches(worlds, n, seed, window)
