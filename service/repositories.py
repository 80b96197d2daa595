"""The store: every domain's repository over one database dialect (PostGIS or embedded SQLite).

Every repository method takes the caller's ``Connection`` (its unit of work), so an upload and all its elements,
or an import and all its elements, commit or roll back together.
"""

from __future__ import annotations

from service.auth.repository import KeyRepository
from service.jobs.repository import JobRepository
from service.maps.repository import MapRepository
from service.store.dialect import dialect_for
from service.uploads.repository import UploadRepository


class Store:
    def __init__(self, dialect: str) -> None:
        self.dialect = dialect_for(dialect)
        self.keys = KeyRepository(self.dialect)
        self.uploads = UploadRepository(self.dialect)
        self.maps = MapRepository(self.dialect, self.uploads)
        self.jobs = JobRepository(self.dialect)
