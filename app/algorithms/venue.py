"""The frozen venue snapshot every pipeline takes: the LED map and the room, no ORM objects.

Services read a venue and its LEDs in one short transaction, turn the rows into a
:class:`VenueSnapshot`, end the transaction and hand the snapshot to a pipeline
(``app/algorithms/*/pipeline.py``). Benchmarks, tests and the streaming code build snapshots directly.

Frames and units: the venue frame of :mod:`app.algorithms.geometry` (right-handed, metres, z up, floor at
z = 0); ``y_axis_azimuth_deg`` is the compass heading of venue +y (clockwise from magnetic north).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class MapLed:
    """One LED of a venue's map, as every pipeline needs it.

    Positions are venue-frame metres; ``facing`` is the unit emission axis (default straight down). The
    camera fields are optional: an LED whose ``beacon_scheme`` and ``beacon_value`` are None sends no
    camera beacon (it serves photodiode fixes only, and no decoded lamp is ever matched to it); one whose
    ``diameter_m`` is None names a decoded lamp but is not solved from. The photodiode fields are optional
    too: physical constants (``tx_power_w`` with ``lambertian_order`` or ``half_power_angle_deg``) or a
    calibrated gain K (and order) from a survey, and ``model_error_rel``, the LED's model-error fraction ε
    (None: the venue's :attr:`VenueSnapshot.pd_model_error_rel`).
    """

    id: int
    beacon_scheme: str | None
    beacon_value: int | None
    x_m: float
    y_m: float
    z_m: float
    diameter_m: float | None
    facing: tuple[float, float, float] = (0.0, 0.0, -1.0)
    tx_power_w: float | None = None
    lambertian_order: float | None = None
    half_power_angle_deg: float | None = None
    calibrated_gain: float | None = None
    calibrated_order: float | None = None
    cdma_code_index: int | None = None
    #: 1-σ relative photodiode model error ε: σ² = σ_noise² + (ε·P)²; None: the venue's default
    model_error_rel: float | None = None

    @property
    def position_m(self) -> NDArray[np.float64]:
        """Venue-frame position, shape (3,), metres."""
        return np.array([self.x_m, self.y_m, self.z_m])

    @property
    def beacon(self) -> tuple[str, int] | None:
        """(scheme, value): the key a decoded beacon is matched on; None for an LED without a beacon."""
        if self.beacon_scheme is None or self.beacon_value is None:
            return None
        return (self.beacon_scheme, self.beacon_value)


@dataclass(frozen=True)
class VenueSnapshot:
    """A venue at one ``map_version``: its box, its compass convention and its LEDs (in id order)."""

    id: int
    map_version: int
    size_x_m: float
    size_y_m: float
    size_z_m: float
    y_axis_azimuth_deg: float = 0.0
    leds: tuple[MapLed, ...] = field(default=())
    #: 1-σ error of a surveyed LED position, metres
    map_sigma_m: float = 0.01
    #: relative 1-σ of a lamp's apparent size as a range cue
    lamp_size_sigma_rel: float = 0.1
    #: how much larger (fraction) the lamps image than their lampshade diameter
    lamp_size_bias: float = 0.0
    #: photodiode model-error fraction ε of the LEDs whose ``model_error_rel`` is None
    pd_model_error_rel: float = 0.1

    @property
    def size_m(self) -> tuple[float, float, float]:
        """The venue box (x, y, z extents), metres."""
        return (self.size_x_m, self.size_y_m, self.size_z_m)

    @cached_property
    def leds_by_id(self) -> Mapping[int, MapLed]:
        return {led.id: led for led in self.leds}

    @cached_property
    def leds_by_beacon(self) -> Mapping[tuple[str, int], MapLed]:
        """The LEDs that send a camera beacon, by (scheme, value); beacon-less LEDs are not in it."""
        return {beacon: led for led in self.leds if (beacon := led.beacon) is not None}

    def model_error_rel_of(self, led: MapLed) -> float:
        """The photodiode model-error fraction ε that applies to ``led``: its own, else the venue's."""
        return self.pd_model_error_rel if led.model_error_rel is None else led.model_error_rel
