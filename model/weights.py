"""The one locator of shipped weights (``weights/<name>/``: safetensors + JSON config + MODEL_CARD.md).

``$PRIORDRIVE_WEIGHTS_DIR`` names the folder where it is not beside the package (an installed wheel);
otherwise it is ``weights/`` of the source checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

_CHECKOUT_WEIGHTS = Path(__file__).resolve().parent.parent / "weights"


def weights_dir() -> Path:
    return Path(os.environ.get("PRIORDRIVE_WEIGHTS_DIR") or _CHECKOUT_WEIGHTS)


def shipped_path(path: str | Path) -> Path:
    """``path`` as given when it exists or is absolute; else a shipped one, named as ``weights/<name>/...`` or
    ``<name>/...``."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    parts = p.parts[1:] if p.parts and p.parts[0] == "weights" else p.parts
    return weights_dir().joinpath(*parts)
