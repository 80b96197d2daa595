"""Standard Chamfer-AP evaluation of vectorized maps (MapTRv2 protocol); see docs/evaluation.md."""

from model.evaluation.constants import DEFAULT_THRESHOLDS
from model.evaluation.evaluator import EvalResult, evaluate, evaluate_checked, voc_area_ap
from model.evaluation.samples import EvalInputError, Sample

__all__ = [
    "DEFAULT_THRESHOLDS",
    "EvalInputError",
    "EvalResult",
    "Sample",
    "evaluate",
    "evaluate_checked",
    "voc_area_ap",
]
