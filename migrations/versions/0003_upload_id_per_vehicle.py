"""Upload ids are scoped to their vehicle: the idempotency key is (vehicle_id, upload_id), not upload_id.

Before, one vehicle could take another's upload id first and block its real upload with 409 for ever (and a 409
told it the id existed). The unique constraint on ``uploads.upload_id`` becomes one on (vehicle_id, upload_id);
the lookup index of that constraint serves ``get_upload``. A downgrade restores the global key, and refuses when
two vehicles now hold one id.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

NEW = "uq_uploads_vehicle_upload"
# 0001 left its unique constraint unnamed: PostgreSQL named it uploads_upload_id_key; on SQLite a naming
# convention lets the batch (copy-and-move) migration find it.
OLD_PG = "uploads_upload_id_key"
OLD_SQLITE = "uq_uploads_upload_id"
_SQLITE_NAMES = {"uq": "uq_%(table_name)s_%(column_0_name)s"}


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.drop_constraint(OLD_PG, "uploads", type_="unique")
        op.create_unique_constraint(NEW, "uploads", ["vehicle_id", "upload_id"])
        return
    with op.batch_alter_table("uploads", naming_convention=_SQLITE_NAMES) as b:
        b.drop_constraint(OLD_SQLITE, type_="unique")
        b.create_unique_constraint(NEW, ["vehicle_id", "upload_id"])


def downgrade() -> None:
    bind = op.get_bind()
    shared = bind.execute(
        sa.text("SELECT upload_id FROM uploads GROUP BY upload_id HAVING COUNT(*) > 1 LIMIT 3")
    ).scalars().all()  # fmt: skip
    if shared:
        raise RuntimeError(f"cannot downgrade: upload ids held by several vehicles, e.g. {', '.join(shared)}")
    if bind.dialect.name == "postgresql":
        op.drop_constraint(NEW, "uploads", type_="unique")
        op.create_unique_constraint(OLD_PG, "uploads", ["upload_id"])
        return
    with op.batch_alter_table("uploads") as b:
        b.drop_constraint(NEW, type_="unique")
        b.create_unique_constraint(OLD_SQLITE, ["upload_id"])
