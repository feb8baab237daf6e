"""Provisioning jobs, their per-LED items, and controller leases

* ``provisioning_job``: one push of (part of) a venue's LED map to its controllers, with its status,
  the map version it pushes, and the lease of the worker running it (so a job interrupted by a restart is
  found and resumed, and two workers never run one job).
* ``provisioning_item``: one LED of a job, with the configuration copied from the map at creation and the
  outcome (``done`` only once the controller confirmed it holds the configuration, committed).
* ``controller_lease``: at most one run talks to a controller at a time.

New tables only: nothing existing changes, and downgrade drops them (the job history goes with them).

Revision ID: 0005
Revises: 0004
Create Date: 2027-01-15
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import app.persistence.base

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

RecordId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
Utc = app.persistence.base.UtcDateTime


def upgrade() -> None:
    op.create_table(
        "controller_lease",
        sa.Column("controller_id", RecordId, nullable=False),
        sa.Column("owner", sa.String(length=100), nullable=False),
        sa.Column("job_id", RecordId, nullable=True),
        sa.Column("expires_at", Utc(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["controller_id"],
            ["controller.id"],
            name=op.f("fk_controller_lease_controller_id_controller"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("controller_id", name=op.f("pk_controller_lease")),
    )
    op.create_table(
        "provisioning_job",
        sa.Column("id", RecordId, nullable=False),
        sa.Column("venue_id", RecordId, nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("requested_led_ids", sa.JSON(), nullable=True),
        sa.Column("map_version", sa.Integer(), nullable=False),
        sa.Column("detail", sa.Text(), nullable=True),
        sa.Column("resumed_count", sa.Integer(), nullable=False),
        sa.Column("lease_owner", sa.String(length=100), nullable=True),
        sa.Column("lease_expires_at", Utc(timezone=True), nullable=True),
        sa.Column("started_at", Utc(timezone=True), nullable=True),
        sa.Column("finished_at", Utc(timezone=True), nullable=True),
        sa.Column("created_at", Utc(timezone=True), nullable=False),
        sa.Column("updated_at", Utc(timezone=True), nullable=False),
        sa.CheckConstraint(
            "status IN ('queued', 'running', 'succeeded', 'failed')",
            name=op.f("ck_provisioning_job_known_status"),
        ),
        sa.ForeignKeyConstraint(
            ["venue_id"], ["venue.id"], name=op.f("fk_provisioning_job_venue_id_venue"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_provisioning_job")),
    )
    with op.batch_alter_table("provisioning_job") as batch:
        batch.create_index(batch.f("ix_provisioning_job_venue_id"), ["venue_id"], unique=False)
    op.create_table(
        "provisioning_item",
        sa.Column("id", RecordId, nullable=False),
        sa.Column("job_id", RecordId, nullable=False),
        sa.Column("led_id", RecordId, nullable=True),
        sa.Column("led_label", sa.String(length=100), nullable=False),
        sa.Column("controller_id", RecordId, nullable=True),
        sa.Column("channel", sa.Integer(), nullable=True),
        sa.Column("beacon_scheme", sa.String(length=32), nullable=True),
        sa.Column("beacon_value", sa.Integer(), nullable=True),
        sa.Column("slot_time_ns", sa.Integer(), nullable=True),
        sa.Column("cdma_code_index", sa.Integer(), nullable=True),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("already_held", sa.Boolean(), nullable=False),
        sa.Column("confirmed_at", Utc(timezone=True), nullable=True),
        sa.CheckConstraint(
            "status IN ('pending', 'done', 'failed', 'skipped')",
            name=op.f("ck_provisioning_item_known_status"),
        ),
        sa.ForeignKeyConstraint(
            ["controller_id"],
            ["controller.id"],
            name=op.f("fk_provisioning_item_controller_id_controller"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"],
            ["provisioning_job.id"],
            name=op.f("fk_provisioning_item_job_id_provisioning_job"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["led_id"], ["led.id"], name=op.f("fk_provisioning_item_led_id_led"), ondelete="SET NULL"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_provisioning_item")),
    )
    with op.batch_alter_table("provisioning_item") as batch:
        batch.create_index(batch.f("ix_provisioning_item_controller_id"), ["controller_id"], unique=False)
        batch.create_index(batch.f("ix_provisioning_item_job_id"), ["job_id"], unique=False)
        batch.create_index(batch.f("ix_provisioning_item_led_id"), ["led_id"], unique=False)


def downgrade() -> None:
    op.drop_table("provisioning_item")
    op.drop_table("provisioning_job")
    op.drop_table("controller_lease")
