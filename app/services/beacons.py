"""Beacon schemes an LED can carry and the value range of each.

* ``manchester``: Paper A's 8-bit Manchester id (0–255).
* ``manchester_ext``: our extended Manchester id with a checksum (0–65535).
* ``tone``: a square wave at its own frequency; the value is the frequency in Hz.
"""

from __future__ import annotations

from typing import Literal

BeaconScheme = Literal["manchester", "manchester_ext", "tone"]

BEACON_VALUE_RANGE: dict[str, tuple[int, int]] = {
    "manchester": (0, 255),
    "manchester_ext": (0, 65535),
    "tone": (100, 50_000),
}


def check_beacon_value(scheme: str, value: int) -> None:
    """Raise ``ValueError`` when ``value`` is outside the range of ``scheme``."""
    try:
        low, high = BEACON_VALUE_RANGE[scheme]
    except KeyError:
        raise ValueError(f"unknown beacon scheme {scheme!r}; known: {sorted(BEACON_VALUE_RANGE)}") from None
    if not low <= value <= high:
        unit = " Hz" if scheme == "tone" else ""
        raise ValueError(f"a {scheme} beacon value must be within {low}–{high}{unit}, got {value}")
