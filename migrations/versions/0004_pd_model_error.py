"""Photodiode-only LEDs and the photodiode model error

* ``led.beacon_scheme``, ``led.beacon_value`` and ``led.diameter_m`` become nullable. An LED with both beacon
  columns NULL sends no camera beacon and serves photodiode fixes only (a new CHECK keeps the two NULL
  together); an LED without ``diameter_m`` names a decoded lamp but is not solved from by a camera. The
  CHECK ``diameter_m > 0`` still holds for every stated diameter (a CHECK passes on NULL), and
  UNIQUE(venue_id, beacon_scheme, beacon_value) stays: SQLite and PostgreSQL count NULLs as distinct, so
  any number of beacon-less LEDs share a venue.
* ``led.model_error_rel`` (nullable, CHECK ≥ 0): the LED's photodiode model-error fraction ε, the 1-σ of
  measured/model − 1 that the noise does not explain (σ² = σ_noise² + (ε·P)²), set by calibration or by
  the admin; NULL takes the venue's default.
* ``venue.pd_model_error_rel`` (NOT NULL, default 0.1, CHECK ≥ 0): that venue default.

On SQLite the ``led`` table is rebuilt (batch mode: SQLite cannot change a column's nullability in place);
nothing references ``led``, so dropping the old copy cascades nowhere. ``venue`` is *not* rebuilt: it is
the parent of ``led`` and ``path_graph`` with ON DELETE CASCADE, and with foreign keys on, dropping it
during a copy would delete their rows. Its new column, CHECK included, is added by one
``ALTER TABLE … ADD COLUMN`` and removed by ``ALTER TABLE … DROP COLUMN`` (SQLite ≥ 3.35 drops a column
whose only CHECK is its own).

Downgrade refuses, changing nothing, while any LED has no beacon or no diameter: the older schema cannot
hold such an LED, and deleting it (or inventing a beacon) would lose data silently. The error names the
LEDs; give each a beacon and a diameter, or delete it, and run the downgrade again.

Revision ID: 0004
Revises: 0003
Create Date: 2027-01-08
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: the CHECK that keeps a beacon's scheme and value NULL together
BEACON_CHECK = "ck_led_beacon_both_or_neither"
BEACON_CHECK_SQL = (
    "(beacon_scheme IS NULL AND beacon_value IS NULL) OR "
    "(beacon_scheme IS NOT NULL AND beacon_value IS NOT NULL)"
)
LED_MODEL_ERROR_CHECK = "ck_led_nonnegative_model_error"
VENUE_MODEL_ERROR_CHECK = "ck_venue_nonnegative_pd_model_error"
#: the columns that become nullable: (name, type)
NULLABLE_COLUMNS: tuple[tuple[str, sa.types.TypeEngine[object]], ...] = (
    ("diameter_m", sa.Float()),
    ("beacon_scheme", sa.String(length=32)),
    ("beacon_value", sa.Integer()),
)
#: how many of the refused LEDs the downgrade's error lists by id
LISTED_IDS = 20


def upgrade() -> None:
    with op.batch_alter_table("led") as batch:
        for column, column_type in NULLABLE_COLUMNS:
            batch.alter_column(column, existing_type=column_type, nullable=True)
        batch.add_column(sa.Column("model_error_rel", sa.Float(), nullable=True))
        batch.create_check_constraint(op.f(BEACON_CHECK), sa.text(BEACON_CHECK_SQL))
        batch.create_check_constraint(op.f(LED_MODEL_ERROR_CHECK), sa.text("model_error_rel >= 0"))
    if op.get_bind().dialect.name == "sqlite":
        # one ALTER TABLE, CHECK inline: a batch would rebuild (and so cascade-empty) the venue's children
        op.execute(
            "ALTER TABLE venue ADD COLUMN pd_model_error_rel FLOAT DEFAULT '0.1' NOT NULL "
            f"CONSTRAINT {VENUE_MODEL_ERROR_CHECK} CHECK (pd_model_error_rel >= 0)"
        )
    else:
        op.add_column(
            "venue", sa.Column("pd_model_error_rel", sa.Float(), nullable=False, server_default="0.1")
        )
        op.create_check_constraint(op.f(VENUE_MODEL_ERROR_CHECK), "venue", "pd_model_error_rel >= 0")


def downgrade() -> None:
    _refuse_leds_the_old_schema_cannot_hold()
    if op.get_bind().dialect.name == "sqlite":
        op.execute("ALTER TABLE venue DROP COLUMN pd_model_error_rel")  # takes its own CHECK with it
    else:
        op.drop_constraint(op.f(VENUE_MODEL_ERROR_CHECK), "venue", type_="check")
        op.drop_column("venue", "pd_model_error_rel")
    with op.batch_alter_table("led") as batch:
        batch.drop_constraint(op.f(LED_MODEL_ERROR_CHECK), type_="check")
        batch.drop_constraint(op.f(BEACON_CHECK), type_="check")
        batch.drop_column("model_error_rel")
        for column, column_type in NULLABLE_COLUMNS:
            batch.alter_column(column, existing_type=column_type, nullable=False)


def _refuse_leds_the_old_schema_cannot_hold() -> None:
    """Raise (the migration's transaction rolls back) while an LED lacks a beacon or a diameter."""
    rows = op.get_bind().execute(
        sa.text(
            "SELECT id FROM led WHERE beacon_scheme IS NULL OR beacon_value IS NULL OR diameter_m IS NULL "
            "ORDER BY id"
        )
    )
    ids = [int(row[0]) for row in rows]
    if ids:
        listed = ", ".join(str(i) for i in ids[:LISTED_IDS]) + (" …" if len(ids) > LISTED_IDS else "")
        raise RuntimeError(
            f"cannot downgrade below revision 0004: {len(ids)} LED(s) have no camera beacon or no diameter_m "
            f"(ids {listed}), which the older schema cannot hold; give each a beacon and a diameter, or "
            "delete it, then run the downgrade again (nothing was changed)"
        )
