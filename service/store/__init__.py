"""The prior store: PostGIS in production, embedded SQLite by default, one interface (``Store``)."""

from service.store.engine import make_engine, unit_of_work, upgrade_schema
from service.store.records import BBox, ElementKey, ElementRow, NewElement, NewUpload, StoreConflict, UploadRow
from service.store.store import Store

__all__ = [
    "BBox",
    "ElementKey",
    "ElementRow",
    "NewElement",
    "NewUpload",
    "Store",
    "StoreConflict",
    "UploadRow",
    "make_engine",
    "unit_of_work",
    "upgrade_schema",
]
