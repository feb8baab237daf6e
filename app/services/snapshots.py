"""Venue snapshots for the pure pipelines, and how a pipeline's refusal becomes a domain error.

A fix use case reads what it needs (venue, LED map, camera profile) in one short read transaction,
freezes it into a :class:`~app.algorithms.venue.VenueSnapshot`, ends the transaction — so no database
connection is held during the CPU work — and only then runs the pipeline.

:class:`VenueSnapshotCache` keeps each worker's snapshots. At most once per check interval a fix
reads the venue's ``(map_version, updated_at)`` pair (one primary-key read), and the snapshot is rebuilt
only when it changed: ``map_version`` changes with every LED or path-graph write and ``updated_at`` with
every change of the venue's own fields (size, azimuth, accuracy settings). Between checks no query is
made at all; map writes through the API evict the venue in every worker (see the class).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.algorithms.errors import MeasurementRejected, MeasurementTooLarge, UnknownLed
from app.algorithms.venue import MapLed, VenueSnapshot
from app.errors import InvalidInput, NotFound, PayloadTooLarge
from app.persistence.models import Led, Venue
from app.services.leds import get_led_map


def map_led_from_row(led: Led) -> MapLed:
    """The pipeline's view of one stored LED."""
    return MapLed(
        id=led.id, beacon_scheme=led.beacon_scheme, beacon_value=led.beacon_value, x_m=led.x_m, y_m=led.y_m,
        z_m=led.z_m, diameter_m=led.diameter_m, facing=(led.facing_x, led.facing_y, led.facing_z),
        tx_power_w=led.tx_power_w, lambertian_order=led.lambertian_order,
        half_power_angle_deg=led.half_power_angle_deg, calibrated_gain=led.calibrated_gain,
        calibrated_order=led.calibrated_order, cdma_code_index=led.cdma_code_index,
        model_error_rel=led.model_error_rel,
    )  # fmt: skip


def snapshot_from_rows(venue: Venue, leds: Sequence[Led]) -> VenueSnapshot:
    """A frozen snapshot of a stored venue and its LEDs (in the order given)."""
    return VenueSnapshot(
        id=venue.id, map_version=venue.map_version, size_x_m=venue.size_x_m, size_y_m=venue.size_y_m,
        size_z_m=venue.size_z_m, y_axis_azimuth_deg=venue.y_axis_azimuth_deg,
        leds=tuple(map_led_from_row(led) for led in leds), map_sigma_m=venue.map_sigma_m,
        lamp_size_sigma_rel=venue.lamp_size_sigma_rel, lamp_size_bias=venue.lamp_size_bias,
        pd_model_error_rel=venue.pd_model_error_rel,
    )  # fmt: skip


def load_venue_snapshot(session: Session, venue_id: int) -> VenueSnapshot:
    """Read a venue and its LED map (NotFound when the venue does not exist) into a snapshot."""
    venue, leds = get_led_map(session, venue_id)
    return snapshot_from_rows(venue, leds)


class VenueSnapshotCache:
    """Frozen venue snapshots per venue, keyed by the venue's ``(map_version, updated_at)`` (thread-safe).

    A snapshot checked against the database less than ``check_interval_s`` ago is used without asking
    again; :meth:`evict` drops one at once (the API does on every map write in this worker, and, through
    the broker's control channel, in every other). So a fix sees a map write made through any worker at
    once with a shared broker, and within ``check_interval_s`` in any case. ``check_interval_s`` = 0 asks
    the database on every load. Holds at most ``max_venues`` venues (least recently used dropped first).
    """

    def __init__(
        self,
        check_interval_s: float = 0.0,
        *,
        max_venues: int = 256,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.check_interval_s = float(check_interval_s)
        self.max_venues = max_venues
        self._clock = clock
        self._entries: OrderedDict[int, _CachedSnapshot] = OrderedDict()
        self._lock = threading.Lock()

    def load(self, session: Session, venue_id: int) -> VenueSnapshot:
        """The venue's snapshot as stored now (NotFound when the venue does not exist)."""
        return self.load_with_stamp(session, venue_id)[0]

    def load_with_stamp(self, session: Session, venue_id: int) -> tuple[VenueSnapshot, tuple[int, datetime]]:
        """The snapshot and the ``(map_version, updated_at)`` it was read at."""
        now = self._clock()
        with self._lock:
            entry = self._entries.get(venue_id)
            if entry is not None and now - entry.checked_at < self.check_interval_s:
                self._entries.move_to_end(venue_id)
                return entry.snapshot, entry.stamp
        stamp = session.execute(
            select(Venue.map_version, Venue.updated_at).where(Venue.id == venue_id)
        ).one_or_none()
        if stamp is not None and entry is not None and entry.stamp == tuple(stamp):
            with self._lock:
                self._entries[venue_id] = _CachedSnapshot(entry.stamp, entry.snapshot, now)
                self._entries.move_to_end(venue_id)
            return entry.snapshot, entry.stamp
        venue, leds = get_led_map(session, venue_id)  # NotFound for a venue that does not exist
        snapshot = snapshot_from_rows(venue, leds)
        read_at = (venue.map_version, venue.updated_at)  # the version the full read saw (maybe newer)
        with self._lock:
            self._entries[venue_id] = _CachedSnapshot(read_at, snapshot, now)
            self._entries.move_to_end(venue_id)
            while len(self._entries) > self.max_venues:
                self._entries.popitem(last=False)
        return snapshot, read_at

    def evict(self, venue_id: int) -> None:
        """Forget a venue (its map or record changed): the next load reads it again."""
        with self._lock:
            self._entries.pop(venue_id, None)


@dataclass(frozen=True)
class _CachedSnapshot:
    stamp: tuple[int, datetime]
    snapshot: VenueSnapshot
    #: monotonic time of the last check against the database
    checked_at: float


def load_snapshot(session: Session, venue_id: int, cache: VenueSnapshotCache | None) -> VenueSnapshot:
    """The venue's snapshot, from ``cache`` when it is current (or read afresh without a cache)."""
    return cache.load(session, venue_id) if cache is not None else load_venue_snapshot(session, venue_id)


@contextmanager
def read_transaction(session: Session) -> Iterator[Session]:
    """Scope the reads of a fix: the transaction ends (and the connection goes back) when the block ends."""
    try:
        yield session
    finally:
        session.close()


@contextmanager
def as_domain_errors() -> Iterator[None]:
    """Run a pipeline; its refusals become the domain errors the API maps (404 for an unknown LED, 413 over a size limit, else 422)."""
    try:
        yield
    except UnknownLed as error:
        raise NotFound(str(error)) from error
    except MeasurementTooLarge as error:
        raise PayloadTooLarge(str(error)) from error
    except MeasurementRejected as error:
        raise InvalidInput(str(error)) from error
