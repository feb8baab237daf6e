"""The exact drive signal of a beacon: a periodic, piecewise-constant 0/1 optical level.

A :class:`BeaconWaveform` is what a transmitter controller plays (one period of slots, repeated
forever, each slot lasting ``slot_time_s``) and what the frame simulator integrates: a
rolling-shutter row sees the waveform's time-average over its exposure window
(docs/physics.md §1.1, ``I_k ∝ ∫ s(t) dt`` over ``[t_k, t_k + T_exp]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.beacons import manchester, tone

FloatArray = NDArray[np.float64]

#: schemes :func:`waveform_for_beacon` understands (same names as app.services.beacons)
SCHEMES = ("manchester", "manchester_ext", "tone")
#: the values (inclusive) a beacon of each scheme carries: an id, or the tone frequency in Hz
VALUE_RANGES: dict[str, tuple[int, int]] = {
    "manchester": manchester.MANCHESTER_ID_RANGE,
    "manchester_ext": manchester.MANCHESTER_EXT_ID_RANGE,
    "tone": tone.TONE_FREQUENCY_RANGE_HZ,
}


@dataclass(frozen=True, eq=False)
class BeaconWaveform:
    """One period of a 0/1 drive signal.

    Attributes
    ----------
    slots : ndarray of shape (n,), int8 0/1
        Optical level of each slot, in playing order; read-only.
    slot_time_s : float
        Duration of one slot (s).
    """

    slots: NDArray[np.int8]
    slot_time_s: float

    def __post_init__(self) -> None:
        arr = np.asarray(self.slots)
        if arr.ndim != 1 or arr.shape[0] < 1:
            raise ValueError(f"slots must be a non-empty 1-D array, got shape {arr.shape}")
        if not np.all((arr == 0) | (arr == 1)):
            raise ValueError("slots must contain only 0 and 1")
        try:
            slot_time = float(self.slot_time_s)
        except (TypeError, ValueError):
            raise ValueError(f"slot_time_s must be a number, got {self.slot_time_s!r}") from None
        if not math.isfinite(slot_time) or slot_time <= 0:
            raise ValueError(f"slot_time_s must be positive and finite, got {self.slot_time_s!r}")
        frozen = arr.astype(np.int8).copy()
        frozen.setflags(write=False)
        object.__setattr__(self, "slots", frozen)
        object.__setattr__(self, "slot_time_s", slot_time)
        # cumulative on-time at each slot boundary, shape (n + 1,), seconds
        cum = np.concatenate([[0.0], np.cumsum(frozen, dtype=float)]) * slot_time
        cum.setflags(write=False)
        object.__setattr__(self, "_cum_on_s", cum)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BeaconWaveform):
            return NotImplemented
        return self.slot_time_s == other.slot_time_s and np.array_equal(self.slots, other.slots)

    def __hash__(self) -> int:
        return hash((self.slots.tobytes(), self.slot_time_s))

    @property
    def n_slots(self) -> int:
        """Slots per period."""
        return int(self.slots.shape[0])

    @property
    def period_s(self) -> float:
        """Duration of one period (s): n_slots · slot_time_s."""
        return self.n_slots * self.slot_time_s

    @property
    def longest_off_s(self) -> float:
        """Longest time the LED stays off in one cycle of the repeating pattern (s); 0 if never off."""
        off = np.asarray(self.slots) == 0
        if not off.any():
            return 0.0
        if off.all():
            return self.period_s
        # rotate so the pattern starts at an on-slot: an off-run then never wraps around the end
        start = int(np.argmax(~off))
        rotated = np.roll(off, -start).astype(np.int8)
        edges = np.diff(np.concatenate(([0], rotated, [0])))
        runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        return float(runs.max()) * self.slot_time_s

    @property
    def duty(self) -> float:
        """Fraction of the period the LED is on."""
        return float(self.slots.mean())

    def _on_time_in_period(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
        """Split times into (whole periods q, on-time since the start of period q, slot index)."""
        period = self.period_s
        q = np.floor(t_s / period)
        r = t_s - q * period
        # floating round-off can put r at exactly `period` (or a hair below 0); fold it back
        r = np.clip(r, 0.0, np.nextafter(period, 0.0))
        k = np.minimum((r / self.slot_time_s).astype(np.intp), self.n_slots - 1)
        # on-time from the period start to r: whole slots before k, then the part of slot k
        partial = self._cum_on_s[k] + self.slots[k] * (r - k * self.slot_time_s)  # type: ignore[attr-defined]
        return q, partial, k

    def level_at(self, t_s: ArrayLike) -> NDArray[np.int8]:
        """Instantaneous level (0/1) at times ``t_s`` (any shape, s); slots are right-continuous."""
        t = np.asarray(t_s, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError("t_s must be finite")
        _, _, k = self._on_time_in_period(t)
        return self.slots[k]

    def mean_level(self, t_start_s: ArrayLike, t_end_s: ArrayLike) -> FloatArray:
        """Exact time-average of the level over each interval ``[t_start_s, t_end_s]``.

        Uses the closed-form cumulative integral of the periodic piecewise-constant signal
        ``F(t) = q·S + F_period(r)`` with ``t = q·P + r`` and ``S`` the on-time per period
        (docs/physics.md §1.1: a row integrates ``s(t)`` over its exposure window). Intervals may
        start at any time (negative too) and span any number of periods. A zero-length interval
        returns the instantaneous level at its start.

        Parameters
        ----------
        t_start_s, t_end_s : arrays broadcastable to a common shape (s)

        Returns
        -------
        ndarray of the broadcast shape, values in [0, 1]

        Raises
        ------
        ValueError
            If a time is not finite or an interval ends before it starts.
        """
        t0 = np.asarray(t_start_s, dtype=float)
        t1 = np.asarray(t_end_s, dtype=float)
        try:
            t0, t1 = np.broadcast_arrays(t0, t1)
        except ValueError:
            raise ValueError(f"t_start_s {t0.shape} and t_end_s {t1.shape} do not broadcast") from None
        if not (np.all(np.isfinite(t0)) and np.all(np.isfinite(t1))):
            raise ValueError("t_start_s and t_end_s must be finite")
        if np.any(t1 < t0):
            raise ValueError("t_end_s must not be earlier than t_start_s")
        on_per_period_s = float(self._cum_on_s[-1])  # type: ignore[attr-defined]
        q0, p0, k0 = self._on_time_in_period(t0)
        q1, p1, _ = self._on_time_in_period(t1)
        # ∫_{t0}^{t1} s dt = (q1 − q0)·S + F_period(r1) − F_period(r0)
        on_s = (q1 - q0) * on_per_period_s + (p1 - p0)
        span_s = t1 - t0
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(span_s > 0, on_s / np.where(span_s > 0, span_s, 1.0), self.slots[k0])
        return np.clip(mean, 0.0, 1.0)


def paper_a_waveform(beacon_id: int, slot_time_s: float = manchester.DEFAULT_SLOT_TIME_S) -> BeaconWaveform:
    """Paper A's 22-slot beacon for ``beacon_id`` (0–255), 80 µs slots by default (Table 2)."""
    return BeaconWaveform(manchester.paper_a_slots(beacon_id), slot_time_s)


