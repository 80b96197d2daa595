"""API keys: random bearer tokens, stored only as SHA-256 hashes, with roles.

Keys carry 256 bits of randomness, so an unsalted fast hash is enough (as for GitHub tokens): a stolen table
does not reveal a usable key. Lookups are cached per worker for ``key_cache_ttl_s`` (positives only).
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from enum import StrEnum

from sqlalchemy import Connection

from service.repositories import Store
from service.store.records import KeyRow

KEY_PREFIX = "pd_"


class Role(StrEnum):
    VEHICLE = "vehicle"
    RESEARCHER = "researcher"
    OPS = "ops"


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def new_key() -> str:
    return KEY_PREFIX + secrets.token_urlsafe(32)


def create_key(store: Store, conn: Connection, role: Role, vehicle_id: str | None) -> tuple[str, int]:
    if role is Role.VEHICLE and not vehicle_id:
        raise ValueError("a vehicle key needs the vehicle id it uploads as")
    if role is not Role.VEHICLE and vehicle_id:
        raise ValueError("only vehicle keys are bound to a vehicle id")
    key = new_key()
    key_id = store.keys.add_key(conn, hash_key(key), key[: len(KEY_PREFIX) + 8], role.value, vehicle_id)
    return key, key_id


class KeyCache:
    def __init__(self, ttl_s: float) -> None:
        self.ttl_s = ttl_s
        self._entries: dict[str, tuple[KeyRow, float]] = {}
        self._lock = threading.Lock()

    def get(self, key_hash: str) -> KeyRow | None:
        with self._lock:
            hit = self._entries.get(key_hash)
            if hit is None or hit[1] < time.monotonic():
                return None
            return hit[0]

    def put(self, key_hash: str, row: KeyRow) -> None:
        with self._lock:
            if len(self._entries) > 100_000:
                self._entries.clear()
            self._entries[key_hash] = (row, time.monotonic() + self.ttl_s)
