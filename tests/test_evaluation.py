"""Hand-computed cases of the Chamfer-AP evaluator (issue 3), one protocol rule per test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.evaluation import EvalInputError, Sample, evaluate, voc_area_ap
from model.evaluation.chamfer import chamfer_distance
from model.geometry.resample import resample_polyline

THR = (0.5, 1.0, 1.5)


def hline(y: float, x0: float = 0.0, x1: float = 10.0) -> list[list[float]]:
    """Horizontal segment at ``y``; resampled, its points sit at the same x as any other such segment."""
    return [[x0, y], [x1, y]]


SQUARE = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]


def gt(token: str, *elements: tuple[str, list]) -> Sample:
    return Sample(token, [e[0] for e in elements], [e[1] for e in elements])


def pred(token: str, *predictions: tuple[str, list, float]) -> Sample:
    return Sample(token, [p[0] for p in predictions], [p[1] for p in predictions], [p[2] for p in predictions])


def ap_at(result, cls: str) -> list[float]:
    return [result.ap_per_threshold[t][cls] for t in result.thresholds]


def test_chamfer_distance_by_hand():
    # pred->gt: distances 1 and sqrt(5), mean (1 + sqrt 5) / 2; gt->pred: 1.
    assert chamfer_distance(np.array([[0.0, 0], [2, 0]]), np.array([[0.0, 1]])) == pytest.approx(
        ((1 + math.sqrt(5)) / 2 + 1) / 2, abs=1e-15
    )


def test_voc_area_ap_by_hand():
    # TP, FP, TP with 2 GT: precision 1, 1/2, 2/3 -> monotone 1, 2/3, 2/3; area 0.5 * 1 + 0.5 * 2/3.
    assert voc_area_ap(np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3])) == pytest.approx(5 / 6)
    assert voc_area_ap(np.zeros(0), np.zeros(0)) == 0.0


def test_perfect_predictions_give_one():
    g = [
        gt("a", ("ped_crossing", SQUARE), ("divider", hline(0)), ("boundary", hline(5))),
        gt("b", ("divider", [[0, 0], [5, 3], [9, 3]]), ("boundary", hline(-5))),
    ]
    p = [
        pred("a", ("ped_crossing", SQUARE, 0.9), ("divider", hline(0), 0.8), ("boundary", hline(5), 0.7)),
        pred("b", ("divider", [[0, 0], [5, 3], [9, 3]], 0.6), ("boundary", hline(-5), 0.5)),
    ]
    r = evaluate(g, p)
    assert r.to_dict() == {
        "AP": {"ped_crossing": 1.0, "divider": 1.0, "boundary": 1.0},
        "mAP": 1.0,
        "AP_per_threshold": {k: {"ped_crossing": 1.0, "divider": 1.0, "boundary": 1.0} for k in ("0.5", "1.0", "1.5")},
        "num_gt": {"ped_crossing": 1, "divider": 2, "boundary": 2},
        "num_pred": {"ped_crossing": 1, "divider": 2, "boundary": 2},
        "samples": 2,
    }


def test_no_predictions_give_zero():
    r = evaluate([gt("a", ("divider", hline(0)), ("boundary", hline(3)))], [pred("a")])
    assert r.map == 0.0 and r.ap == {"ped_crossing": 0.0, "divider": 0.0, "boundary": 0.0}
    assert r.num_pred == {"ped_crossing": 0, "divider": 0, "boundary": 0}


def test_class_without_gt_counts_zero_in_map():
    r = evaluate(
        [gt("a", ("divider", hline(0)))],
        [pred("a", ("divider", hline(0), 0.9), ("ped_crossing", SQUARE, 0.8))],
    )
    assert r.ap == {"ped_crossing": 0.0, "divider": 1.0, "boundary": 0.0}
    assert r.map == pytest.approx(1 / 3)
    assert r.num_gt["ped_crossing"] == 0 and r.num_pred["ped_crossing"] == 1
    assert r.map_with_gt == pytest.approx(1.0)  # only the divider has GT here


def test_map_with_gt_averages_the_classes_that_have_gt():
    r = evaluate(
        [gt("a", ("divider", hline(0)), ("boundary", hline(3)))],
        [pred("a", ("divider", hline(0), 0.9), ("boundary", hline(9), 0.8))],
    )
    assert r.ap["divider"] == 1.0 and r.ap["boundary"] == 0.0
    assert r.map == pytest.approx(1 / 3) and r.map_with_gt == pytest.approx(1 / 2)
    assert evaluate([gt("a")], [pred("a", ("divider", hline(0), 0.9))]).map_with_gt is None


def test_prediction_exactly_at_threshold_is_tp():
    # Same x samples, 1.0 m apart in y: every nearest distance is exactly 1.0, so the Chamfer is exactly 1.0.
    assert chamfer_distance(resample_polyline(hline(1.0), 100), resample_polyline(hline(0.0), 100)) == 1.0
    r = evaluate([gt("a", ("divider", hline(0.0)))], [pred("a", ("divider", hline(1.0), 0.9))])
    assert ap_at(r, "divider") == [0.0, 1.0, 1.0]
    assert r.ap["divider"] == pytest.approx(2 / 3)


def test_prediction_just_above_threshold_is_fp():
    r = evaluate([gt("a", ("divider", hline(0.0)))], [pred("a", ("divider", hline(1.0 + 1e-9), 0.9))])
    assert ap_at(r, "divider") == [0.0, 0.0, 1.0]


def test_disjoint_buffers_never_match():
    # End to end, 0.1 m apart: Chamfer (0.6 + 0.6) / 2 = 0.6, but the flat-capped buffers
    # [0, 1] x [-2, 2] and [1.1, 2.1] x [-2, 2] do not intersect.
    p_line, g_line = [[0.0, 0.0], [1.0, 0.0]], [[1.1, 0.0], [2.1, 0.0]]
    cd = chamfer_distance(resample_polyline(p_line, 100), resample_polyline(g_line, 100))
    assert cd == pytest.approx(0.6, abs=1e-12)
    r = evaluate([gt("a", ("divider", g_line))], [pred("a", ("divider", p_line, 0.9))])
    assert ap_at(r, "divider") == [0.0, 0.0, 0.0]
    assert r.stats["shapely_tests"] == 1  # short lines: settled by shapely, not by the fast proof
    # Control: overlapping by 0.1 m, the buffers intersect and the pair matches.
    r = evaluate([gt("a", ("divider", [[0.9, 0.0], [1.9, 0.0]]))], [pred("a", ("divider", p_line, 0.9))])
    assert ap_at(r, "divider") == [1.0, 1.0, 1.0]


def test_duplicate_prediction_is_fp():
    # GT0, GT1; preds: dup of GT0 (0.9), dup of GT0 (0.8), GT1 (0.7) -> TP, FP, TP -> AP 5/6.
    g = [gt("a", ("boundary", hline(0)), ("boundary", hline(8)))]
    p = [pred("a", ("boundary", hline(0), 0.9), ("boundary", hline(0), 0.8), ("boundary", hline(8), 0.7))]
    assert ap_at(evaluate(g, p), "boundary") == pytest.approx([5 / 6] * 3)


def test_no_fallback_to_second_candidate():
    # B at y=0.5 is nearest to GT0 (0.5 < 0.7), which A took: B is an FP although GT1 is within 1.0 m.
    g = [gt("a", ("divider", hline(0.0)), ("divider", hline(1.2)))]
    p = [pred("a", ("divider", hline(0.0), 0.9), ("divider", hline(0.5), 0.8))]
    assert ap_at(evaluate(g, p), "divider") == pytest.approx([0.5, 0.5, 0.5])


def test_chamfer_tie_goes_to_lowest_gt_index():
    # X at y=0.5 is exactly 0.5 from both GTs; Y lies on the y=1 GT.
    p = [pred("a", ("divider", hline(0.5), 0.9), ("divider", hline(1.0), 0.8))]
    # GT order (y=0, y=1): X takes y=0 (index 0), Y takes y=1: two TPs.
    r = evaluate([gt("a", ("divider", hline(0.0)), ("divider", hline(1.0)))], p)
    assert ap_at(r, "divider") == [1.0, 1.0, 1.0]
    # GT order (y=1, y=0): X takes y=1 (now index 0), Y's candidate is taken: TP, FP of 2 GT.
    r = evaluate([gt("a", ("divider", hline(1.0)), ("divider", hline(0.0)))], p)
    assert ap_at(r, "divider") == [0.5, 0.5, 0.5]


def test_score_ties_keep_the_order_given_across_samples():
    # Equal scores: an FP in sample "f" (no divider there) and a TP in sample "t"; one GT in all. The
    # ranking follows the GT sample order: FP, TP -> precision 0, 1/2 -> AP 1/2; TP, FP -> AP 1.
    g_f, g_t = gt("f"), gt("t", ("divider", hline(0)))
    p_f, p_t = pred("f", ("divider", hline(-10), 0.5)), pred("t", ("divider", hline(0), 0.5))
    assert evaluate([g_f, g_t], [p_f, p_t]).ap["divider"] == pytest.approx(0.5)  # FP, TP
    assert evaluate([g_t, g_f], [p_f, p_t]).ap["divider"] == pytest.approx(1.0)  # TP, FP


def test_score_ties_keep_the_order_given_within_a_sample():
    # At 0.1 m: A (0.2 m off) is an FP, B (exact) a TP; equal scores rank them as listed.
    g = [gt("a", ("divider", hline(0)))]
    a, b = ("divider", hline(0.2), 0.5), ("divider", hline(0.0), 0.5)
    assert evaluate(g, [pred("a", a, b)], (0.1,)).ap["divider"] == pytest.approx(0.5)
    assert evaluate(g, [pred("a", b, a)], (0.1,)).ap["divider"] == pytest.approx(1.0)


def test_closed_rings():
    rolled = SQUARE[2:-1] + SQUARE[:3]  # same square starting at another corner
    reversed_ring = SQUARE[::-1]
    g100 = resample_polyline(SQUARE, 100)
    assert np.allclose(g100[0], g100[-1])  # resampled rings stay closed
    # Every rolled point lies on the ring, within half a spacing (40 m / 99 / 2) of a GT point.
    assert chamfer_distance(resample_polyline(rolled, 100), g100) <= 40 / 99 / 2
    assert chamfer_distance(resample_polyline(reversed_ring, 100), g100) < 1e-12
    for ring in (rolled, reversed_ring):
        r = evaluate([gt("a", ("ped_crossing", SQUARE))], [pred("a", ("ped_crossing", ring, 0.9))])
        assert ap_at(r, "ped_crossing") == [1.0, 1.0, 1.0]


def test_prediction_with_100_points_is_used_as_given():
    g = [gt("a", ("divider", hline(0.0)))]
    # 100 points crowded on [0, 1] plus the end point: as given, GT points on (1, 10) are far from it.
    crowded = np.concatenate([np.stack([np.linspace(0, 1, 99), np.zeros(99)], 1), [[10.0, 0.0]]])
    cd = chamfer_distance(crowded, resample_polyline(hline(0.0), 100))
    assert 0.9 < cd < 1.2
    r = evaluate(g, [pred("a", ("divider", crowded, 0.9))])
    assert ap_at(r, "divider") == [float(cd <= t) for t in THR]
    # The same line with one more (repeated) point is resampled evenly and matches exactly.
    resampled = np.concatenate([crowded, [[10.0, 0.0]]])
    assert ap_at(evaluate(g, [pred("a", ("divider", resampled, 0.9))]), "divider") == [1.0, 1.0, 1.0]


def test_predictions_with_fewer_than_two_points_are_ignored():
    r = evaluate(
        [gt("a", ("divider", hline(0)))],
        [pred("a", ("divider", [[0.0, 0.0]], 0.99), ("divider", [], 0.98), ("divider", hline(0), 0.5))],
    )
    assert r.ap["divider"] == 1.0 and r.num_pred["divider"] == 1


def test_custom_thresholds_and_keys():
    r = evaluate([gt("a", ("divider", hline(0)))], [pred("a", ("divider", hline(0.3), 0.9))], (0.25, 2))
    assert list(r.to_dict()["AP_per_threshold"]) == ["0.25", "2.0"]
    assert ap_at(r, "divider") == [0.0, 1.0]


@pytest.mark.parametrize(
    ("gts", "preds", "needle"),
    [
        (
            [gt("a", ("lane", hline(0)))],
            [pred("a")],
            "sample 'a' (samples[0]): elements[0].label: unknown label",
        ),
        ([gt("a", ("divider", [[0, 0], [math.nan, 1]]))], [pred("a")], "elements[0].points: non-finite"),
        ([gt("a", ("divider", [[0, 0]]))], [pred("a")], "elements[0].points: needs at least 2 points"),
        (
            [gt("a")],
            [Sample("a", ["divider"], [hline(0)])],
            "sample 'a' (samples[0]): predictions[0].score: missing",
        ),
        ([gt("a")], [Sample("a", ["divider"], [hline(0)], [None])], "predictions[0].score: missing score"),  # type: ignore[list-item]
        ([gt("a")], [pred("a", ("divider", hline(0), math.inf))], "predictions[0].score: non-finite"),
        ([gt("a"), gt("b")], [pred("a")], "sample token 'b' is in ground truth but not in predictions"),
        ([gt("a")], [pred("a"), pred("c")], "sample token 'c' is in predictions but not in ground truth"),
        ([gt("a"), gt("a")], [pred("a")], "duplicate sample token 'a'"),
    ],
)
def test_bad_input_names_token_and_field(gts, preds, needle):
    with pytest.raises(EvalInputError) as exc:
        evaluate(gts, preds)
    assert needle in str(exc.value)


@pytest.mark.parametrize("thresholds", [(), (0.0,), (-1.0,), (math.nan,), (0.5, 0.5)])
def test_bad_thresholds(thresholds):
    with pytest.raises(EvalInputError, match="thresholds"):
        evaluate([gt("a")], [pred("a")], thresholds)
