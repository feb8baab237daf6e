"""Venue use cases: create, read, update, delete; the map's version, its lock and write preconditions.

A venue's LEDs and path graph form its *map*, versioned by ``Venue.map_version`` (the map's ETags are
made from it in the API layer). Every write to the map runs in one transaction shaped like this::

    with locked_map(session, venue_id, preconditions) as venue:   # 404 / 428 / 412, or the map is ours
        ... read the current LEDs or paths, validate the change against them ...
        if the change changes something:
            bump_map_version(session, venue)
            ... write ...
        session.commit()                                           # ends the transaction, frees the map

:func:`lock_map` evaluates the request's preconditions *in* the statement that locks the venue row (a
conditional ``UPDATE`` that rewrites the row unchanged), so the check, everything read afterwards and
the write all see one state of the map: no write slips in between. Concurrent writers queue on that row
(PostgreSQL's row lock, SQLite's write lock) and run one after another.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from app.errors import Conflict, PreconditionFailed, PreconditionRequired
from app.persistence.models import Venue
from app.persistence.queries import ResultPage, get_or_404, not_found, paginate
from app.services.unique_names import create_named, update_named

T = TypeVar("T")

#: tolerance (m) when checking that an LED lies inside its venue's box; absorbs float round-off
BOX_TOLERANCE_M = 1e-9

#: how often :func:`read_one_version` re-reads while writers keep changing the map, before it takes the lock
CONSISTENT_READ_ATTEMPTS = 3

#: an entity-tag list as parsed by the API: None (header absent), "*" (any) or the map versions listed
ETagList = None | Literal["*"] | frozenset[int]


@dataclass(frozen=True)
class Preconditions:
    """A write's conditional headers (RFC 9110 §13.1), reduced to the map versions they name.

    ``if_match`` compares strongly (a weak tag never matches, so the API has already left it out);
    ``if_none_match`` weakly. Either is None when the header was not sent. Every representation of the
    map (JSON, CSV) names the same version, so either one's ETag works in a write's If-Match.
    """

    if_match: ETagList = None
    if_none_match: ETagList = None

    def if_match_fails(self, version: int) -> bool:
        """True when If-Match was sent and names neither ``*`` nor ``version``."""
        return isinstance(self.if_match, frozenset) and version not in self.if_match

    def if_none_match_fails(self, version: int) -> bool:
        """True when If-None-Match was sent and matches: ``*`` (the map always exists) or ``version``."""
        return self.if_none_match == "*" or (
            isinstance(self.if_none_match, frozenset) and version in self.if_none_match
        )


#: what :func:`lock_map` and the map-writing services take: the request's preconditions, or just its
#: parsed If-Match (None, "*" or versions)
IfMatch = Preconditions | ETagList


def as_preconditions(if_match: IfMatch) -> Preconditions:
    """Normalise an :data:`IfMatch` into :class:`Preconditions`."""
    return if_match if isinstance(if_match, Preconditions) else Preconditions(if_match=if_match)


def get_venue(session: Session, venue_id: int, *, fresh: bool = False) -> Venue:
    """The venue (404 if unknown); ``fresh`` re-reads it even if this session has it already."""
    return get_or_404(session, Venue, venue_id, populate_existing=fresh)


def list_venues(session: Session, *, limit: int, offset: int) -> ResultPage[Venue]:
    return paginate(session, Venue, limit=limit, offset=offset)


def create_venue(session: Session, fields: Mapping[str, Any]) -> Venue:
    return create_named(session, Venue, fields, "venue")


def update_venue(session: Session, venue_id: int, changes: Mapping[str, Any]) -> Venue:
    """Change a venue; a new size that would leave an LED or a path node outside it is refused (409).

    That is a conflict with the venue's stored contents (RFC 9110 §15.5.10), not a malformed request: the
    same size is fine once the LEDs or nodes are moved.

    The map is locked while the change is checked and stored, so an LED written meanwhile cannot land
    outside the new size; the map version does not change (the venue record is not part of the map).
    """
    with locked_map(session, venue_id) as venue:
        return update_named(session, venue, changes, "venue", check=_contents_fit)


def _contents_fit(venue: Venue) -> None:
    if venue.path_graph is not None:
        nodes_out = [n.key for n in venue.path_graph.nodes if not led_inside_venue(venue, n.x_m, n.y_m, 0.0)]
        if nodes_out:
            raise Conflict(
                f"the new size would leave {len(nodes_out)} path node(s) outside the venue "
                f"({', '.join(nodes_out[:10])}); PUT a path graph that fits first"
            )
    outside = [led for led in venue.leds if not led_inside_venue(venue, led.x_m, led.y_m, led.z_m)]
    if outside:
        labels = ", ".join(f"LED {led.id}" for led in outside[:10])
        raise Conflict(
            f"the new size would leave {len(outside)} LED(s) outside the venue ({labels}); "
            "move or delete them first"
        )


def delete_venue(session: Session, venue_id: int) -> None:
    """Delete a venue with its LEDs and path graph (the database cascades); 404 if it is already gone.

    One ``DELETE … RETURNING``: it waits for a map write in progress (the venue row is locked) and
    deletes whatever that write stored; a write that comes after it finds no venue (404).
    """
    deleted = session.execute(
        delete(Venue).where(Venue.id == venue_id).returning(Venue.id)
    ).scalar_one_or_none()
    if deleted is None:
        session.rollback()
        raise not_found(Venue, venue_id)
    session.commit()


def led_inside_venue(venue: Venue, x_m: float, y_m: float, z_m: float) -> bool:
    """True when the point lies in the venue box [0, size_x] × [0, size_y] × [0, size_z]."""
    tol = BOX_TOLERANCE_M
    return (
        -tol <= x_m <= venue.size_x_m + tol
        and -tol <= y_m <= venue.size_y_m + tol
        and -tol <= z_m <= venue.size_z_m + tol
    )


# --- the map's lock, version and preconditions ------------------------------------------------------


def lock_map(session: Session, venue_id: int, if_match: IfMatch = None, *, required: bool = False) -> Venue:
    """Evaluate a map write's preconditions and lock the venue's map for the rest of the transaction.

    RFC 9110 §13.2 on the map's version (which every ETag of the map names):

    * If-Match listing versions: the locking ``UPDATE`` is ``… WHERE map_version IN (:listed)``; of two
      writers who read the same version, the second finds the first's new version and gets 412
      (:class:`~app.errors.PreconditionFailed`). This holds for writes that turn out to change nothing.
    * If-None-Match: ``*`` always fails (every venue has a map, possibly empty); listed versions make the
      ``UPDATE`` ``… WHERE map_version NOT IN (:listed)``.
    * No precondition (or ``If-Match: *``): the ``UPDATE`` is unconditional; concurrent writers queue on
      the venue row and run one after another, so a write without If-Match never gets 412.
    * ``required`` (replacing a whole map) without If-Match: 428
      (:class:`~app.errors.PreconditionRequired`) and nothing is written.
    * An unknown venue (or one deleted meanwhile) is 404, whatever the preconditions.

    A precondition that already fails on the version read before locking is 412 at once (the request
    fails at that moment; no lock is taken); one that holds then is checked again by the ``UPDATE``.

    The ``UPDATE`` rewrites the row with its own values (``updated_at`` included), so it changes nothing;
    it only takes the lock. Returns the venue, freshly read under the lock; the caller ends the
    transaction (commit or rollback) to release it, or uses :func:`locked_map`, which rolls back on error.
    """
    conditions = as_preconditions(if_match)
    # Decided without the lock when it can be: a precondition that fails now fails at this moment of the
    # request, and a 412 then needs no lock (under contention most conditional writes are 412s).
    current = session.scalar(select(Venue.map_version).where(Venue.id == venue_id))
    if current is None:  # no venue, no map: 404 whatever the headers
        session.rollback()
        raise not_found(Venue, venue_id)
    if conditions.if_match is None and required:
        session.rollback()
        raise PreconditionRequired(
            "replacing a whole LED map needs an If-Match header with the map's ETag "
            "(GET the map first) or If-Match: * to overwrite whatever is stored"
        )
    if conditions.if_match_fails(current) or conditions.if_none_match_fails(current):
        session.rollback()
        raise precondition_failed(venue_id, current, conditions)
    statement = update(Venue).where(Venue.id == venue_id)
    if isinstance(conditions.if_match, frozenset):
        statement = statement.where(Venue.map_version.in_(conditions.if_match))
    if isinstance(conditions.if_none_match, frozenset):
        statement = statement.where(Venue.map_version.not_in(conditions.if_none_match))
    locked = session.execute(
        statement.values(map_version=Venue.map_version, updated_at=Venue.updated_at)
        .returning(Venue.id)
        .execution_options(synchronize_session=False)
    ).scalar_one_or_none()
    if locked is None:  # a precondition failed, or there is no such venue
        session.rollback()
        current = session.scalar(select(Venue.map_version).where(Venue.id == venue_id))
        session.rollback()
        if current is None:
            raise not_found(Venue, venue_id)
        raise precondition_failed(venue_id, current, conditions)
    return get_venue(session, venue_id, fresh=True)


@contextmanager
def locked_map(
    session: Session, venue_id: int, if_match: IfMatch = None, *, required: bool = False
) -> Iterator[Venue]:
    """:func:`lock_map` as a block: the venue, locked; any error inside rolls back (nothing is stored).

    The block ends the transaction itself (``session.commit()``) when it succeeds.
    """
    venue = lock_map(session, venue_id, if_match, required=required)
    try:
        yield venue
    except BaseException:
        session.rollback()
        raise


def bump_map_version(session: Session, venue: Venue) -> int:
    """Advance the map version of a venue whose map this transaction has locked; returns the new version."""
    new_version = session.execute(
        update(Venue)
        .where(Venue.id == venue.id)
        .values(map_version=Venue.map_version + 1)
        .returning(Venue.map_version)
        .execution_options(synchronize_session=False)
    ).scalar_one()
    set_committed_value(venue, "map_version", new_version)
    return int(new_version)


def claim_map_version(
    session: Session, venue: Venue, if_match: IfMatch = None, *, required: bool = False
) -> int:
    """:func:`lock_map` and :func:`bump_map_version` at once, for a caller that read the map before.

    ``venue`` is the venue as the caller read it: when its ``map_version`` is no longer the current one
    (another write came in between the caller's reads and this lock), what the caller read is stale,
    so nothing is written and the request is refused with 409 (:class:`~app.errors.Conflict`; with
    If-Match that write would already have made it a 412). Returns the new version (also set on
    ``venue``). New code locks first (:func:`locked_map`), reads, then bumps, and never sees stale data.
    """
    seen = venue.map_version
    locked = lock_map(session, venue.id, if_match, required=required)
    if locked.map_version != seen:
        session.rollback()
        raise Conflict(
            f"the LED map of venue {venue.id} changed while this request ran (version {seen} became "
            f"{locked.map_version}); nothing was stored: retry"
        )
    new_version = bump_map_version(session, locked)
    set_committed_value(venue, "map_version", new_version)
    return new_version


def read_one_version(session: Session, venue_id: int, read: Callable[[Venue], T]) -> tuple[Venue, T]:
    """Run ``read(venue)`` so that what it reads belongs to the map version on the returned venue.

    Reads take no lock: the version is read before and after ``read``; as every write bumps it in the
    transaction that changes the map, an unchanged version means nothing was written in between (each
    statement sees only committed data). When writers keep changing the map, after
    :data:`CONSISTENT_READ_ATTEMPTS` tries the map is locked for the read. ``read`` must load rows
    fresh (``populate_existing``): an earlier attempt may have left older copies in the session.
    NotFound (404) when the venue does not exist or is deleted meanwhile.
    """
    for _ in range(CONSISTENT_READ_ATTEMPTS):
        venue = get_venue(session, venue_id, fresh=True)
        result = read(venue)
        after = session.scalar(select(Venue.map_version).where(Venue.id == venue_id))
        if after is None:
            raise not_found(Venue, venue_id)
        if after == venue.map_version:
            return venue, result
    with locked_map(session, venue_id) as venue:
        result = read(venue)
        session.commit()
    return venue, result


def precondition_failed(venue_id: int, current: int, conditions: Preconditions) -> PreconditionFailed:
    """The 412 for the LED map of ``venue_id`` at version ``current``, saying which precondition failed."""
    if conditions.if_match_fails(current):
        listed = sorted(conditions.if_match) if isinstance(conditions.if_match, frozenset) else []
        if listed:
            detail = (
                f"the LED map of venue {venue_id} is at version {current}, not {listed}; "
                "GET it again, reapply your change and retry"
            )
        else:
            detail = (
                f"If-Match names no current ETag of the LED map of venue {venue_id}, which is at version "
                f"{current} (a weak or foreign ETag never matches); GET it again and retry"
            )
    elif conditions.if_none_match == "*":
        detail = (
            f"If-None-Match: * never holds for a write to the LED map of venue {venue_id}: the map exists "
            "(every venue has one, possibly empty); send If-Match with its ETag instead"
        )
    elif conditions.if_none_match_fails(current):
        detail = f"the LED map of venue {venue_id} is at version {current}, which If-None-Match lists"
    else:  # it held when we looked again: another write slipped in between the two reads
        detail = f"the LED map of venue {venue_id} changed while this request ran; GET it again and retry"
    return PreconditionFailed(detail, current_version=current)
