"""LED-map use cases: one LED at a time, or the whole map replaced atomically.

Every write locks the venue's map first (:func:`app.services.venues.locked_map`, which also evaluates
the request's If-Match / If-None-Match), then reads the current LEDs, checks the change against them
(inside the box, usable — a camera beacon or a photodiode parameter —, beacon unique, CDMA code unique,
controller exists, controller channel unique, the venue's LED limit) and only then bumps the map version and writes, in the same transaction. A write
that changes nothing keeps the version, but its preconditions are evaluated all the same: a stale
If-Match is 412 for it too.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

from sqlalchemy import delete, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict, InvalidInput
from app.persistence.models import LED_FIELD_COLUMNS, Controller, Led, Venue, led_column_default
from app.persistence.queries import get_or_404, not_found
from app.services.venues import (
    IfMatch,
    bump_map_version,
    led_inside_venue,
    locked_map,
    read_one_version,
)

LedFields = Mapping[str, Any]

#: the setting that caps the LEDs of one venue, named in the errors that enforce it
LED_LIMIT_SETTING = "VLP_MAX_LEDS_PER_VENUE"

#: the photodiode parameters any one of which makes an LED without a camera beacon usable: a transmit
#: power or a calibrated gain (the received-power model), or a CDMA code (its signal in a sample stream)
PD_PARAMETER_FIELDS = ("tx_power_w", "calibrated_gain", "cdma_code_index")


def usability_problem(fields: Mapping[str, Any]) -> str | None:
    """Why an LED could serve no fix at all — neither a camera beacon nor a photodiode parameter — or None.

    The reason reads after the LED's name: ``f"LED 7 {problem}"``.

    ``fields`` in either shape: the API's (a nested ``beacon``) or the model's columns (``beacon_value``).
    """
    if fields.get("beacon") is not None or fields.get("beacon_value") is not None:
        return None
    if any(fields.get(name) is not None for name in PD_PARAMETER_FIELDS):
        return None
    return (
        "needs a camera beacon or a photodiode parameter (tx_power_w, calibrated_gain or cdma_code_index): "
        "without either no fix can use it"
    )


def get_led_map(session: Session, venue_id: int) -> tuple[Venue, list[Led]]:
    """The venue and its LEDs (by id), read at one map version: the one on the returned venue."""
    return read_one_version(session, venue_id, lambda venue: _stored_leds(session, venue_id))


def get_led(session: Session, venue_id: int, led_id: int, *, fresh: bool = False) -> Led:
    """One LED of a venue (404 if unknown there); ``fresh`` re-reads it even if the session has it."""
    return get_or_404(session, Led, led_id, what="LED", venue_id=venue_id, populate_existing=fresh)


def read_led(session: Session, venue_id: int, led_id: int) -> tuple[Led, int]:
    """One LED and the map version it belongs to (the version its ETag names)."""
    venue, led = read_one_version(
        session, venue_id, lambda venue: get_led(session, venue_id, led_id, fresh=True)
    )
    return led, venue.map_version


def _stored_leds(session: Session, venue_id: int, *, without: int | None = None) -> list[Led]:
    """The venue's LEDs as stored now (by id), optionally without LED ``without``."""
    query = select(Led).where(Led.venue_id == venue_id)
    if without is not None:
        query = query.where(Led.id != without)
    return list(session.scalars(query.order_by(Led.id).execution_options(populate_existing=True)))


def check_map_size(
    count: int, max_leds: int | None, *, venue_id: int | None = None, exact: bool = True
) -> None:
    """Refuse (422) a whole map of ``count`` LEDs when a venue may hold at most ``max_leds``.

    ``exact=False`` when ``count`` is only how far a reader got (a CSV stops being read at the limit).
    """
    if max_leds is None or count <= max_leds:
        return
    venue = "a venue" if venue_id is None else f"venue {venue_id}"
    given = f" ({count} given)" if exact else ""
    raise InvalidInput(
        f"the LED map holds more than {max_leds} LEDs{given}, the most {venue} may hold "
        f"(the {LED_LIMIT_SETTING} limit)",
        max_leds_per_venue=max_leds,
    )


def create_led(
    session: Session,
    venue_id: int,
    fields: LedFields,
    conditions: IfMatch = None,
    *,
    max_leds: int | None = None,
) -> tuple[Led, int]:
    """Add one LED; returns it and the new map version.

    A venue already holding ``max_leds`` LEDs refuses it (409: its state conflicts); the count is exact,
    as writers of one venue run one after another.
    """
    row = _to_columns(fields)
    with locked_map(session, venue_id, conditions) as venue:
        others = _stored_leds(session, venue_id)
        _check_map(session, venue, [row], existing=others)
        if max_leds is not None and len(others) >= max_leds:
            raise Conflict(
                f"venue {venue_id} already holds {len(others)} LEDs, the most a venue may hold "
                f"(the {LED_LIMIT_SETTING} limit of {max_leds}); delete one first",
                max_leds_per_venue=max_leds,
            )
        version = bump_map_version(session, venue)
        led = Led(venue_id=venue_id, **row)
        session.add(led)
        _commit(session)
    return led, version


