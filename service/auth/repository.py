"""API keys in the store (only their SHA-256 hashes)."""

from __future__ import annotations

from sqlalchemy import Connection, text

from service.store.dialect import Dialect, now
from service.store.records import KeyRow


class KeyRepository:
    def __init__(self, dialect: Dialect) -> None:
        self.dialect = dialect

    def add_key(self, conn: Connection, key_hash: str, prefix: str, role: str, vehicle_id: str | None) -> int:
        row = conn.execute(
            text(
                "INSERT INTO api_keys (key_hash, prefix, role, vehicle_id, created_at, revoked) "
                "VALUES (:h, :p, :r, :v, :t, false) RETURNING id"
            ),
            {"h": key_hash, "p": prefix, "r": role, "v": vehicle_id, "t": self.dialect.ts(now())},
        ).one()
        return int(row.id)

    def find_key(self, conn: Connection, key_hash: str) -> KeyRow | None:
        r = conn.execute(
            text("SELECT id, role, vehicle_id, revoked FROM api_keys WHERE key_hash = :h"), {"h": key_hash}
        ).first()
        return None if r is None else KeyRow(int(r.id), r.role, r.vehicle_id, bool(r.revoked))

    def revoke_key(self, conn: Connection, prefix: str) -> int:
        return conn.execute(text("UPDATE api_keys SET revoked = true WHERE prefix = :p"), {"p": prefix}).rowcount
