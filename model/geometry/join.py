"""Lines split into pieces (map records, clip parts) joined again where they meet end to end.

A node is where line ends lie within ``JOIN_TOLERANCE_M`` of each other. Two lines are one where they meet at a
node of exactly two ends; at a node of three or more (a fork, a T junction) every line stops, as shapely's line
merge does. The GT (``model.worlds.gt``), the HD-EX prior's offsets (``model.priorbench.hdex``) and the mapper's
HD prior input (``model.priors.vectors.FramePriors.joined_map_lines``) all use this one rule.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray

F64 = NDArray[np.float64]

# Piece ends closer than this are one map node (shared nodes of two records, up to float rounding of the
# frame transform and of sources that repeat a node's coordinates in each record).
JOIN_TOLERANCE_M = 0.05


def _end_nodes(lines: list[F64], tol: float) -> tuple[F64, NDArray[np.int64], NDArray[np.int64]]:
    """Line ends as map nodes: ``ends`` (2L, 2) start and end per line, the end ``pairs`` within ``tol`` (a short
    line's own two ends are no pair) and the node id of every end (ends linked by pairs are one node)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    ends = np.array([(ln[0], ln[-1]) for ln in lines], dtype=np.float64).reshape(-1, 2)
    pairs = cKDTree(ends).query_pairs(tol, output_type="ndarray").astype(np.int64)
    pairs = pairs[pairs[:, 0] // 2 != pairs[:, 1] // 2]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(ends), len(ends)))
    _, node = connected_components(graph, directed=False)
    return ends, pairs, node.astype(np.int64)


def line_chains(lines: list[F64], tol: float = JOIN_TOLERANCE_M) -> NDArray[np.int64]:
    """Chain id per line: lines that :func:`join_pieces` would join into one line share an id (they meet end to
    end at nodes where exactly two line ends meet); every other line is a chain of its own."""
    chain = np.arange(len(lines), dtype=np.int64)
    if len(lines) < 2:
        return chain
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, pairs, node = _end_nodes(lines, tol)
    if not len(pairs):
        return chain
    per_node = np.bincount(node)
    ends = np.flatnonzero(per_node[node] == 2)  # ends at a node of exactly two ends, grouped by node below
    two = ends[np.argsort(node[ends], kind="stable")].reshape(-1, 2) // 2  # (K, 2) the two lines of each node
    two = two[two[:, 0] != two[:, 1]]  # a closed line's own start and end
    graph = coo_matrix((np.ones(len(two)), (two[:, 0], two[:, 1])), shape=(len(lines), len(lines)))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def join_pieces(lines: list[F64], tol: float = JOIN_TOLERANCE_M) -> list[F64]:
    """Join lines that meet end to end at a node where exactly two line ends meet (ends within ``tol`` are one
    node); at a node of three or more ends (a fork, a T junction) every line stops, as shapely's line merge
    does. Lines that touch nothing come back unchanged and in their order, joined ones after them."""
    if len(lines) < 2:
        return lines
    ends, pairs, node = _end_nodes(lines, tol)
    if not len(pairs):
        return lines
    snapped = np.array([ends[node == k].mean(axis=0) for k in range(node.max() + 1)])[node]  # (2L, 2)
    touching = np.zeros(len(lines), dtype=bool)
    touching[np.unique(pairs.ravel()) // 2] = True
    free = [ln for ln, t in zip(lines, touching, strict=True) if not t]
    snapped_lines = []
    for i in np.flatnonzero(touching):
        ln = lines[i].copy()
        ln[0], ln[-1] = snapped[2 * i], snapped[2 * i + 1]
        if len(ln) > 2 or not np.array_equal(ln[0], ln[1]):  # a piece shorter than ``tol`` is one node
            snapped_lines.append(ln)
    if not snapped_lines:
        return free
    merged = shapely.line_merge(shapely.MultiLineString([shapely.LineString(ln) for ln in snapped_lines]))
    return free + [np.asarray(part.coords, dtype=np.float64) for part in shapely.get_parts(merged)]