def update_led(
    session: Session, venue_id: int, led_id: int, changes: LedFields, conditions: IfMatch = None
) -> tuple[Led, int]:
    """Change one LED; returns it and the map version it is now at.

    A change that leaves every field as it is writes nothing and keeps the map version (and so every
    ETag) — once its preconditions held: a stale If-Match is 412 for it as for any write.
    """
    partial = _to_columns(changes, partial=True)
    with locked_map(session, venue_id, conditions) as venue:
        led = get_led(session, venue_id, led_id, fresh=True)
        merged = {column: getattr(led, column) for column in LED_FIELD_COLUMNS}
        merged.update(partial)
        if merged["lambertian_order"] is not None and merged["half_power_angle_deg"] is not None:
            # a PATCH that sets one of the two clears the other, so the LED keeps a single specification
            if "lambertian_order" in changes:
                merged["half_power_angle_deg"] = None
            else:
                merged["lambertian_order"] = None
        if merged["channel"] is not None and merged["controller_id"] is None:
            raise InvalidInput("channel needs a controller_id (set both, or clear the channel too)")
        if all(getattr(led, column) == value for column, value in merged.items()):
            session.commit()  # nothing changes: the lock's no-op rewrite ends, the version stays
            return led, venue.map_version
        others = _stored_leds(session, venue_id, without=led_id)
        _check_map(session, venue, [merged], existing=others, rewriting={led_id})
        version = bump_map_version(session, venue)
        for column, value in merged.items():
            setattr(led, column, value)  # only the columns whose value differs are written
        _commit(session)
    return led, version


def delete_led(session: Session, venue_id: int, led_id: int, conditions: IfMatch = None) -> int:
    """Remove one LED (404 if it is not in the venue, also when deleted meanwhile); returns the new version."""
    with locked_map(session, venue_id, conditions) as venue:
        deleted = session.execute(
            delete(Led).where(Led.id == led_id, Led.venue_id == venue_id).returning(Led.id)
        ).scalar_one_or_none()
        if deleted is None:
            raise not_found(Led, led_id, what="LED", venue_id=venue_id)
        version = bump_map_version(session, venue)
        session.commit()
    return version


def replace_led_map(
    session: Session,
    venue_id: int,
    leds: Sequence[LedFields],
    conditions: IfMatch,
    *,
    max_leds: int | None = None,
) -> tuple[Venue, list[Led]]:
    """Replace all LEDs of a venue in one transaction; nothing changes if any LED is rejected.

    ``conditions`` must carry an If-Match (428 without one; ``"*"`` overwrites whatever is stored). A map
    longer than ``max_leds`` is refused (422). Returns the venue (at its new map version) and the LEDs
    stored.
    """
    check_map_size(len(leds), max_leds, venue_id=venue_id)
    rows = [_to_columns(fields) for fields in leds]
    with locked_map(session, venue_id, conditions, required=True) as venue:
        current_ids = set(session.scalars(select(Led.id).where(Led.venue_id == venue_id)))
        _check_map(session, venue, rows, existing=[], rewriting=current_ids)
        bump_map_version(session, venue)
        session.execute(delete(Led).where(Led.venue_id == venue_id))
        stored = [Led(venue_id=venue_id, **row) for row in rows]
        session.add_all(stored)
        _commit(session)
    return venue, sorted(stored, key=lambda led: led.id)


# --- validation ------------------------------------------------------------------------------


def _to_columns(fields: LedFields, *, partial: bool = False) -> dict[str, Any]:
    """Flatten the API's LED fields (nested beacon, facing vector) into model columns.

    Unless ``partial``, every column of :data:`~app.persistence.models.LED_FIELD_COLUMNS` is present,
    those not given at their model default.
    """
    row: dict[str, Any] = {}
    for key, value in fields.items():
        if key == "beacon":  # None: no camera beacon, both columns NULL
            row["beacon_scheme"] = None if value is None else value["scheme"]
            row["beacon_value"] = None if value is None else value["value"]
        elif key == "facing":
            row["facing_x"], row["facing_y"], row["facing_z"] = (float(v) for v in value)
        elif key in LED_FIELD_COLUMNS:
            row[key] = value
        else:
            raise InvalidInput(f"unknown LED field {key!r}")
    if not partial:
        for column in LED_FIELD_COLUMNS:
            row.setdefault(column, led_column_default(column))
    return row


