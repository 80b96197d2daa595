"""The reference evaluator (tests/eval_reference.py) shares no code with what it checks, and its own
constants, resampling and AP agree with the project's."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from model.conventions import HD_CLASSES, LABEL_IDS
from model.evaluation.constants import BUFFER_RADIUS_M, NUM_EVAL_POINTS
from model.evaluation.evaluator import voc_area_ap
from model.geometry.resample import resample_polyline
from tests import eval_reference as ref


def test_reference_imports_nothing_of_the_project() -> None:
    tree = ast.parse(Path(ref.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.split(".")[0] in {"model", "service", "clients", "tests", "bench"}], names


def test_reference_constants_are_the_protocols() -> None:
    assert ref.HD_CLASSES == HD_CLASSES and ref.LABEL_IDS == LABEL_IDS
    assert ref.NUM_EVAL_POINTS == NUM_EVAL_POINTS and ref.BUFFER_RADIUS_M == BUFFER_RADIUS_M


pts_s = st.lists(st.tuples(st.floats(-30, 30), st.floats(-15, 15)), min_size=1, max_size=8)


@settings(max_examples=100, deadline=None)
@given(pts_s, st.integers(2, 120))
def test_reference_resampling_agrees(pts: list[tuple[float, float]], num: int) -> None:
    p = np.asarray(pts, dtype=np.float64)
    assert np.allclose(ref._resample_plain(p, num), resample_polyline(p, num), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=40), st.integers(1, 50))
def test_reference_ap_agrees(hits: list[bool], extra_gt: int) -> None:
    hit = np.asarray(hits)
    num_gt = int(hit.sum()) + extra_gt
    ctp, cfp = np.cumsum(hit), np.cumsum(~hit)
    rec, prec = ctp / num_gt, ctp / (ctp + cfp)
    assert abs(ref._voc_ap_plain(rec, prec) - voc_area_ap(rec, prec)) < 1e-12
