"""The batched geometry helpers agree with the one-at-a-time rules."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st

from model.conventions import DEFAULT_WINDOW
from model.geometry.clip import clip_elements
from model.geometry.resample import resample_polyline, resample_polylines

coord = st.floats(-60, 60, allow_nan=False).map(lambda v: round(v, 1))  # rounding makes repeats likely
polyline = st.lists(st.tuples(coord, coord), min_size=1, max_size=8)


@settings(max_examples=200, deadline=None)
@given(st.lists(polyline, min_size=1, max_size=5), st.lists(st.booleans(), min_size=5, max_size=5))
def test_resample_polylines_matches_resample_polyline(lines, close):
    ps = [np.asarray(p + p[:1] if c and len(p) >= 3 else p, dtype=float) for p, c in zip(lines, close, strict=False)]
    batch = resample_polylines(ps, 20)
    for p, b in zip(ps, batch, strict=True):
        assert np.allclose(b, resample_polyline(p, 20), atol=1e-9)
        if len(p) >= 4 and np.array_equal(p[0], p[-1]):
            assert np.array_equal(b[0], b[-1])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(polyline, st.booleans()), min_size=0, max_size=6))
@example([([(0.0, 0.0), (0.0, 1.0), (0.0, 0.0)], False)])  # runs back over itself, inside
@example([([(0.0, 0.0), (0.0, 0.0), (30.0, 0.0)], False)])  # a repeated point, touching the edge
@example([([(0.0, 0.0), (30.0, 0.0), (0.0, 0.0)], False)])  # runs back over itself from the edge
def test_clip_elements_matches_per_element_intersection(elems):
    def valid_ring(p: list) -> bool:  # degenerate or self-crossing rings are the caller's to avoid
        return len(p) >= 3 and shapely.Polygon(p).is_valid and shapely.Polygon(p).area > 0

    pts = [np.asarray(p, dtype=float) for p, _ in elems]
    rings = [r and valid_ring(p) for p, r in elems]
    box = shapely.box(*DEFAULT_WINDOW.bounds())
    for p, ring, parts in zip(pts, rings, clip_elements(pts, rings), strict=True):
        if ring and len(p) >= 3:
            want = shapely.intersection(shapely.Polygon(p), box).area
            assert np.isclose(sum(shapely.Polygon(q).area for q in parts), want)
            assert all(np.array_equal(q[0], q[-1]) for q in parts)
        elif len(p) >= 2:
            line = shapely.LineString(p)
            got = sum(shapely.LineString(q).length for q in parts)
            inside = shapely.intersection(line, box).length
            if line.is_simple:
                assert np.isclose(got, inside)
            else:  # a line that runs back over itself: shapely's overlay dissolves the doubled part, and the
                # clip uses that overlay unless the line lies strictly inside, where it is kept as given
                assert inside - 1e-9 <= got <= line.length + 1e-9
                if shapely.contains_properly(box, line):
                    assert len(parts) == 1 and np.isclose(got, line.length)
        else:
            assert parts == []
