"""Migrations: head gives exactly the models' schema; downgrade to base removes it all."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Connection, inspect, text
from sqlalchemy.exc import IntegrityError

from app.persistence import migrate
from app.persistence.base import Base
from tests.helpers.database import Database


def _diff(database: Database) -> list:
    with database.engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        return compare_metadata(context, Base.metadata)


def test_head_matches_the_models(database: Database) -> None:
    assert migrate.current_revision(database.engine) is not None
    assert _diff(database) == []


def test_downgrade_to_base_and_back(database: Database) -> None:
    migrate.downgrade(database.engine, "base")
    tables = set(inspect(database.engine).get_table_names()) - {"alembic_version"}
    assert tables == set()
    assert migrate.current_revision(database.engine) is None
    migrate.upgrade(database.engine)
    assert set(Base.metadata.tables) <= set(inspect(database.engine).get_table_names())
    assert _diff(database) == []


# --- 0004: photodiode-only LEDs and the model-error fraction ---------------------------------------------

_VENUE_0003 = (
    "INSERT INTO venue (name, description, size_x_m, size_y_m, size_z_m, y_axis_azimuth_deg, "
    "default_beacon_scheme, map_version, created_at, updated_at) "
    "VALUES (:name, '', 3, 3, 4, 0, 'manchester', 1, CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"
)
_LED = (
    "INSERT INTO led (venue_id, label, x_m, y_m, z_m, diameter_m, facing_x, facing_y, facing_z, "
    "beacon_scheme, beacon_value, tx_power_w, created_at, updated_at) "
    "VALUES (:venue_id, :label, 1, 1, 4, :diameter_m, 0, 0, -1, :scheme, :value, :power, "
    "CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"
)


def _insert_led(connection: Connection, venue_id: int, label: str, **columns: object) -> None:
    values = {"diameter_m": 0.2, "scheme": "manchester", "value": 1, "power": None, **columns}
    connection.execute(text(_LED), {"venue_id": venue_id, "label": label, **values})


def _leds(database: Database) -> list[tuple]:
    with database.engine.connect() as connection:
        query = "SELECT label, diameter_m, beacon_scheme, beacon_value FROM led ORDER BY id"
        return [tuple(row) for row in connection.execute(text(query))]


def _refused(database: Database, statement: str, **values: object) -> bool:
    """True when the database refuses the statement with an integrity error (a CHECK, NOT NULL …)."""
    try:
        with database.engine.begin() as connection:
            connection.execute(text(statement), values)
    except IntegrityError:
        return True
    return False


def test_0004_keeps_the_stored_map_and_admits_photodiode_only_leds(database: Database) -> None:
    migrate.downgrade(database.engine, "0003")
    with database.engine.begin() as connection:
        venue_id = connection.execute(text(_VENUE_0003 + " RETURNING id"), {"name": "hall"}).scalar_one()
        connection.execute(
            text(
                "INSERT INTO path_graph (venue_id, source, created_at, updated_at) "
                "VALUES (:venue_id, 'uploaded', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"
            ),
            {"venue_id": venue_id},
        )
        _insert_led(connection, venue_id, "A", value=1)
        _insert_led(connection, venue_id, "B", value=2, diameter_m=0.1)
    before = _leds(database)
    migrate.upgrade(database.engine, "0004")
    assert migrate.current_revision(database.engine) == "0004"
    # the rebuilt led table kept every row; the venue (not rebuilt) kept its path graph
    assert _leds(database) == before
    with database.engine.connect() as connection:
        assert connection.execute(text("SELECT pd_model_error_rel FROM venue")).scalar_one() == 0.1
        assert connection.execute(text("SELECT count(*) FROM path_graph")).scalar_one() == 1
        assert connection.execute(text("SELECT count(model_error_rel) FROM led")).scalar_one() == 0
    led_sql = _LED.replace("tx_power_w,", "tx_power_w, model_error_rel,").replace(":power,", ":power, :eps,")
    pd_only = {"venue_id": venue_id, "diameter_m": None, "scheme": None, "value": None, "power": 5.0}
    # two photodiode-only LEDs: NULL beacons are distinct under UNIQUE(venue_id, scheme, value)
    assert not _refused(database, led_sql, label="P", eps=0.05, **pd_only)
    assert not _refused(database, led_sql, label="Q", eps=None, **pd_only)
    # the CHECKs: a beacon is both columns or neither, ε ≥ 0, a stated diameter > 0, a venue ε ≥ 0
    assert _refused(database, led_sql, label="R", eps=None, **{**pd_only, "scheme": "tone"})
    assert _refused(database, led_sql, label="S", eps=None, **{**pd_only, "value": 7})
    assert _refused(database, led_sql, label="T", eps=-0.01, **pd_only)
    assert _refused(database, led_sql, label="U", eps=None, **{**pd_only, "diameter_m": 0.0})
    assert _refused(database, "UPDATE venue SET pd_model_error_rel = -0.1")
    assert _refused(database, "UPDATE venue SET pd_model_error_rel = NULL")

    # the old schema cannot hold a beacon-less LED: the downgrade refuses and changes nothing
    stored = _leds(database)
    with pytest.raises(RuntimeError, match=r"2 LED\(s\) have no camera beacon or no diameter_m"):
        migrate.downgrade(database.engine, "0003")
    assert migrate.current_revision(database.engine) == "0004" and _leds(database) == stored
    with database.engine.begin() as connection:
        connection.execute(text("DELETE FROM led WHERE beacon_value IS NULL"))
    migrate.downgrade(database.engine, "0003")
    assert migrate.current_revision(database.engine) == "0003" and _leds(database) == before
    columns = {c["name"]: c for c in inspect(database.engine).get_columns("led")}
    assert "model_error_rel" not in columns and not columns["beacon_value"]["nullable"]
    assert "pd_model_error_rel" not in {c["name"] for c in inspect(database.engine).get_columns("venue")}
    with database.engine.connect() as connection:
        assert connection.execute(text("SELECT count(*) FROM path_graph")).scalar_one() == 1
    migrate.upgrade(database.engine)
    assert _diff(database) == []
