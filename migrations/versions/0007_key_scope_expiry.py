"""API keys get an optional expiry, an optional venue scope and an optional rate limit

* ``api_key.expires_at`` (nullable): a key presented after it is refused (401) like a revoked one.
* ``api_key.rate_limit_per_minute`` (nullable): the key's own request budget; NULL takes the service
  default (``VLP_RATE_LIMIT_PER_MINUTE``).
* ``api_key_venue`` (key_id, venue_id): a key with rows here may act only on those venues (403 elsewhere);
  a key without rows is not limited. Both foreign keys cascade: deleting a venue drops it from every scope.
  (A key whose every scoped venue was deleted keeps an empty scope and reaches no venue; see
  ``app.services.api_keys``.) Existing keys get no expiry, no limit and no scope: nothing they could do
  before is refused after.

Revision ID: 0007
Revises: 0006
Create Date: 2027-01-20
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import app.persistence.base

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

RecordId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
Utc = app.persistence.base.UtcDateTime


def upgrade() -> None:
    op.add_column("api_key", sa.Column("expires_at", Utc(timezone=True), nullable=True))
    op.add_column("api_key", sa.Column("rate_limit_per_minute", sa.Integer(), nullable=True))
    op.add_column(
        "api_key", sa.Column("venue_scoped", sa.Boolean(), server_default=sa.false(), nullable=False)
    )
    op.create_table(
        "api_key_venue",
        sa.Column("key_id", RecordId, nullable=False),
        sa.Column("venue_id", RecordId, nullable=False),
        sa.ForeignKeyConstraint(
            ["key_id"], ["api_key.id"], name=op.f("fk_api_key_venue_key_id_api_key"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["venue_id"], ["venue.id"], name=op.f("fk_api_key_venue_venue_id_venue"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("key_id", "venue_id", name=op.f("pk_api_key_venue")),
    )
    op.create_index(op.f("ix_api_key_venue_venue_id"), "api_key_venue", ["venue_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_api_key_venue_venue_id"), table_name="api_key_venue")
    op.drop_table("api_key_venue")
    with op.batch_alter_table("api_key") as batch:
        batch.drop_column("venue_scoped")
        batch.drop_column("rate_limit_per_minute")
        batch.drop_column("expires_at")
