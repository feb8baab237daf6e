"""Venue use cases: create, read, update, delete; map-version bookkeeping."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.errors import InvalidInput, NotFound, PreconditionFailed, PreconditionRequired
from app.persistence.models import Venue
from app.services.unique_names import commit_named, ensure_name_free

#: tolerance (m) when checking that an LED lies inside its venue's box; absorbs float round-off
BOX_TOLERANCE_M = 1e-9

#: an If-Match precondition as parsed by the API: None (header absent), "*" or the listed versions
IfMatch = None | str | frozenset[int]


def get_venue(session: Session, venue_id: int) -> Venue:
    venue = session.get(Venue, venue_id)
    if venue is None:
        raise NotFound(f"venue {venue_id} does not exist", venue_id=venue_id)
    return venue


def list_venues(session: Session, *, limit: int, offset: int) -> tuple[list[Venue], int]:
    total = session.scalar(select(func.count(Venue.id))) or 0
    venues = list(session.scalars(select(Venue).order_by(Venue.id).limit(limit).offset(offset)))
    return venues, total


def create_venue(session: Session, fields: Mapping[str, Any]) -> Venue:
    ensure_name_free(session, Venue, fields["name"], "venue")
    venue = Venue(**fields)
    session.add(venue)
    commit_named(session, "venue", fields["name"])
    session.refresh(venue)
    return venue


def update_venue(session: Session, venue_id: int, changes: Mapping[str, Any]) -> Venue:
    venue = get_venue(session, venue_id)
    if "name" in changes and changes["name"] != venue.name:
        ensure_name_free(session, Venue, changes["name"], "venue")
    for key, value in changes.items():
        setattr(venue, key, value)
    outside = [led for led in venue.leds if not led_inside_venue(venue, led.x_m, led.y_m, led.z_m)]
    if venue.path_graph is not None:
        nodes_out = [n.key for n in venue.path_graph.nodes if not led_inside_venue(venue, n.x_m, n.y_m, 0.0)]
        if nodes_out:
            session.rollback()
            raise InvalidInput(
                f"the new size would leave {len(nodes_out)} path node(s) outside the venue "
                f"({', '.join(nodes_out[:10])}); PUT a path graph that fits first"
            )
    if outside:
        session.rollback()
        labels = ", ".join(f"LED {led.id}" for led in outside[:10])
        raise InvalidInput(
            f"the new size would leave {len(outside)} LED(s) outside the venue ({labels}); "
            "move or delete them first"
        )
    commit_named(session, "venue", venue.name)
    session.refresh(venue)
    return venue


def delete_venue(session: Session, venue_id: int) -> None:
    venue = get_venue(session, venue_id)
    session.delete(venue)
    session.commit()


def led_inside_venue(venue: Venue, x_m: float, y_m: float, z_m: float) -> bool:
    """True when the point lies in the venue box [0, size_x] × [0, size_y] × [0, size_z]."""
    tol = BOX_TOLERANCE_M
    return (
        -tol <= x_m <= venue.size_x_m + tol
        and -tol <= y_m <= venue.size_y_m + tol
        and -tol <= z_m <= venue.size_z_m + tol
    )


def claim_map_version(session: Session, venue: Venue, if_match: IfMatch, *, required: bool) -> int:
    """Check the If-Match precondition and bump the venue's map version in one atomic UPDATE.

    The conditional ``UPDATE … WHERE map_version = :seen`` makes the check and the bump one step, so of
    two admins who read the same version only the first to write succeeds; the other gets 412.

    Returns the new map version.
    """
    if if_match is None and required:
        raise PreconditionRequired(
            "replacing a whole LED map needs an If-Match header with the map's ETag "
            "(GET the map first) or If-Match: * to overwrite whatever is stored"
        )
    seen = venue.map_version
    if isinstance(if_match, frozenset) and seen not in if_match:
        raise PreconditionFailed(
            f"the LED map of venue {venue.id} is at version {seen}, not {sorted(if_match)}; "
            "GET it again, reapply your change and retry",
            current_version=seen,
        )
    result = session.execute(
        update(Venue)
        .where(Venue.id == venue.id, Venue.map_version == seen)
        .values(map_version=Venue.map_version + 1)
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:  # someone else bumped it between our read and this write
        session.rollback()
        raise PreconditionFailed(f"the LED map of venue {venue.id} changed while this request ran; retry")
    session.refresh(venue, ["map_version"])
    return venue.map_version
