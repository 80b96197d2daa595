"""Fixtures of the map-world tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from model.data_paths import DATA_DIR_ENV, data_dir


@pytest.fixture(scope="session")
def data() -> Path:
    """The real map data folder; tests that need it skip (with the reason) where it is absent."""
    d = data_dir()
    if not d.is_dir():
        pytest.skip(f"real map data not found at {d} (set {DATA_DIR_ENV})")
    return d