def extended_waveform(
    beacon_id: int,
    *,
    id_bits: int = manchester.DEFAULT_ID_BITS,
    slot_time_s: float = manchester.DEFAULT_SLOT_TIME_S,
) -> BeaconWaveform:
    """Our extended Manchester + CRC-4 beacon (see :mod:`app.algorithms.beacons.manchester`)."""
    return BeaconWaveform(manchester.extended_slots(beacon_id, id_bits=id_bits), slot_time_s)


def tone_waveform(frequency_hz: float, duty: float = tone.DEFAULT_DUTY) -> BeaconWaveform:
    """Square wave of exactly ``frequency_hz`` with the given duty (50 %: slots [1, 0], T = 1/(2f))."""
    slots = tone.tone_slots(duty)
    return BeaconWaveform(slots, tone.tone_slot_time_s(frequency_hz, slots.shape[0]))


def waveform_for_beacon(scheme: str, value: int, **kw: object) -> BeaconWaveform:
    """The waveform of a beacon given as (scheme, value), the service's representation.

    Parameters
    ----------
    scheme : {"manchester", "manchester_ext", "tone"}
    value : int
        The id (Manchester schemes) or the frequency in Hz (tone).
    **kw
        Passed on: ``slot_time_s`` (manchester, manchester_ext), ``id_bits`` (manchester_ext),
        ``duty`` (tone).

    Raises
    ------
    ValueError
        For an unknown scheme or an out-of-range value.
    """
    if scheme == "manchester":
        return paper_a_waveform(value, **kw)  # type: ignore[arg-type]
    if scheme == "manchester_ext":
        return extended_waveform(value, **kw)  # type: ignore[arg-type]
    if scheme == "tone":
        low_hz, high_hz = VALUE_RANGES["tone"]
        if not low_hz <= value <= high_hz:
            raise ValueError(f"a tone beacon's frequency must be {low_hz}–{high_hz} Hz, got {value}")
        return tone_waveform(value, **kw)  # type: ignore[arg-type]
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
