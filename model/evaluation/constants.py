"""Every number of the evaluation protocol and of its fast paths, in one place (see docs/evaluation.md)."""

from __future__ import annotations

from typing import Final

from model.conventions import EVAL_NUM_POINTS

# Chamfer thresholds in metres (MapTR / MapTRv2 / StreamMapNet / PriorDrive): AP is their mean.
DEFAULT_THRESHOLDS: Final[tuple[float, ...]] = (0.5, 1.0, 1.5)

# Points of every resampled element; a prediction with exactly this many points is used as given.
NUM_EVAL_POINTS: Final = EVAL_NUM_POINTS

# A prediction needs at least this many points to take part (fewer: neither TP nor FP).
MIN_PRED_POINTS: Final = 2
# A ground-truth element with fewer points is a malformed file.
MIN_GT_POINTS: Final = 2

# Eligibility: the two polylines' buffers of this radius (flat caps, mitre joins) must intersect.
BUFFER_RADIUS_M: Final = 2.0
BUFFER_CAP_STYLE: Final = "flat"
BUFFER_JOIN_STYLE: Final = "mitre"

# Pairs whose Chamfer lower bound exceeds the largest threshold by more than this are never computed
# exactly: they cannot be a TP at any threshold and cannot be anyone's nearest eligible GT that matters.
# The slack only absorbs float rounding between the bound and the exact value.
PRUNE_SLACK_M: Final = 1e-6

# Fast exact proof that two buffers intersect (docs/evaluation.md): a resampled point of one polyline at
# distance d <= BUFFER_RADIUS_M - margin from the other, farther than margin from its own end points and
# farther than d + margin from the other's, lies in both buffers. The margin covers GEOS's 1 % input
# simplification (2 cm at a 2 m radius) and its near-collinear join shortcuts with room to spare.
FAST_BUFFER_MARGIN_M: Final = 0.05

# Turns closer to an exact reversal than this (|sin| of the turn angle) keep an element out of fast
# proofs: GEOS joins exactly collinear reversals with a flat bevel. Far above float rounding (1e-16).
COLLINEAR_REL_TOL: Final = 1e-9

# Exact Chamfer blocks are computed this many pairs at a time (each pair is a 100x100 float64 block).
CHAMFER_BATCH_PAIRS: Final = 64
# Lower bounds are computed this many pairs at a time (each pair is 2 x 100 point-to-box distances).
BOUND_BATCH_PAIRS: Final = 4096

# Per-sample work is split over processes only from this many samples on (below, start-up costs more).
PARALLEL_MIN_SAMPLES: Final = 400
