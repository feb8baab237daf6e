"""The map's lock and version (``lock_map``, ``claim_map_version``, ``read_one_version``) and the query
helpers, on each backend: RFC 9110 preconditions on the map's ETag under concurrency."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
from sqlalchemy import update
from sqlalchemy.orm import Session

from app.errors import Conflict, NotFound, PreconditionFailed, PreconditionRequired
from app.persistence.models import Led, Venue
from app.persistence.queries import get_or_404, paginate
from app.persistence.session import make_session_factory
from app.services.controllers import create_controller, delete_controller
from app.services.leds import create_led
from app.services.venues import (
    CONSISTENT_READ_ATTEMPTS,
    Preconditions,
    bump_map_version,
    claim_map_version,
    create_venue,
    delete_venue,
    get_venue,
    lock_map,
    read_one_version,
)
from tests.helpers.database import Database


@pytest.fixture
def session(database: Database) -> Iterator[Session]:
    factory = make_session_factory(database.engine)
    with factory() as session:
        yield session


@pytest.fixture
def venue(session: Session) -> Venue:
    return create_venue(session, {"name": "lab", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3})


def _stored_version(session: Session, venue_id: int) -> int:
    session.expire_all()
    return session.get(Venue, venue_id).map_version  # type: ignore[union-attr]


@pytest.mark.parametrize(
    "conditions",
    [None, "*", frozenset({1}), frozenset({1, 5}), Preconditions(if_none_match=frozenset({4}))],
    ids=["none", "star", "current", "listed", "if-none-match-old"],
)
def test_preconditions_that_hold_bump_the_version_once(session: Session, venue: Venue, conditions) -> None:
    assert claim_map_version(session, venue, conditions) == 2 == venue.map_version
    session.commit()
    assert _stored_version(session, venue.id) == 2


@pytest.mark.parametrize(
    "conditions",
    [
        frozenset({7}),
        frozenset(),  # only weak tags were sent: they never match
        Preconditions(if_none_match="*"),
        Preconditions(if_none_match=frozenset({1})),
        Preconditions(if_match=frozenset({1}), if_none_match=frozenset({1})),
    ],
    ids=["stale", "weak-only", "if-none-match-star", "if-none-match-current", "both"],
)
def test_preconditions_that_fail_are_412_and_change_nothing(
    session: Session, venue: Venue, conditions
) -> None:
    with pytest.raises(PreconditionFailed) as caught:
        claim_map_version(session, venue, conditions)
    assert caught.value.extra["current_version"] == 1
    assert _stored_version(session, venue.id) == 1


def test_a_required_if_match_is_428(session: Session, venue: Venue) -> None:
    with pytest.raises(PreconditionRequired):
        claim_map_version(session, venue, Preconditions(if_none_match=frozenset({9})), required=True)
    assert claim_map_version(session, venue, "*", required=True) == 2


def test_a_venue_deleted_meanwhile_is_404(session: Session, database: Database, venue: Venue) -> None:
    with make_session_factory(database.engine)() as other:
        other.delete(other.get(Venue, venue.id))
        other.commit()
    with pytest.raises(NotFound, match=f"venue {venue.id} does not exist"):
        claim_map_version(session, venue)


def test_get_or_404_and_paginate(session: Session, venue: Venue) -> None:
    assert get_or_404(session, Venue, venue.id) is venue
    with pytest.raises(NotFound) as caught:
        get_or_404(session, Venue, 999)
    assert str(caught.value) == "venue 999 does not exist" and caught.value.extra == {"venue_id": 999}
    for i in range(4):
        create_venue(session, {"name": f"v{i}", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1})
    page = paginate(session, Venue, limit=2, offset=1)
    assert [v.name for v in page.items] == ["v0", "v1"] and (page.total, page.limit, page.offset) == (5, 2, 1)
    assert paginate(session, Venue, limit=10, offset=0, name="v3").total == 1


# --- the map's lock: preconditions evaluated in the locking statement ------------------------------------


def test_a_writer_queued_on_the_lock_sees_the_version_its_predecessor_wrote(
    session: Session, database: Database, venue: Venue
) -> None:
    """B's If-Match holds when B arrives, but A holds the map: B waits, and is judged on A's new version.

    This is the path the unlocked pre-check cannot decide: the conditional UPDATE re-evaluates B's
    If-Match after A commits (PostgreSQL's row lock, SQLite's write lock), so B gets 412, not a write.
    """
    factory = make_session_factory(database.engine)
    outcome: list[object] = []
    started = threading.Event()

    def writer_b() -> None:
        with factory() as other:
            started.set()
            try:
                outcome.append(claim_map_version(other, get_venue(other, venue.id), frozenset({1})))
            except PreconditionFailed as error:
                outcome.append(error)

    locked = lock_map(session, venue.id, frozenset({1}))  # A holds the map at version 1
    thread = threading.Thread(target=writer_b)
    thread.start()
    assert started.wait(timeout=10)
    time.sleep(0.3)
    assert outcome == []  # B is waiting for A's lock
    assert bump_map_version(session, locked) == 2
    session.commit()
    thread.join(timeout=30)
    assert len(outcome) == 1 and isinstance(outcome[0], PreconditionFailed), outcome
    assert outcome[0].extra["current_version"] == 2
    assert _stored_version(session, venue.id) == 2


def test_an_unknown_venue_is_404_before_any_precondition(session: Session) -> None:
    for conditions in (None, "*", Preconditions(if_none_match="*"), frozenset({1})):
        with pytest.raises(NotFound):
            lock_map(session, 999, conditions, required=True)


def test_claim_refuses_a_caller_whose_reads_are_older_than_the_lock(
    session: Session, database: Database, venue: Venue
) -> None:
    """A caller that read the map at version 1 must not write on top of version 2 (409, nothing written)."""
    with make_session_factory(database.engine)() as other:
        claim_map_version(other, get_venue(other, venue.id))
        other.commit()
    with pytest.raises(Conflict, match="changed while this request ran"):
        claim_map_version(session, venue)  # ``venue`` still says version 1
    assert _stored_version(session, venue.id) == 2


def test_read_one_version_rereads_until_no_write_lands_in_between(
    session: Session, database: Database, venue: Venue
) -> None:
    """What ``read`` returns always belongs to the version on the returned venue, even while writers commit."""
    other_factory = make_session_factory(database.engine)
    calls: list[int] = []

    def read(seen: Venue) -> int:
        calls.append(seen.map_version)
        if len(calls) <= CONSISTENT_READ_ATTEMPTS:  # a write lands during every unlocked attempt
            with other_factory() as other:
                claim_map_version(other, get_venue(other, venue.id))
                other.commit()
        return seen.map_version

    read_venue, read_version = read_one_version(session, venue.id, read)
    session.commit()
    start = 1
    assert calls == [start + i for i in range(CONSISTENT_READ_ATTEMPTS + 1)]  # the last read took the lock
    assert read_version == read_venue.map_version == start + CONSISTENT_READ_ATTEMPTS
    assert _stored_version(session, venue.id) == read_version  # the locked read wrote nothing


def test_read_one_version_of_a_deleted_venue_is_404(
    session: Session, database: Database, venue: Venue
) -> None:
    def read(_: Venue) -> None:
        with make_session_factory(database.engine)() as other:
            delete_venue(other, venue.id)

    with pytest.raises(NotFound):
        read_one_version(session, venue.id, read)


def test_a_controller_deleted_while_an_led_is_being_wired_to_it_is_409(
    session: Session, database: Database, venue: Venue
) -> None:
    """Without the lock the delete counted no LEDs (the assignment was not committed yet), deleted the
    controller, and ``ON DELETE SET NULL`` unwired the LED behind the map version's back."""
    controller = create_controller(session, {"name": "box", "address": "loop://"})
    led, _ = create_led(session, venue.id, {"x_m": 1, "y_m": 1, "z_m": 2, "diameter_m": 0.1,
                                            "beacon": {"scheme": "manchester", "value": 1}})  # fmt: skip
    outcome: list[object] = []

    def delete_it() -> None:
        with make_session_factory(database.engine)() as other:
            try:
                delete_controller(other, controller.id)
                outcome.append("deleted")
            except Conflict as error:
                outcome.append(error)

    locked = lock_map(session, venue.id)  # an LED write in progress: wiring the LED to the controller
    session.execute(update(Led).where(Led.id == led.id).values(controller_id=controller.id, channel=1))
    thread = threading.Thread(target=delete_it)
    thread.start()
    time.sleep(0.3)
    assert outcome == []  # the delete waits for the write
    bump_map_version(session, locked)
    session.commit()
    thread.join(timeout=30)
    assert len(outcome) == 1 and isinstance(outcome[0], Conflict), outcome
    session.expire_all()
    assert session.get(Led, led.id).controller_id == controller.id  # type: ignore[union-attr]
