"""64-bit ids: every primary key and foreign key becomes BIGINT

The API admits ids up to 2**63 - 1; with 32-bit ``INTEGER`` columns PostgreSQL answered any id from
2**31 on with "integer out of range" (a 500), and a table's id sequence would have run out at 2**31 - 1.
This widens every primary-key column, its ``serial`` sequence, and every foreign-key column to 64 bits.

SQLite needs no change: its ``INTEGER`` already holds 64-bit values, and the models keep ``INTEGER`` there
(``RecordIdType``) because only an ``INTEGER PRIMARY KEY`` is an auto-incrementing rowid alias. The
migration therefore does nothing on SQLite (rebuilding the tables with batch mode would only copy them,
and with foreign keys on, dropping a parent table during the copy would cascade-delete its children).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: every table's id columns: (table, [(column, nullable), ...]); the primary key ``id`` first
ID_COLUMNS: tuple[tuple[str, tuple[tuple[str, bool], ...]], ...] = (
    ("api_key", (("id", False),)),
    ("camera_profile", (("id", False),)),
    ("controller", (("id", False),)),
    ("venue", (("id", False),)),
    ("led", (("id", False), ("venue_id", False), ("controller_id", True))),
    ("path_graph", (("id", False), ("venue_id", False))),
    ("stereo_rig", (("id", False), ("left_camera_id", False), ("right_camera_id", False))),
    ("path_edge", (("id", False), ("graph_id", False))),
    ("path_node", (("id", False), ("graph_id", False))),
)


def _widen_sequence(table: str, sql_type: str) -> None:
    """Set the data type (and so the range) of the sequence behind ``table.id`` (PostgreSQL)."""
    op.execute(
        f"""
        DO $$
        DECLARE sequence_name text := pg_get_serial_sequence('{table}', 'id');
        BEGIN
            IF sequence_name IS NOT NULL THEN
                EXECUTE format('ALTER SEQUENCE %s AS {sql_type}', sequence_name);
            END IF;
        END $$;
        """
    )


def _set_id_type(old: sa.types.TypeEngine[int], new: sa.types.TypeEngine[int]) -> None:
    for table, columns in ID_COLUMNS:
        with op.batch_alter_table(table, schema=None) as batch_op:
            for column, nullable in columns:
                batch_op.alter_column(column, existing_type=old, type_=new, existing_nullable=nullable)


def upgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        return  # INTEGER is 64-bit on SQLite already (see the module docstring)
    _set_id_type(sa.Integer(), sa.BigInteger())
    for table, _ in ID_COLUMNS:
        # A sequence whose maximum was integer's takes bigint's (PostgreSQL >= 10 adjusts it itself).
        _widen_sequence(table, "bigint")


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        return
    # Fails, changing nothing, when an id or a sequence is already past 2**31 - 1: such data cannot go back.
    for table, _ in ID_COLUMNS:
        _widen_sequence(table, "integer")
    _set_id_type(sa.BigInteger(), sa.Integer())
