"""Fixtures of the map-world tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.data_required import require_data


@pytest.fixture(scope="session")
def data() -> Path:
    """The real map data folder (absent: skip, or fail under CI; tests/data_required.py)."""
    return require_data()