def _describe(row: Mapping[str, Any], index: int | None) -> str:
    where = f"LED #{index + 1} in the map" if index is not None else "the LED"
    label = f" ({row['label']!r})" if row.get("label") else ""
    return where + label


def _check_map(
    session: Session,
    venue: Venue,
    rows: Sequence[Mapping[str, Any]],
    *,
    existing: Sequence[Led],
    rewriting: Collection[int] = (),
) -> None:
    """Reject rows outside the venue (422), unusable rows (neither a beacon nor a photodiode parameter,
    422), unknown controllers (422) and duplicates (409).

    ``existing``: the venue's LEDs that stay as they are. ``rewriting``: ids of the stored LEDs that
    ``rows`` replace (the LED being patched, or the whole map), whose current values must not count.
    """
    many = len(rows) > 1
    errors: list[dict[str, Any]] = []
    for i, row in enumerate(rows):
        if not led_inside_venue(venue, row["x_m"], row["y_m"], row["z_m"]):
            errors.append(
                {
                    "index": i,
                    "message": (
                        f"{_describe(row, i if many else None)} at ({row['x_m']}, {row['y_m']}, {row['z_m']}) m "
                        f"lies outside venue {venue.id} ({venue.size_x_m} × {venue.size_y_m} × "
                        f"{venue.size_z_m} m)"
                    ),
                }
            )
        if (problem := usability_problem(row)) is not None:
            errors.append({"index": i, "message": f"{_describe(row, i if many else None)} {problem}"})
    controller_ids = {row["controller_id"] for row in rows if row.get("controller_id") is not None}
    if controller_ids:
        known = set(session.scalars(select(Controller.id).where(Controller.id.in_(controller_ids))))
        for missing in sorted(controller_ids - known):
            errors.append({"message": f"controller {missing} does not exist"})
    if errors:
        raise InvalidInput("; ".join(e["message"] for e in errors[:5]), errors=errors)

    seen_beacons: dict[tuple[str, int], str] = {
        (led.beacon_scheme, led.beacon_value): f"LED {led.id}"
        for led in existing
        if led.beacon_scheme is not None and led.beacon_value is not None
    }
    seen_codes: dict[int, str] = {
        led.cdma_code_index: f"LED {led.id}" for led in existing if led.cdma_code_index is not None
    }
    seen_channels: dict[tuple[int, int], str] = {
        (led.controller_id, led.channel): f"LED {led.id}"
        for led in existing
        if led.controller_id is not None and led.channel is not None
    }
    # a channel is unique per controller across venues too
    channel_rows = [r for r in rows if r.get("controller_id") is not None and r.get("channel") is not None]
    if channel_rows:
        excluded = {led.id for led in existing} | set(rewriting)
        query = select(Led).where(Led.controller_id.in_({r["controller_id"] for r in channel_rows}))
        for led in session.scalars(query):
            if led.id not in excluded and led.controller_id is not None and led.channel is not None:
                seen_channels.setdefault(
                    (led.controller_id, led.channel), f"LED {led.id} of venue {led.venue_id}"
                )
    for i, row in enumerate(rows):
        who = _describe(row, i if many else None)
        if (
            row["beacon_scheme"] is not None and row["beacon_value"] is not None
        ):  # beacon-less LEDs never clash
            beacon = (row["beacon_scheme"], row["beacon_value"])
            if beacon in seen_beacons:
                raise Conflict(
                    f"{who} has beacon {beacon[0]} {beacon[1]}, already used by {seen_beacons[beacon]} "
                    f"of venue {venue.id}; beacons must be unique within a venue",
                    index=i,
                )
            seen_beacons[beacon] = _describe(row, i) if many else "another LED"
        code = row.get("cdma_code_index")
        if code is not None:
            if code in seen_codes:
                raise Conflict(f"{who} has CDMA code {code}, already used by {seen_codes[code]}", index=i)
            seen_codes[code] = _describe(row, i)
        if row.get("controller_id") is not None and row.get("channel") is not None:
            key = (row["controller_id"], row["channel"])
            if key in seen_channels:
                raise Conflict(
                    f"{who} uses channel {key[1]} of controller {key[0]}, already driving {seen_channels[key]}",
                    index=i,
                )
            seen_channels[key] = _describe(row, i)


def _commit(session: Session) -> None:
    try:
        session.commit()
    except IntegrityError as error:  # a concurrent writer slipped a duplicate in
        session.rollback()
        raise Conflict(f"the LED map conflicts with stored data: {error.orig}") from error
