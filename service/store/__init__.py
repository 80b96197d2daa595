"""The store's shared parts: engines and migrations, records, geometry encoding, the PostGIS / SQLite dialect seam.

The repositories live beside their domains; ``service.repositories.Store`` holds them all."""

from service.store.engine import make_engine, unit_of_work, upgrade_schema
from service.store.records import BBox, ElementKey, ElementRow, NewElement, NewUpload, StoreConflict, UploadRow

__all__ = [
    "BBox",
    "ElementKey",
    "ElementRow",
    "NewElement",
    "NewUpload",
    "StoreConflict",
    "UploadRow",
    "make_engine",
    "unit_of_work",
    "upgrade_schema",
]
