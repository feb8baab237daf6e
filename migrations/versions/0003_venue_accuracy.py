"""Venue accuracy: how well the LED map is surveyed and how well a lamp's image size tells its range

``map_sigma_m`` is the 1-σ error of a surveyed LED position (metres, default 1 cm): the camera solver
widens each LED's pixel tolerance by it and scales its outlier gate with it. ``lamp_size_sigma_rel`` is
the relative 1-σ of a lamp's apparent size as a range cue (default 10 %: flat, diffuser and halo lamps image
from ~5 % smaller to ~20 % larger than their lampshade; a venue that states its bias can lower it to ~5 %). ``lamp_size_bias`` is how much larger (as a
fraction) a venue's lamps image than their lampshade diameter, e.g. +0.2 for lamps with a bright halo.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-21
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("venue") as batch:
        batch.add_column(sa.Column("map_sigma_m", sa.Float(), nullable=False, server_default="0.01"))
        batch.add_column(sa.Column("lamp_size_sigma_rel", sa.Float(), nullable=False, server_default="0.1"))
        batch.add_column(sa.Column("lamp_size_bias", sa.Float(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("venue") as batch:
        batch.drop_column("lamp_size_bias")
        batch.drop_column("lamp_size_sigma_rel")
        batch.drop_column("map_sigma_m")
