"""The models a worker serves, loaded once when the app is made (``Settings.models``; the first is the default)."""

from __future__ import annotations

from collections.abc import Sequence

from model.mapper.predictor import Predictor, WeightsError
from service.errors import InvalidInput


class ModelRegistry:
    def __init__(self, predictors: dict[str, Predictor], default: str) -> None:
        self.predictors = predictors
        self.default = default

    @classmethod
    def load(cls, names: Sequence[str]) -> ModelRegistry:
        """Every model of ``names`` (shipped names or checkpoint folders); ``WeightsError`` names the first
        that is missing or unreadable."""
        if not names:
            raise WeightsError("no model to serve (settings.models is empty)")
        predictors: dict[str, Predictor] = {}
        for name in names:
            p = Predictor.load(name)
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
