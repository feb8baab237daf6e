"""Venue use cases: create, read, update, delete; map-version bookkeeping and write preconditions."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import select, update
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from app.errors import InvalidInput, PreconditionFailed, PreconditionRequired
from app.persistence.models import Venue
from app.persistence.queries import ResultPage, get_or_404, not_found, paginate
from app.services.unique_names import create_named, delete_row, update_named

#: tolerance (m) when checking that an LED lies inside its venue's box; absorbs float round-off
BOX_TOLERANCE_M = 1e-9

#: an entity-tag list as parsed by the API: None (header absent), "*" (any) or the map versions listed
ETagList = None | Literal["*"] | frozenset[int]


@dataclass(frozen=True)
class Preconditions:
    """A request's conditional headers (RFC 9110 §13.1), parsed into map versions.

    ``if_match`` compares strongly (a weak tag never matches, so it is already left out);
    ``if_none_match`` weakly. Either is None when the header was not sent.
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


#: what :func:`claim_map_version` and the map-writing services take: the request's preconditions, or
#: just its parsed If-Match (None, "*" or versions)
IfMatch = Preconditions | ETagList


def as_preconditions(if_match: IfMatch) -> Preconditions:
    """Normalise an :data:`IfMatch` into :class:`Preconditions`."""
    return if_match if isinstance(if_match, Preconditions) else Preconditions(if_match=if_match)


def get_venue(session: Session, venue_id: int) -> Venue:
    return get_or_404(session, Venue, venue_id)


def list_venues(session: Session, *, limit: int, offset: int) -> ResultPage[Venue]:
    return paginate(session, Venue, limit=limit, offset=offset)


def create_venue(session: Session, fields: Mapping[str, Any]) -> Venue:
    return create_named(session, Venue, fields, "venue")


def update_venue(session: Session, venue_id: int, changes: Mapping[str, Any]) -> Venue:
    """Change a venue; a new size that would leave an LED or a path node outside it is refused (422)."""
    return update_named(session, get_venue(session, venue_id), changes, "venue", check=_contents_fit)


def _contents_fit(venue: Venue) -> None:
    if venue.path_graph is not None:
        nodes_out = [n.key for n in venue.path_graph.nodes if not led_inside_venue(venue, n.x_m, n.y_m, 0.0)]
        if nodes_out:
            raise InvalidInput(
                f"the new size would leave {len(nodes_out)} path node(s) outside the venue "
                f"({', '.join(nodes_out[:10])}); PUT a path graph that fits first"
            )
    outside = [led for led in venue.leds if not led_inside_venue(venue, led.x_m, led.y_m, led.z_m)]
    if outside:
        labels = ", ".join(f"LED {led.id}" for led in outside[:10])
        raise InvalidInput(
            f"the new size would leave {len(outside)} LED(s) outside the venue ({labels}); "
            "move or delete them first"
        )


def delete_venue(session: Session, venue_id: int) -> None:
    delete_row(session, get_venue(session, venue_id))


def led_inside_venue(venue: Venue, x_m: float, y_m: float, z_m: float) -> bool:
    """True when the point lies in the venue box [0, size_x] × [0, size_y] × [0, size_z]."""
    tol = BOX_TOLERANCE_M
    return (
        -tol <= x_m <= venue.size_x_m + tol
        and -tol <= y_m <= venue.size_y_m + tol
        and -tol <= z_m <= venue.size_z_m + tol
    )


def claim_map_version(
    session: Session, venue: Venue, if_match: IfMatch = None, *, required: bool = False
) -> int:
    """Evaluate the write's preconditions and bump the venue's map version, in one atomic UPDATE.

    RFC 9110 §13.2.2 semantics on the map's ETag (its ``map_version``):

    * If-Match listing versions: the UPDATE is ``… WHERE map_version IN (:listed)``, so the check and the
      bump are one step; of two writers who read the same version only the first succeeds, the other
      gets 412 (:class:`~app.errors.PreconditionFailed`).
    * If-None-Match: ``*`` always fails (every venue has a map, possibly empty); listed versions make the
      UPDATE ``… WHERE map_version NOT IN (:listed)``.
    * No precondition (or ``If-Match: *``): the UPDATE is unconditional, ``SET map_version =
      map_version + 1``. Concurrent writers queue on the venue row (PostgreSQL's row lock, SQLite's
      write lock) and are applied one after another: a write without If-Match never gets 412.
    * ``required`` (replacing a whole map) without If-Match: 428
      (:class:`~app.errors.PreconditionRequired`) and nothing is written.

    On a failed precondition the transaction is rolled back. Returns the new map version (also set on
    ``venue``).
    """
    conditions = as_preconditions(if_match)
    if conditions.if_match is None and required:
        raise PreconditionRequired(
            "replacing a whole LED map needs an If-Match header with the map's ETag "
            "(GET the map first) or If-Match: * to overwrite whatever is stored"
        )
    venue_id, seen = venue.id, venue.map_version  # read before a rollback expires the object
    if conditions.if_none_match == "*":
        session.rollback()
        raise PreconditionFailed(
            f"If-None-Match: * never holds for a write to the LED map of venue {venue_id}: the map exists "
            "(every venue has one, possibly empty); send If-Match with its ETag instead",
            current_version=seen,
        )
    statement = update(Venue).where(Venue.id == venue_id)
    if isinstance(conditions.if_match, frozenset):
        statement = statement.where(Venue.map_version.in_(conditions.if_match))
    if isinstance(conditions.if_none_match, frozenset):
        statement = statement.where(Venue.map_version.not_in(conditions.if_none_match))
    new_version = session.execute(
        statement.values(map_version=Venue.map_version + 1)
        .returning(Venue.map_version)
        .execution_options(synchronize_session=False)
    ).scalar_one_or_none()
    if new_version is None:  # a precondition failed, or the venue was deleted meanwhile
        session.rollback()
        current = session.scalar(select(Venue.map_version).where(Venue.id == venue_id))
        if current is None:
            raise not_found(Venue, venue_id)
        raise precondition_failed(venue_id, current, conditions)
    set_committed_value(venue, "map_version", new_version)
    return new_version


def precondition_failed(venue_id: int, current: int, conditions: Preconditions) -> PreconditionFailed:
    """The 412 for the LED map of ``venue_id`` at version ``current``, saying which precondition failed."""
    if conditions.if_match_fails(current):
        listed = sorted(conditions.if_match) if isinstance(conditions.if_match, frozenset) else []
        detail = (
            f"the LED map of venue {venue_id} is at version {current}, not {listed}; "
            "GET it again, reapply your change and retry"
        )
    elif conditions.if_none_match_fails(current):
        detail = f"the LED map of venue {venue_id} is at version {current}, which If-None-Match lists"
    else:  # it held when we looked again: another write slipped in between the two reads
        detail = f"the LED map of venue {venue_id} changed while this request ran; GET it again and retry"
    return PreconditionFailed(detail, current_version=current)
