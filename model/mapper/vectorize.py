"""BEV segmentation -> vector map elements (HDMapNet-style post-processing, no learned instance embedding).

Lines (dividers, boundaries): threshold the class probability, thin it to a one-cell skeleton (scikit-image),
cut the skeleton into branches between end points and junctions, and join branches across a junction where
they continue straight (the way a lane line runs through the spurs and X-crossings its neighbours make in a
raster). Ped crossings are areas: each filled blob's minimum rotated rectangle, as a closed outline. Every element
is resampled to ``num_points`` evenly spaced points and scored by its mean probability.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from shapely import LineString, MultiPoint

from model.conventions import HD_CLASSES, LABEL_IDS

Pixel = tuple[int, int]
_N8: tuple[Pixel, ...] = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
PED = LABEL_IDS["ped_crossing"]


@dataclass(frozen=True)
class VectorizeConfig:
    threshold: float = 0.4  # class probability of a map cell
    min_length_m: float = 3.0  # shorter lines are raster noise
    min_area_m2: float = 2.0  # smaller ped-crossing blobs likewise
    join_cos: float = -0.7  # branches join across a junction when their directions there are this opposite
    direction_px: int = 4  # a branch end's direction: towards the skeleton cell this many steps in
    upsample: int = 2  # the probability map is bilinearly upsampled this much before thinning


@dataclass(frozen=True)
class Element:
    label: int
    score: float
    points: NDArray[np.float64]  # (P, 2) ego metres


def _neighbours(p: Pixel, cells: set[Pixel]) -> list[Pixel]:
    return [q for d in _N8 if (q := (p[0] + d[0], p[1] + d[1])) in cells]


def _branches(skel: NDArray[np.bool_]) -> tuple[list[list[Pixel]], dict[Pixel, int]]:
    """The skeleton cut at its nodes (end points and junction cells): pixel chains from node to node, pure cycles
    as chains whose ends coincide; and each junction cell's cluster id (touching junction cells are one)."""
    from scipy import ndimage  # here, not at the top: scipy + scikit-image cost every server process 0.6 s at start

    cells = {(int(r), int(c)) for r, c in zip(*np.nonzero(skel), strict=True)}
    degree = {p: len(_neighbours(p, cells)) for p in cells}
    junction = np.zeros_like(skel)
    for p, d in degree.items():
        if d >= 3:
            junction[p] = True
    lab, _ = ndimage.label(junction, structure=np.ones((3, 3)))
    cluster = {p: int(lab[p]) for p in cells if lab[p]}
    nodes = {p for p, d in degree.items() if d != 2}
    seen: set[frozenset[Pixel]] = set()
    out: list[list[Pixel]] = []
    for start in nodes:
        for nxt in _neighbours(start, cells):
            if frozenset((start, nxt)) in seen or (nxt in cluster and cluster.get(start) == cluster[nxt]):
                continue
            chain, prev, cur = [start], start, nxt
            seen.add(frozenset((start, nxt)))
            while True:
                chain.append(cur)
                if cur in nodes:
                    break
                step = [q for q in _neighbours(cur, cells) if q != prev and frozenset((cur, q)) not in seen]
                if not step:
                    break
                prev, cur = cur, step[0]
                seen.add(frozenset((prev, cur)))
            out.append(chain)
    # cycles without any node: every cell has two neighbours
    left = {p for p in cells if p not in nodes and not any(frozenset((p, q)) in seen for q in _neighbours(p, cells))}
    while left:
        start = left.pop()
        chain, prev, cur = [start], start, _neighbours(start, cells)[0]
        while cur != start and cur in left:
            chain.append(cur)
            left.discard(cur)
            step = [q for q in _neighbours(cur, cells) if q != prev]
            prev, cur = cur, step[0] if step else start
        out.append([*chain, start])
    return out, cluster


def _direction(chain: list[Pixel], at_start: bool, n: int) -> NDArray[np.float64]:
    """Unit direction leaving the node at one end of ``chain`` into the branch."""
    seq = chain if at_start else chain[::-1]
    a, b = np.asarray(seq[0], float), np.asarray(seq[min(n, len(seq) - 1)], float)
    d = b - a
    return d / (np.linalg.norm(d) + 1e-9)


