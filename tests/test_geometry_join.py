"""One line split into pieces joined again (model.geometry.join) and the mapper's HD prior joined by that rule."""

from __future__ import annotations

import numpy as np
import pytest

from model.conventions import BOUNDARY, CENTERLINE, CLASS_IDS, DIVIDER, LAYER_HD, LAYER_LOCAL, LAYER_SD, PED_CROSSING
from model.geometry.join import JOIN_TOLERANCE_M, join_pieces, line_chains
from model.geometry.resample import resample_polylines
from model.priors.vectors import FramePriors


def line(*xy: tuple[float, float]) -> np.ndarray:
    return np.asarray(xy, dtype=np.float64)


A, B = line((0, 0), (10, 0)), line((10, 0), (20, 0))
UP, DOWN = line((20, 0), (30, 4)), line((20, 0), (30, -4))  # a fork at (20, 0) with B
FAR = line((50, 0), (60, 0))


@pytest.mark.parametrize(
    ("lines", "chains", "joined"),
    [
        ([A, B, FAR], [0, 0, 1], 2),  # two records of one line, one line on its own
        ([B[::-1], A], [0, 0], 1),  # either direction
        ([A, B, UP], [0, 0, 0], 1),  # three in a row
        ([A, B, UP, DOWN, FAR], [0, 0, 1, 2, 3], 4),  # a node of three ends stops every line there
        ([A, B + (0, JOIN_TOLERANCE_M * 2)], [0, 1], 2),  # ends farther apart than the tolerance
        ([line((0, 0), (5, 0), (5, 5), (0, 0)), A[::-1] + (20, 20)], [0, 1], 2),  # a closed line meets only itself
    ],
)
def test_chains_are_what_join_pieces_joins(lines: list[np.ndarray], chains: list[int], joined: int) -> None:
    assert line_chains(lines).tolist() == chains
    out = join_pieces(lines)
    assert len(out) == joined
    assert sum(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in out) == pytest.approx(
        sum(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in lines), abs=1e-6
    )


def test_joined_map_lines_joins_the_hd_layer_only() -> None:
    p = 20
    hd_lines = resample_polylines([A, B, UP + (0, 8), FAR], p).reshape(4, p, 2)
    crossing = resample_polylines([line((0, 5), (4, 5), (4, 9), (0, 9), (0, 5))], p).reshape(1, p, 2)
    hd = FramePriors.layer_of(
        LAYER_HD,
        np.concatenate([hd_lines, crossing]),
        np.array([CLASS_IDS[c] for c in (DIVIDER, DIVIDER, BOUNDARY, DIVIDER, PED_CROSSING)]),
    )
    sd = FramePriors.layer_of(
        LAYER_SD, resample_polylines([A, B], p).reshape(2, p, 2), np.full(2, CLASS_IDS[CENTERLINE])
    )
    local = FramePriors.layer_of(LAYER_LOCAL, hd_lines[:2], np.full(2, CLASS_IDS[DIVIDER]), 0, np.full(2, 0.7), 3.0)
    pri = FramePriors.concat([hd, sd, local])
    out = pri.joined_map_lines()
    is_hd = out.layer == out.layer[0]
    # A + B -> one divider; FAR and the boundary stay; the crossing stays; SD and local maps are left as they were
    assert len(out) == len(pri) - 1 and is_hd.sum() == 4
    div = out.points[is_hd & (out.cls == CLASS_IDS[DIVIDER])]
    assert len(div) == 2 and out.points.shape[1:] == (p, 2)
    whole = div[np.argmax(np.ptp(div[:, :, 0], axis=1))]
    assert {tuple(np.round(whole[0], 4)), tuple(np.round(whole[-1], 4))} == {(0.0, 0.0), (20.0, 0.0)}
    assert (out.cls[is_hd] == CLASS_IDS[PED_CROSSING]).sum() == 1
    assert np.array_equal(out.points[~is_hd], pri.points[len(hd) :])
    assert np.array_equal(out.score[~is_hd], pri.score[len(hd) :])
    assert np.array_equal(out.local_index[~is_hd], pri.local_index[len(hd) :])
    assert FramePriors.concat([sd, local]).joined_map_lines().points.shape == (4, p, 2)  # no HD layer: unchanged


@pytest.mark.parametrize("join", [False, True])
def test_a_mapper_with_join_hd_prior_is_fed_joined_lines(join: bool) -> None:
    from model.mapper.config import MapperConfig
    from model.mapper.model import build_mapper
    from model.mapper.predictor import Predictor

    p = 20
    pri = FramePriors.layer_of(
        LAYER_HD, resample_polylines([A, B, FAR], p).reshape(3, p, 2), np.full(3, CLASS_IDS[DIVIDER])
    )
    cfg = MapperConfig(priors=(LAYER_SD, LAYER_HD, LAYER_LOCAL), join_hd_prior=join)
    assert MapperConfig.from_dict(cfg.to_dict()).join_hd_prior is join  # saved with the weights
    pb = Predictor(build_mapper(cfg), {}, "t").prior_batch([pri])
    assert pb is not None and int(pb.vec_mask.sum()) == (2 if join else 3)
