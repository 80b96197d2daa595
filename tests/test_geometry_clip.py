"""Clipping and batch resampling against hand-made geometry."""

from __future__ import annotations

import numpy as np
import pytest

from model.conventions import Window
from model.geometry import clip_elements
from model.geometry.resample import resample_polyline, resample_polylines


def test_line_clipped_to_window_and_split() -> None:
    # Leaves the window through y = 15 and comes back: two parts.
    line = np.array([[0.0, 0.0], [0.0, 20.0], [10.0, 20.0], [10.0, 0.0]])
    (parts,) = clip_elements([line], [False])
    assert len(parts) == 2
    assert np.allclose(parts[0], [[0, 0], [0, 15]]) and np.allclose(parts[1], [[10, 15], [10, 0]])


def test_inside_untouched_outside_dropped() -> None:
    inside = np.array([[1.0, 1.0], [2.0, 2.0]])
    outside = np.array([[100.0, 0.0], [110.0, 0.0]])
    a, b = clip_elements([inside, outside], [False, False])
    assert len(a) == 1 and a[0] is not None and np.array_equal(a[0], inside) and b == []


def test_ring_clipped_stays_closed_and_open_ring_is_closed() -> None:
    ring = np.array([[25.0, -2.0], [35.0, -2.0], [35.0, 2.0], [25.0, 2.0], [25.0, -2.0]])
    open_ring = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    (a,), (b,) = clip_elements([ring, open_ring], [True, True])
    assert np.allclose(a[0], a[-1]) and a[:, 0].max() == pytest.approx(30.0)
    assert np.allclose(b[0], b[-1]) and len(b) == 5


def test_self_intersecting_ring_is_repaired_not_an_error() -> None:
    bowtie = np.array([[0.0, 0.0], [4.0, 4.0], [4.0, 0.0], [0.0, 4.0], [0.0, 0.0]])
    (parts,) = clip_elements([bowtie], [True])
    assert len(parts) == 2 and all(np.allclose(p[0], p[-1]) for p in parts)


def test_custom_window() -> None:
    line = np.array([[-100.0, 0.0], [100.0, 0.0]])
    (parts,) = clip_elements([line], [False], Window(60.0, 30.0))
    assert np.allclose(parts[0][[0, -1], 0], [-60, 60]) or np.allclose(parts[0][[0, -1], 0], [60, -60])


def test_resample_polylines_matches_one_by_one() -> None:
    rng = np.random.default_rng(0)
    parts = [rng.normal(size=(int(rng.integers(2, 30)), 2)) * 10 for _ in range(200)]
    parts += [np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])]
    many = resample_polylines(parts, 20)
    one = np.stack([resample_polyline(p, 20) for p in parts])
    assert many.shape == (len(parts), 20, 2) and np.abs(many - one).max() < 1e-6
