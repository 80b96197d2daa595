"""Alembic migrations (one history for PostGIS and SQLite; spatial DDL branches on the dialect)."""

from pathlib import Path

MIGRATIONS_DIR = Path(__file__).resolve().parent
