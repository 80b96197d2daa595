"""The models a worker serves, loaded once when the app is made (``Settings.models``; the first is the default)."""

from __future__ import annotations

from collections.abc import Sequence

from model.conventions import LARGE_WINDOW, Window
from model.mapper.predictor import Predictor, WeightsError
from service.errors import InvalidInput


def _extent(w: Window) -> str:
    return f"x +-{w.range_x:g} m, y +-{w.range_y:g} m"


def check_window(name: str, p: Predictor) -> None:
    """A served model maps at most the large window: the store finds optimized maps (GET /v1/elements
    ``map=newest``) and window elements within LARGE_WINDOW's reach of a pose; ``WeightsError`` otherwise."""
    w = p.window
    if w.range_x > LARGE_WINDOW.range_x or w.range_y > LARGE_WINDOW.range_y:
        raise WeightsError(f"{name}: model {p.name!r} maps a window of {_extent(w)}, larger than the large window "
                           f"{_extent(LARGE_WINDOW)} (model.conventions.LARGE_WINDOW) the store's queries assume")  # fmt: skip


class ModelRegistry:
    def __init__(self, predictors: dict[str, Predictor], default: str) -> None:
        self.predictors = predictors
        self.default = default

    @classmethod
    def load(cls, names: Sequence[str]) -> ModelRegistry:
        """Every model of ``names`` (shipped names or checkpoint folders); ``WeightsError`` names the first
        that is missing or unreadable, or maps a window larger than LARGE_WINDOW."""
        if not names:
            raise WeightsError("no model to serve (settings.models is empty)")
        predictors: dict[str, Predictor] = {}
        for name in names:
            p = Predictor.load(name)
            check_window(name, p)
            if p.name in predictors:
                raise WeightsError(f"{name}: a second model named {p.name!r}")
            predictors[p.name] = p
        return cls(predictors, next(iter(predictors)))

    def get(self, name: str | None, field: str = "/model") -> Predictor:
        if name is None:
            return self.predictors[self.default]
        if name not in self.predictors:
            raise InvalidInput(f"unknown model {name!r} (served: {', '.join(self.predictors)})", field=field)
        return self.predictors[name]
