"""Where the real map data lives: ``PRIORDRIVE_DATA_DIR``, default ``<repo>/../shared/data``.

The data is licensed separately (see its README) and is never copied into the repository; everything that
reads it asks this module for the folder.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_DIR_ENV = "PRIORDRIVE_DATA_DIR"
_REPO_ROOT = Path(__file__).resolve().parent.parent


def default_data_dir() -> Path:
    return _REPO_ROOT.parent / "shared" / "data"


def data_dir() -> Path:
    """The configured data folder (it may not exist: callers decide whether that is an error or a skip)."""
    env = os.environ.get(DATA_DIR_ENV, "").strip()
    return Path(env).expanduser() if env else default_data_dir()
