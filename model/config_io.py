"""One to_dict / from_dict for every configuration dataclass of the model wing (checkpoints store them as JSON)."""

from __future__ import annotations

import dataclasses
from typing import Any, Self


class DictConfig:
    """Mixin for config dataclasses: a JSON-ready dict out; back in, keys the class does not know are ignored
    (a checkpoint written by an older version still loads)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload, no-any-return]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        return cls(**{k: v for k, v in d.items() if k in names})
