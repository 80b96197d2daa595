"""PriorDrive service wing: FastAPI app, prior store (PostGIS / SQLite), imports, CLI. Imports ``model``."""
