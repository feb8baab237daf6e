"""Stereo rigs say how far apart a pair's capture times may be

``stereo_rig.max_sync_skew_ms`` (NOT NULL, default 5 ms): a stereo fix whose left and right timestamps
differ by more is refused (422) — the rig moved between the two exposures. Existing rigs get 5 ms.
Added with ``ALTER TABLE … ADD COLUMN`` (no table rebuild); downgrade drops the column.

Revision ID: 0006
Revises: 0005
Create Date: 2027-01-16
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "stereo_rig", sa.Column("max_sync_skew_ms", sa.Float(), server_default="5.0", nullable=False)
    )


def downgrade() -> None:
    with op.batch_alter_table("stereo_rig") as batch:
        batch.drop_column("max_sync_skew_ms")
