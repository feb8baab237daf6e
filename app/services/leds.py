"""LED-map use cases: one LED at a time, or the whole map replaced atomically.

Every write checks the LED against its venue (inside the box, beacon unique, CDMA code unique,
controller exists, controller channel unique, the venue's LED limit) before anything is stored, and
bumps the venue's map version through :func:`app.services.venues.claim_map_version`, which also
evaluates the request's If-Match / If-None-Match.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict, InvalidInput
from app.persistence.models import LED_FIELD_COLUMNS, Controller, Led, Venue, led_column_default
from app.persistence.queries import get_or_404
from app.services.venues import IfMatch, claim_map_version, get_venue, led_inside_venue

LedFields = Mapping[str, Any]

#: the setting that caps the LEDs of one venue, named in the errors that enforce it
LED_LIMIT_SETTING = "VLP_MAX_LEDS_PER_VENUE"


def get_led_map(session: Session, venue_id: int) -> tuple[Venue, list[Led]]:
    venue = get_venue(session, venue_id)
    leds = list(session.scalars(select(Led).where(Led.venue_id == venue_id).order_by(Led.id)))
    return venue, leds


def get_led(session: Session, venue_id: int, led_id: int) -> Led:
    return get_or_404(session, Led, led_id, what="LED", venue_id=venue_id)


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
) -> Led:
    """Add one LED; a venue already holding ``max_leds`` LEDs refuses it (409: its state conflicts)."""
    venue = get_venue(session, venue_id)
    row = _to_columns(venue, fields)
    others = list(session.scalars(select(Led).where(Led.venue_id == venue_id)))
    _check_map(session, venue, [row], existing=others)
    claim_map_version(session, venue, conditions, required=False)
    if max_leds is not None:
        # counted after the claim: concurrent writers are serialised on the venue, so the count is exact
        count = session.scalar(select(func.count(Led.id)).where(Led.venue_id == venue_id)) or 0
        if count >= max_leds:
            session.rollback()
            raise Conflict(
                f"venue {venue_id} already holds {count} LEDs, the most a venue may hold "
                f"(the {LED_LIMIT_SETTING} limit of {max_leds}); delete one first",
                max_leds_per_venue=max_leds,
            )
    led = Led(venue_id=venue_id, **row)
    session.add(led)
    _commit(session)
    session.refresh(led)
    return led


def update_led(
    session: Session, venue_id: int, led_id: int, changes: LedFields, conditions: IfMatch = None
) -> Led:
    venue = get_venue(session, venue_id)
    led = get_led(session, venue_id, led_id)
    merged = {column: getattr(led, column) for column in LED_FIELD_COLUMNS}
    merged.update(_to_columns(venue, changes, partial=True))
    if merged["lambertian_order"] is not None and merged["half_power_angle_deg"] is not None:
        # a PATCH that sets one of the two clears the other, so the LED keeps a single specification
        if "lambertian_order" in changes:
            merged["half_power_angle_deg"] = None
        else:
            merged["lambertian_order"] = None
    if merged["channel"] is not None and merged["controller_id"] is None:
        raise InvalidInput("channel needs a controller_id (set both, or clear the channel too)")
    if all(getattr(led, column) == value for column, value in merged.items()):
        return led  # nothing changes: keep the map version (and everyone's ETag)
    others = list(session.scalars(select(Led).where(Led.venue_id == venue_id, Led.id != led_id)))
    _check_map(session, venue, [merged], existing=others, rewriting={led_id})
    claim_map_version(session, venue, conditions, required=False)
    for column, value in merged.items():
        setattr(led, column, value)  # only the columns whose value differs are written
    _commit(session)
    session.refresh(led)
    return led


def delete_led(session: Session, venue_id: int, led_id: int, conditions: IfMatch = None) -> None:
    venue = get_venue(session, venue_id)
    led = get_led(session, venue_id, led_id)
    claim_map_version(session, venue, conditions, required=False)
    session.delete(led)
    session.commit()


def replace_led_map(
    session: Session,
    venue_id: int,
    leds: Sequence[LedFields],
    conditions: IfMatch,
    *,
    max_leds: int | None = None,
) -> tuple[Venue, list[Led]]:
    """Replace all LEDs of a venue in one transaction; nothing changes if any LED is rejected.

    ``conditions`` must carry an If-Match (428 without one; ``"*"`` overwrites whatever is stored). A map longer than
    ``max_leds`` is refused (422).
    """
    venue = get_venue(session, venue_id)
    check_map_size(len(leds), max_leds, venue_id=venue_id)
    rows = [_to_columns(venue, fields) for fields in leds]
    current_ids = set(session.scalars(select(Led.id).where(Led.venue_id == venue_id)))
    _check_map(session, venue, rows, existing=[], rewriting=current_ids)
    claim_map_version(session, venue, conditions, required=True)
    session.execute(delete(Led).where(Led.venue_id == venue_id))
    session.add_all([Led(venue_id=venue_id, **row) for row in rows])
    _commit(session)
    return get_led_map(session, venue_id)


# --- validation ------------------------------------------------------------------------------


def _to_columns(venue: Venue, fields: LedFields, *, partial: bool = False) -> dict[str, Any]:
    """Flatten the API's LED fields (nested beacon, facing vector) into model columns.

    Unless ``partial``, every column of :data:`~app.persistence.models.LED_FIELD_COLUMNS` is present,
    those not given at their model default.
    """
    row: dict[str, Any] = {}
    for key, value in fields.items():
        if key == "beacon":
            row["beacon_scheme"] = value["scheme"]
            row["beacon_value"] = value["value"]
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
    """Reject rows outside the venue (422), unknown controllers (422) and duplicates (409).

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
    controller_ids = {row["controller_id"] for row in rows if row.get("controller_id") is not None}
    if controller_ids:
        known = set(session.scalars(select(Controller.id).where(Controller.id.in_(controller_ids))))
        for missing in sorted(controller_ids - known):
            errors.append({"message": f"controller {missing} does not exist"})
    if errors:
        raise InvalidInput("; ".join(e["message"] for e in errors[:5]), errors=errors)

    seen_beacons: dict[tuple[str, int], str] = {
        (led.beacon_scheme, led.beacon_value): f"LED {led.id}" for led in existing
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
