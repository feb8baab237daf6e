"""``claim_map_version`` and the query helpers, on each backend: RFC 9110 preconditions on the map's ETag."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy.orm import Session

from app.errors import NotFound, PreconditionFailed, PreconditionRequired
from app.persistence.models import Venue
from app.persistence.queries import get_or_404, paginate
from app.persistence.session import make_session_factory
from app.services.venues import Preconditions, claim_map_version, create_venue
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
