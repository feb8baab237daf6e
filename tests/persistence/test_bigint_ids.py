"""Every primary and foreign key is 64-bit; migration 0002 widens an existing database and keeps its data."""

from __future__ import annotations

import pytest
from alembic.script import ScriptDirectory
from sqlalchemy import BigInteger, Engine, Integer, inspect, select, text
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import DataError, DBAPIError

from app.persistence import migrate
from app.persistence.base import MAX_RECORD_ID, Base
from app.persistence.models import Led, Venue
from app.persistence.session import make_session_factory, session_scope
from tests.helpers.database import Database

#: every (table, column) that is a primary key or a foreign key
KEY_COLUMNS = sorted(
    (table.name, column.name)
    for table in Base.metadata.tables.values()
    for column in table.columns
    if column.primary_key or column.foreign_keys
)

#: the newest migration (the database the fixtures start from is at it)
HEAD = ScriptDirectory.from_config(migrate.alembic_config("sqlite://")).get_current_head()


def test_every_key_column_is_bigint_on_postgresql_and_rowid_integer_on_sqlite() -> None:
    assert ("led", "controller_id") in KEY_COLUMNS and ("api_key", "id") in KEY_COLUMNS
    for table, name in KEY_COLUMNS:
        column_type = Base.metadata.tables[table].columns[name].type
        assert column_type.compile(dialect=postgresql.dialect()) == "BIGINT", (table, name)
        # only INTEGER PRIMARY KEY is SQLite's auto-incrementing rowid (64-bit there anyway)
        assert column_type.compile(dialect=sqlite.dialect()) == "INTEGER", (table, name)


def _database_key_types(engine: Engine) -> dict[tuple[str, str], type]:
    inspector = inspect(engine)
    found = {}
    for table, name in KEY_COLUMNS:
        (column,) = [c for c in inspector.get_columns(table) if c["name"] == name]
        found[table, name] = type(column["type"])
    return found


def test_the_migrated_database_has_64_bit_keys(database: Database) -> None:
    wanted = BigInteger if database.backend == "postgresql" else Integer
    types = _database_key_types(database.engine)
    assert all(issubclass(t, wanted) for t in types.values()), types


def test_new_ids_continue_past_2_31(database: Database) -> None:
    """The id counters are 64-bit too: PostgreSQL's serial sequences were ``AS integer`` before 0002."""
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        if database.backend == "postgresql":
            session.execute(text("SELECT setval(pg_get_serial_sequence('venue', 'id'), 2147483647)"))
        else:
            session.add(Venue(id=2**31 - 1, name="last 32-bit", size_x_m=1, size_y_m=1, size_z_m=1))
        session.commit()
        venue = Venue(name="first past 32 bits", size_x_m=1, size_y_m=1, size_z_m=1)
        session.add(venue)
        session.commit()
        assert venue.id == 2**31
        session.add(Venue(id=MAX_RECORD_ID, name="the last id", size_x_m=1, size_y_m=1, size_z_m=1))
        session.commit()
        assert session.get(Venue, MAX_RECORD_ID) is not None


def _insert_rows_at_0001(engine: Engine) -> None:
    with engine.begin() as connection:
        connection.execute(text(
            "INSERT INTO venue (id, name, description, size_x_m, size_y_m, size_z_m, y_axis_azimuth_deg, "
            "default_beacon_scheme, map_version, created_at, updated_at) VALUES "
            "(7, 'kept', '', 3, 3, 3, 0, 'manchester', 4, '2026-01-01 00:00:00', '2026-01-01 00:00:00')"
        ))  # fmt: skip
        connection.execute(text(
            "INSERT INTO led (id, venue_id, label, x_m, y_m, z_m, diameter_m, facing_x, facing_y, facing_z, "
            "beacon_scheme, beacon_value, created_at, updated_at) VALUES "
            "(11, 7, 'LED 1', 1, 1, 2, 0.2, 0, 0, -1, 'manchester', 5, "
            "'2026-01-01 00:00:00', '2026-01-01 00:00:00')"
        ))  # fmt: skip


def test_upgrading_a_0001_database_keeps_its_rows_and_its_foreign_keys(database: Database) -> None:
    migrate.downgrade(database.engine, "0001")
    _insert_rows_at_0001(database.engine)
    migrate.upgrade(database.engine)
    assert migrate.current_revision(database.engine) == HEAD
    if database.backend == "postgresql":
        assert all(issubclass(t, BigInteger) for t in _database_key_types(database.engine).values())
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        venue = session.get(Venue, 7)
        assert venue is not None and venue.map_version == 4
        # 0003 gives existing venues the documented accuracy defaults
        assert (venue.map_sigma_m, venue.lamp_size_sigma_rel, venue.lamp_size_bias) == (0.01, 0.1, 0.0)
        (led,) = session.scalars(select(Led)).all()
        assert (led.id, led.venue_id, led.label, led.beacon_value) == (11, 7, "LED 1", 5)
        # the foreign key still holds and still cascades
        session.add(Led(id=2**40, venue_id=7, x_m=1, y_m=1, z_m=1, diameter_m=0.1,
                        beacon_scheme="manchester", beacon_value=6))  # fmt: skip
        session.commit()
        assert session.get(Led, 2**40) is not None
    with database.engine.begin() as connection:
        connection.execute(text("DELETE FROM venue WHERE id = 7"))
        assert connection.execute(text("SELECT count(*) FROM led")).scalar() == 0


def test_downgrading_past_0002_refuses_ids_that_do_not_fit_32_bits(database: Database) -> None:
    if database.backend == "sqlite":
        pytest.skip("0002 changes nothing on SQLite, so its downgrade has nothing to refuse")
    with session_scope(make_session_factory(database.engine)) as session:
        session.add(Venue(id=2**40, name="too big for 0001", size_x_m=1, size_y_m=1, size_z_m=1))
        session.commit()
    with pytest.raises((DataError, DBAPIError)):
        migrate.downgrade(database.engine, "0001")
    assert migrate.current_revision(database.engine) == HEAD  # rolled back whole
    assert all(issubclass(t, BigInteger) for t in _database_key_types(database.engine).values())
    with session_scope(make_session_factory(database.engine)) as session:
        assert session.get(Venue, 2**40) is not None
