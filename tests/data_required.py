"""The one gate for tests that read the real map data (``PRIORDRIVE_DATA_DIR``, default ``../shared/data``).

Outside CI a test whose data is absent skips, with the path in the reason; under CI (``CI`` set to a true value,
as ``.ci/run`` does) it fails instead, so a run that lost its data cannot pass green with the data tests skipped.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from model.data_paths import DATA_DIR_ENV, data_dir

_TRUE = {"1", "true", "yes", "on"}


def in_ci() -> bool:
    """``CI`` is set to a true value (GitHub Actions, GitLab and ``.ci/run`` set ``CI=true``)."""
    return os.environ.get("CI", "").strip().lower() in _TRUE


def require_data(rel: str | None = None) -> Path:
    """The data folder, or ``rel`` inside it; absent: fail under CI, skip elsewhere (both name the path)."""
    root = data_dir()
    path = root / rel if rel else root
    if path.exists() and root.is_dir():
        return path
    message = f"real map data not found at {path} (set {DATA_DIR_ENV}; the data is described in {root}/README.md)"
    if in_ci():
        pytest.fail(f"{message}: the data tests must run in CI", pytrace=False)
    pytest.skip(message)
