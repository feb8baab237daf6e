"""Luxapose's tone decoder as a baseline: the FFT peak of a lamp's row profile, snapped to the codebook.

Luxapose (Kuo et al., MobiCom 2014) identifies each lamp by the frequency of its square-wave drive: the
rolling shutter turns it into stripes whose period is ``1 / (f · t_row)`` rows (docs/physics.md §1.1), so
the row signal, sampled at ``Fs = 1 / t_row``, has its fundamental at ``f``. Their processing
(``processing/processors/opencv_fft.py`` of lab11/vlc-localization, docs/physics.md [LuxCode]) takes one
image line through the lamp, an ``NFFT = 1024``-point FFT of it, and the largest local maximum of the
magnitude spectrum as the lamp's frequency; the nearest transmitter frequency is then assigned.

Here, as the brief for this baseline asks:

1. the row profile is the mean over the lamp mask in each row (:func:`mask_mean_profile`, the whole lamp
   rather than Luxapose's single line) with its mean removed — nothing else: no window, no envelope
   normalisation (Luxapose subtracts nothing; it skips the DC bin by taking local maxima only, and the
   search band below does the same here);
2. ``X_m = Σ_k x_k e^{−2πi m k / N}`` with ``N = max(1024, 2^⌈log₂ n⌉)`` (zero padding, as Luxapose's
   1024 points), frequencies ``f_m = m / (N · t_row)``; rows missing from the mask are zeros;
3. the peak is the largest local maximum of ``|X_m|`` inside the codebook band
   ``[½ f_min, min(1.5 f_max, Nyquist)]``, read at its bin (no interpolation, as Luxapose);
4. the nearest codebook tone is taken if it lies within ``tone_tolerance`` (relative) of the peak,
   otherwise the reading is an unknown tone (the same rule as :func:`decode_robust`).

What it does not do (and why the robust decoder exists): a lamp behind a diffuser multiplies the stripes
by a peaked envelope, whose spectrum is convolved with the stripes' — with few periods the peak is pulled
by several per cent; the square wave's shape, clipping and the tone curve are ignored. No frequency σ is
given: the peak's width (``1 / span``) is a resolution, not an error bar, and the envelope pull — a bias,
not noise — dominates the error for few periods, so a σ from the peak's SNR would be dishonest.
"""

from __future__ import annotations

import math
from collections.abc import Collection

import numpy as np
import scipy.fft

from app.algorithms.camera.results import BeaconReading, LedBlob
from app.algorithms.camera.stripes import mask_mean_profile

#: Luxapose's FFT length (opencv_fft.py: NFFT = 1024); longer profiles use the next power of two
LUXAPOSE_NFFT = 1024
#: fewest profile rows for a spectrum
MIN_ROWS = 8
#: a profile whose standard deviation is below this (grey levels) has no stripes (decode_robust's test)
MIN_STRIPE_STD_DN = 0.5


def decode_fft(
    blob: LedBlob,
    *,
    row_time_s: float,
    codebook: Collection[tuple[str, int]],
    exposure_s: float | None = None,
    tone_tolerance: float = 0.04,
) -> BeaconReading:
    """Read a tone beacon as Luxapose does: FFT peak of the row profile, nearest codebook tone.

    Parameters
    ----------
    blob : LedBlob
        The lamp (stripes horizontal).
    row_time_s : float
        Rolling-shutter row time (s).
    codebook : collection of (scheme, value)
        The venue's beacons; only ("tone", frequency in Hz) entries are read.
    exposure_s : float, optional
        Accepted for the decoders' common signature; the FFT peak does not use it.
    tone_tolerance : float
        Largest accepted relative distance between the peak and the nearest codebook tone, in (0, 0.5).

    Returns
    -------
    BeaconReading
        ``scheme`` "tone", ``value`` the codebook frequency (Hz) or None with ``reason``; ``frequency_hz``
        is the peak frequency whenever a spectrum was computed; ``frequency_sigma_hz`` is None (see the
        module docstring).

    Raises
    ------
    ValueError
        For a non-positive row time, a tolerance outside (0, 0.5) or a malformed codebook.
    """
    if not (isinstance(row_time_s, (int, float)) and math.isfinite(row_time_s) and row_time_s > 0):
        raise ValueError(f"row_time_s must be a positive finite number, got {row_time_s!r}")
    if not 0.0 < tone_tolerance < 0.5:
        raise ValueError(f"tone_tolerance must be in (0, 0.5), got {tone_tolerance}")
    del exposure_s  # not used by Luxapose's method
    try:
        entries = [(str(s), int(v)) for s, v in codebook]
    except (TypeError, ValueError):
        raise ValueError("codebook must be a collection of (scheme, value) pairs") from None
    if not entries:
        raise ValueError("codebook must not be empty")
    tones = sorted({v for s, v in entries if s == "tone"})
    if not tones:
        return BeaconReading(entries[0][0], None, 0.0, "the fft decoder reads only tone beacons")
    if tones[0] <= 0:
        raise ValueError(f"codebook tone frequencies must be positive, got {tones[0]}")
    profile, rows = mask_mean_profile(blob)
    if profile.size < MIN_ROWS:
        return BeaconReading("tone", None, 0.0, f"too few rows in the blob ({profile.size})")
    if float(profile.std()) < MIN_STRIPE_STD_DN:
        return BeaconReading("tone", None, 0.0, "no stripes: the lamp is evenly lit")
    rel = rows - rows[0]
    span = int(rel[-1]) + 1
    nfft = max(LUXAPOSE_NFFT, 1 << math.ceil(math.log2(span)))
    x = np.zeros(nfft)
    # step 1: the mean-removed profile, rows missing from the mask left at zero
    x[rel] = profile - profile.mean()
    # step 2: |X_m| at f_m = m / (N · t_row)
    mag = np.abs(scipy.fft.rfft(x))
    df = 1.0 / (nfft * float(row_time_s))
    # step 3: the band [½ f_min, min(1.5 f_max, Nyquist)] and its largest local maximum, read at the bin
    m_lo = max(1, math.ceil(0.5 * tones[0] / df))
    m_hi = min(mag.size - 2, math.floor(min(1.5 * tones[-1], 0.5 / float(row_time_s)) / df))
    if m_hi <= m_lo:
        return BeaconReading("tone", None, 0.0, "codebook tones are above the row-rate Nyquist limit")
    inner = mag[m_lo : m_hi + 1]
    is_max = (inner >= mag[m_lo - 1 : m_hi]) & (inner > mag[m_lo + 1 : m_hi + 2])
    if not is_max.any():
        return BeaconReading("tone", None, 0.0, "no spectral peak inside the codebook band")
    peaks = np.flatnonzero(is_max) + m_lo
    m_peak = int(peaks[np.argmax(mag[peaks])])
    f_peak = m_peak * df
    # step 4: the nearest codebook tone within the relative tolerance
    nearest = min(tones, key=lambda t: abs(t - f_peak))
    if abs(nearest - f_peak) > tone_tolerance * nearest:
        return BeaconReading(
            "tone",
            None,
            0.0,
            f"stripe frequency {f_peak:.0f} Hz matches no codebook tone within {tone_tolerance:.0%}",
            f_peak,
        )
    # confidence: 1 at the tone, 0 at the tolerance edge (the method has no goodness-of-fit measure)
    conf = 1.0 - abs(nearest - f_peak) / (tone_tolerance * nearest)
    return BeaconReading("tone", int(nearest), float(conf), None, f_peak)
