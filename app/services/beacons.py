"""Beacon schemes an LED can carry and the value range of each.

* ``manchester``: Paper A's 8-bit Manchester id (0–255).
* ``manchester_ext``: our extended Manchester id with a checksum (0–65535).
* ``tone``: a square wave at its own frequency; the value is the frequency in Hz (100–50 000).

The beacon code defines what exists: the schemes and ranges come from
:data:`app.algorithms.beacons.waveform.SCHEMES` and :data:`~app.algorithms.beacons.waveform.VALUE_RANGES`
(which take them from ``manchester.py`` and ``tone.py``); nothing here repeats a number.
"""

from __future__ import annotations

from typing import Literal, get_args

from app.algorithms.beacons import waveform

#: the schemes as a type, for schemas (a Literal must be spelled out; the check below keeps it in step)
BeaconScheme = Literal["manchester", "manchester_ext", "tone"]
if get_args(BeaconScheme) != waveform.SCHEMES:  # pragma: no cover -- fails at import, not at run time
    raise RuntimeError(f"BeaconScheme {get_args(BeaconScheme)} must list waveform.SCHEMES {waveform.SCHEMES}")

#: inclusive (low, high) value range of each scheme
BEACON_VALUE_RANGE: dict[str, tuple[int, int]] = dict(waveform.VALUE_RANGES)
#: the smallest and largest value any scheme accepts (the schema's outer bounds)
BEACON_VALUE_MIN = min(low for low, _ in BEACON_VALUE_RANGE.values())
BEACON_VALUE_MAX = max(high for _, high in BEACON_VALUE_RANGE.values())


def check_beacon_value(scheme: str, value: int) -> None:
    """Raise ``ValueError`` when ``value`` is outside the range of ``scheme``."""
    try:
        low, high = BEACON_VALUE_RANGE[scheme]
    except KeyError:
        raise ValueError(f"unknown beacon scheme {scheme!r}; known: {sorted(BEACON_VALUE_RANGE)}") from None
    if not low <= value <= high:
        unit = " Hz" if scheme == "tone" else ""
        raise ValueError(f"a {scheme} beacon value must be within {low}–{high}{unit}, got {value}")