def _join(chains: list[list[Pixel]], cluster: dict[Pixel, int], cfg: VectorizeConfig) -> list[list[Pixel]]:
    """Join branch ends that meet at one junction cluster and continue each other (most opposite first)."""
    ends: dict[int, list[tuple[int, bool]]] = {}
    for i, ch in enumerate(chains):
        if ch[0] == ch[-1] and len(ch) > 2 and ch[0] not in cluster:
            continue  # a pure cycle
        for at_start, p in ((True, ch[0]), (False, ch[-1])):
            if p in cluster:
                ends.setdefault(cluster[p], []).append((i, at_start))
    partner: dict[tuple[int, bool], tuple[int, bool]] = {}
    for group in ends.values():
        pairs = []
        for a in range(len(group)):
            for b in range(a + 1, len(group)):
                if group[a][0] == group[b][0]:
                    continue
                da = _direction(chains[group[a][0]], group[a][1], cfg.direction_px)
                db = _direction(chains[group[b][0]], group[b][1], cfg.direction_px)
                cos = float(da @ db)
                if cos <= cfg.join_cos:
                    pairs.append((cos, group[a], group[b]))
        for _, ea, eb in sorted(pairs):
            if ea not in partner and eb not in partner:
                partner[ea], partner[eb] = eb, ea
    used = [False] * len(chains)
    lines: list[list[Pixel]] = []

    def walk(i: int, entered_at_start: bool) -> list[Pixel]:
        """Chain ``i`` entered at one end, then whatever its far end is joined to."""
        seq: list[Pixel] = []
        while not used[i]:
            used[i] = True
            ch = chains[i] if entered_at_start else chains[i][::-1]
            seq.extend(ch if not seq else ch[1:])
            nxt = partner.get((i, not entered_at_start))
            if nxt is None:
                break
            i, entered_at_start = nxt[0], nxt[1]
        return seq

    for i in range(len(chains)):  # open ends first, so that a joined line starts at one of its true ends
        for at_start in (True, False):
            if not used[i] and (i, at_start) not in partner:
                lines.append(walk(i, at_start))
    for i in range(len(chains)):  # what is left is joined in a ring
        if not used[i]:
            lines.append(walk(i, True))
    return lines


def _resample(pts: NDArray[np.float64], n: int, closed: bool = False) -> NDArray[np.float64] | None:
    if closed and not np.allclose(pts[0], pts[-1]):
        pts = np.vstack([pts, pts[:1]])
    line = LineString(pts)
    if line.length == 0:
        return None
    return np.array([line.interpolate(t, normalized=True).coords[0] for t in np.linspace(0.0, 1.0, n)])


def vectorize(
    prob: NDArray[np.floating],
    range_x: float,
    range_y: float,
    num_points: int,
    cfg: VectorizeConfig | None = None,
    labels: Collection[int] | None = None,
) -> list[Element]:
    """``prob`` (K, h, w) class probabilities over the window (rows along x from -range_x, columns along y from
    -range_y) -> elements in ego metres (of the classes ``labels`` only, when given)."""
    from scipy import ndimage
    from skimage.morphology import skeletonize

    cfg = cfg or VectorizeConfig()
    prob = np.asarray(prob, dtype=np.float64)
    if cfg.upsample > 1:
        prob = ndimage.zoom(prob, (1, cfg.upsample, cfg.upsample), order=1, grid_mode=True, mode="nearest")
    _, h, w = prob.shape
    cell = np.array([2 * range_x / h, 2 * range_y / w])
    origin = np.array([-range_x, -range_y])

    def metres(px: NDArray[np.float64]) -> NDArray[np.float64]:
        return (px + 0.5) * cell + origin

    out: list[Element] = []
    for k in range(len(HD_CLASSES)):
        if labels is not None and k not in labels:
            continue
        p = prob[k]
        mask = p > cfg.threshold
        if not mask.any():
            continue
        if k == PED:
            lab, n = ndimage.label(ndimage.binary_fill_holes(mask))
            for j in range(1, n + 1):
                blob = lab == j
                if blob.sum() * cell.prod() < cfg.min_area_m2:
                    continue
                rect = MultiPoint(metres(np.argwhere(blob).astype(float))).minimum_rotated_rectangle
                if rect.geom_type != "Polygon":
                    continue
                pts = _resample(np.asarray(rect.exterior.coords), num_points, closed=True)
                if pts is not None:
                    out.append(Element(k, float(p[blob].mean()), pts))
            continue
        chains, cluster = _branches(skeletonize(mask))
        for line in _join(chains, cluster, cfg):
            px = np.asarray(line, dtype=float)
            xy = metres(px)
            if len(xy) < 2 or LineString(xy).length < cfg.min_length_m:
                continue
            closed = len(line) > 3 and line[0] == line[-1]
            smooth = LineString(xy).simplify(float(cell.min()) * 0.5)
            pts = _resample(np.asarray(smooth.coords), num_points, closed=closed)
            if pts is not None:
                out.append(Element(k, float(p[tuple(px.astype(int).T)].mean()), pts))
    return out
