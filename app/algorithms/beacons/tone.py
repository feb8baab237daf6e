"""Frequency-ID ("tone") beacons, Luxapose style.

Each LED plays a square wave at its own frequency (Kuo et al., MobiCom 2014; docs/physics.md
§1.4): typically 1–8 kHz, spaced ≥ 200 Hz apart (Rajagopal et al., IPSN 2014), 50 % duty by default.
A rolling-shutter camera turns it into horizontal stripes with a period of ``1 / (f · row_time_s)``
rows (docs/physics.md §1.1), attenuated by the exposure box filter: the fundamental's amplitude is
multiplied by ``|sinc(f · exposure_s)|`` (§1.3).

A tone is written as a short periodic slot pattern: ``k`` high slots then ``n − k`` low slots with
``k / n`` equal to the duty cycle, each slot lasting ``1 / (n · f)`` so the period is exactly ``1/f``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from numpy.typing import NDArray

#: default duty cycle (fraction of the period the LED is on)
DEFAULT_DUTY = 0.5
#: longest slot pattern used to represent a duty cycle (duty resolution 1 %)
MAX_TONE_SLOTS = 100
#: recommended tone band (docs/physics.md §7: 2–8 kHz; Luxapose warns above 7 kHz)
RECOMMENDED_MIN_HZ = 1_000.0
RECOMMENDED_MAX_HZ = 8_000.0
#: minimum channel spacing of Rajagopal et al. (docs/physics.md §1.4)
RECOMMENDED_SPACING_HZ = 200.0
#: frequencies (inclusive, integer Hz) a tone beacon may be given; the recommended band above decodes best
TONE_FREQUENCY_RANGE_HZ = (100, 50_000)


def _check_frequency(frequency_hz: float) -> float:
    try:
        f = float(frequency_hz)
    except (TypeError, ValueError):
        raise ValueError(f"frequency_hz must be a number, got {frequency_hz!r}") from None
    if not math.isfinite(f) or f <= 0:
        raise ValueError(f"frequency_hz must be a positive finite number, got {frequency_hz!r}")
    return f


def _check_duty(duty: float) -> float:
    try:
        d = float(duty)
    except (TypeError, ValueError):
        raise ValueError(f"duty must be a number, got {duty!r}") from None
    if not math.isfinite(d) or not 0.0 < d < 1.0:
        raise ValueError(f"duty must be strictly between 0 and 1, got {duty!r}")
    return d


def tone_slots(duty: float = DEFAULT_DUTY, *, max_slots: int = MAX_TONE_SLOTS) -> NDArray[np.int8]:
    """One period of a square wave as slots: ``k`` ones then ``n − k`` zeros, ``k/n ≈ duty``.

    ``k/n`` is the closest fraction to ``duty`` with ``n ≤ max_slots`` (exact for 0.5 → [1, 0]).

    Returns
    -------
    ndarray of shape (n,), int8 0/1, n ≥ 2

    Raises
    ------
    ValueError
        If ``duty`` is not strictly between 0 and 1 or ``max_slots`` < 2.
    """
    d = _check_duty(duty)
    if int(max_slots) < 2:
        raise ValueError(f"max_slots must be ≥ 2, got {max_slots}")
    frac = Fraction(d).limit_denominator(int(max_slots))
    k, n = frac.numerator, frac.denominator
    # the closest fraction may round to 0 or 1 for duties very near the ends; keep a real square wave
    if k == 0:
        k, n = 1, int(max_slots)
    elif k == n:
        k, n = int(max_slots) - 1, int(max_slots)
    return np.concatenate([np.ones(k, dtype=np.int8), np.zeros(n - k, dtype=np.int8)])


def tone_slot_time_s(frequency_hz: float, n_slots: int) -> float:
    """Slot time giving a period of exactly ``1 / frequency_hz`` over ``n_slots`` slots (s)."""
    f = _check_frequency(frequency_hz)
    if int(n_slots) < 1:
        raise ValueError(f"n_slots must be ≥ 1, got {n_slots}")
    # period 1/f split into n equal slots
    return 1.0 / (f * int(n_slots))


def stripe_period_rows(frequency_hz: float, row_time_s: float) -> float:
    """Stripe period of a tone in image rows: 1 / (f · t_row) (docs/physics.md §1.1)."""
    f = _check_frequency(frequency_hz)
    if not row_time_s > 0:
        raise ValueError(f"row_time_s must be positive, got {row_time_s!r}")
    return 1.0 / (f * float(row_time_s))


def exposure_attenuation(frequency_hz: float, exposure_s: float) -> float:
    """Amplitude factor of a tone's fundamental after the exposure box filter: |sinc(f·T_exp)|.

    docs/physics.md §1.3: ``|H(f)| = |sin(π f T)/(π f T)|``; first null at f = 1/T.
    """
    f = _check_frequency(frequency_hz)
    if not exposure_s > 0:
        raise ValueError(f"exposure_s must be positive, got {exposure_s!r}")
    # np.sinc(x) = sin(πx)/(πx)
    return float(abs(np.sinc(f * float(exposure_s))))


def tone_frequency_plan_hz(
    count: int,
    *,
    low_hz: float = 2_000.0,
    spacing_hz: float = 500.0,
    high_hz: float = RECOMMENDED_MAX_HZ,
) -> NDArray[np.float64]:
    """``count`` evenly spaced tone frequencies from ``low_hz`` in steps of ``spacing_hz`` (Hz).

    Raises
    ------
    ValueError
        If the plan would exceed ``high_hz`` or the spacing is below 200 Hz (docs/physics.md §1.4).
    """
    if int(count) < 1:
        raise ValueError(f"count must be ≥ 1, got {count}")
    if spacing_hz < RECOMMENDED_SPACING_HZ:
        raise ValueError(f"spacing_hz must be ≥ {RECOMMENDED_SPACING_HZ} Hz, got {spacing_hz}")
    low = _check_frequency(low_hz)
    freqs = low + spacing_hz * np.arange(int(count), dtype=float)
    if freqs[-1] > high_hz:
        raise ValueError(
            f"count={count} tones from {low_hz} Hz every {spacing_hz} Hz exceed high_hz={high_hz}"
        )
    return freqs
