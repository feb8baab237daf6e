"""Our default beacon decoder: matched filtering of the whole blob against the venue's codebook.

Model (physics-reference §1.1): row k of the lamp integrates the drive waveform s(t) over its
exposure window, I_k = a · (1/T_exp) ∫_{t_k}^{t_k + T_exp} s(t) dt + b with t_k = φ + k · t_row, where
the phase φ (the controller is not synchronised), the gain a and the offset b (ambient) are unknown.
Optical blur does not smear the stripes (every pixel of a row integrates during the same window), so
the expected row profile of a codebook entry is fully determined by its slot pattern, the slot time,
the row time and the exposure.

Decoding (Manchester schemes):

1. profile = mean grey over the (horizontally eroded) lamp mask in each row — the whole blob, not one
   line; the outermost ``trim_rows`` rows, darkened by the blurred rim, are dropped;
2. for every codebook entry, the expected profile (the slot pattern box-filtered by the exposure and
   sampled at the row times, :meth:`BeaconWaveform.mean_level`) is correlated with the observed one over
   all phases φ (Pearson correlation, which absorbs a and b); one period's phases on a grid of
   ``min(slot, row)/4``;
3. the best three entries are refined: a finer phase grid around their peak and, when ``exposure_s``
   is not given, a search over the exposure (0.25–3 slots) — this is how blur (a longer effective
   integration) and unknown exposure are absorbed;
4. the best entry must reach ``min_score`` and beat the runner-up by ``min_margin``, otherwise the
   reading is rejected (value None, reason) — the partial periods of a small blob that fit several
   entries equally well are rejected here;
5. unknown-id check: starting from the best entry's data bits, single bit flips are applied greedily
   while they raise the correlation; if the pattern that fits the stripes best is *not* the entry's
   (by more than ``min_margin``), the lamp is sending something else — an id outside the venue, or a
   mis-read (for ``manchester_ext`` the CRC-4 tells which) — and the reading is rejected.

Tone scheme: the stripe period in rows is 1 / (f · t_row) (physics-reference §1.1), so the frequency
is the peak of the profile's periodogram (Hann window, fine frequency grid, parabolic refinement),
converted to Hz with ``row_time_s``. The nearest codebook tone within ``tone_tolerance`` (relative) is
taken; none within it → rejected as an unknown tone; two within it → ambiguous.

Confidence ∈ [0, 1]: score · min(1, margin / (2 · min_margin)) for the Manchester schemes (the
correlation times how clearly it wins); for tones the correlation times 1 − |Δf| / tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.algorithms.beacons import manchester, tone
from app.algorithms.beacons.waveform import BeaconWaveform
from app.algorithms.camera.results import BeaconReading, LedBlob
from app.algorithms.camera.stripes import mask_mean_profile

FloatArray = NDArray[np.float64]

SCHEMES = ("manchester", "manchester_ext", "tone")
#: exposure search grid (in slots) when exposure_s is not given
EXPOSURE_GRID_SLOTS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0)
#: fewest usable rows for any decision
MIN_ROWS = 8


@dataclass(frozen=True)
class _Match:
    scheme: str
    value: int
    score: float
    phase_s: float
    exposure_s: float
    slots: NDArray[np.int8]
    slot_time_s: float


def _pearson_rows(templates: FloatArray, profile_c: FloatArray, profile_norm: float) -> FloatArray:
    """Pearson correlation of each template row (m, n) with a centred profile (n,), shape (m,)."""
    tc = templates - templates.mean(axis=1, keepdims=True)
    norms = np.linalg.norm(tc, axis=1)
    # Pearson r = Σ (x − x̄)(y − ȳ) / (‖x − x̄‖ ‖y − ȳ‖); a flat template correlates with nothing
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (tc @ profile_c) / (norms * profile_norm)
    return np.where(norms > 1e-9, r, -1.0)


def _templates(wave: BeaconWaveform, phases_s: FloatArray, rows: FloatArray, row_time_s: float,
               exposure_s: float) -> FloatArray:
    """Expected row levels, shape (n_phase, n_rows): physics-reference §1.1 box filter at t_k."""
    # t_k = φ + k · t_row; level_k = mean of s(t) over [t_k, t_k + T_exp]
    t0 = phases_s[:, None] + rows[None, :] * row_time_s
    return wave.mean_level(t0, t0 + exposure_s)


def _best_phase(wave: BeaconWaveform, phases_s: FloatArray, rows: FloatArray, row_time_s: float,
                exposure_s: float, pc: FloatArray, pn: float) -> tuple[float, float]:
    r = _pearson_rows(_templates(wave, phases_s, rows, row_time_s, exposure_s), pc, pn)
    k = int(np.argmax(r))
    return float(r[k]), float(phases_s[k])


def _refine(wave: BeaconWaveform, phase_s: float, step_s: float, rows: FloatArray, row_time_s: float,
            exposures_s: tuple[float, ...], pc: FloatArray, pn: float) -> tuple[float, float, float]:
    """Finer phase grid (± 1 coarse step, step/8) over the exposure candidates: (score, phase, exposure)."""
    fine = phase_s + np.linspace(-step_s, step_s, 17)
    best = (-2.0, phase_s, exposures_s[0])
    for e in exposures_s:
        score, ph = _best_phase(wave, fine, rows, row_time_s, e, pc, pn)
        if score > best[0]:
            best = (score, ph, e)
    return best


def _payload_bits(scheme: str, value: int, id_bits: int) -> NDArray[np.int8]:
    if scheme == "manchester":
        return manchester.int_to_bits(value, manchester.PAPER_A_DATA_BITS)
    return manchester.extended_payload_bits(value, id_bits=id_bits)


def _slots_from_bits(scheme: str, bits: NDArray[np.int8]) -> NDArray[np.int8]:
    header = np.ones(manchester.HEADER_SLOTS, dtype=np.int8)
    tail = np.zeros(1, dtype=np.int8)
    if scheme == "manchester":
        return np.concatenate([header, manchester.manchester_encode(bits), tail])
    return np.concatenate([header, np.zeros(1, np.int8), manchester.manchester_encode(bits), tail])


def _slots_for(scheme: str, value: int, id_bits: int) -> NDArray[np.int8]:
    return _slots_from_bits(scheme, _payload_bits(scheme, value, id_bits))


def _check_inputs(row_time_s: float, slot_time_s: float, exposure_s: float | None,
                  codebook: Collection[tuple[str, int]], id_bits: int) -> list[tuple[str, int]]:
    for name, val in (("row_time_s", row_time_s), ("slot_time_s", slot_time_s)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive finite number, got {val!r}")
    if exposure_s is not None and not (math.isfinite(exposure_s) and exposure_s >= 0):
        raise ValueError(f"exposure_s must be ≥ 0 or None, got {exposure_s!r}")
    entries: list[tuple[str, int]] = []
    try:
        items = list(codebook)
    except TypeError:
        raise ValueError("codebook must be a collection of (scheme, value) pairs") from None
    if not items:
        raise ValueError("codebook must not be empty")
    for item in items:
        try:
            scheme, value = item
        except (TypeError, ValueError):
            raise ValueError(f"codebook entries must be (scheme, value) pairs, got {item!r}") from None
        if scheme not in SCHEMES:
            raise ValueError(f"codebook scheme must be one of {SCHEMES}, got {scheme!r}")
        value = int(value)
        if scheme == "manchester" and not 0 <= value <= 255:
            raise ValueError(f"codebook manchester id must be within 0–255, got {value}")
        if scheme == "manchester_ext" and not 0 <= value <= manchester.extended_max_id(id_bits):
            raise ValueError(f"codebook manchester_ext id must be within 0–{manchester.extended_max_id(id_bits)}")
        if scheme == "tone" and value <= 0:
            raise ValueError(f"codebook tone frequency must be positive, got {value}")
        entries.append((scheme, value))
    return sorted(set(entries))


def decode_robust(
    blob: LedBlob,
    *,
    row_time_s: float,
    codebook: Collection[tuple[str, int]],
    slot_time_s: float = manchester.DEFAULT_SLOT_TIME_S,
    exposure_s: float | None = None,
    id_bits: int = manchester.DEFAULT_ID_BITS,
    min_score: float = 0.8,
    min_margin: float = 0.05,
    tone_tolerance: float = 0.04,
    trim_rows: int = 2,
) -> BeaconReading:
    """Decode a lamp's beacon by correlating its whole row profile with the venue's codebook.

    Parameters
    ----------
    blob : LedBlob
        The lamp (stripes horizontal).
    row_time_s : float
        Rolling-shutter row time (s), from the camera profile.
    codebook : collection of (scheme, value)
        The beacons that exist in the venue: ("manchester", id 0–255), ("manchester_ext", id) or
        ("tone", frequency in Hz). Nothing outside it is ever returned.
    slot_time_s : float
        Manchester slot time (s); Paper A: 80 µs.
    exposure_s : float, optional
        Exposure time (s) if known; None searches 0.25–3 slots.
    id_bits : int
        Id length of the ``manchester_ext`` format.
    min_score : float
        Smallest accepted Pearson correlation of the best entry.
    min_margin : float
        Smallest accepted lead of the best entry's correlation over the runner-up.
    tone_tolerance : float
        Largest accepted relative distance between the measured and the codebook frequency.
    trim_rows : int
        Rows dropped at the top and bottom of the profile (the blurred rim), ≥ 0.

    Returns
    -------
    BeaconReading
        Scheme and value of the codebook entry, or value None with ``reason``.

    Raises
    ------
    ValueError
        For a malformed blob, codebook or parameter (named in the message).
    """
    entries = _check_inputs(row_time_s, slot_time_s, exposure_s, codebook, id_bits)
    if not 0.0 < tone_tolerance < 0.5:
        raise ValueError(f"tone_tolerance must be in (0, 0.5), got {tone_tolerance}")
    if trim_rows < 0:
        raise ValueError(f"trim_rows must be ≥ 0, got {trim_rows}")
    profile, rows_i = mask_mean_profile(blob)
    default_scheme = entries[0][0]
    if profile.size > 2 * trim_rows + MIN_ROWS:
        profile = profile[trim_rows : profile.size - trim_rows]
        rows_i = rows_i[trim_rows : rows_i.size - trim_rows]
    if profile.size < MIN_ROWS:
        return BeaconReading(default_scheme, None, 0.0, f"too few rows in the blob ({profile.size})")
    rows = rows_i.astype(np.float64) - float(rows_i[0])
    pc = profile - profile.mean()
    pn = float(np.linalg.norm(pc))
    if pn < 1e-9 * max(1.0, float(np.abs(profile).max())) or float(profile.std()) < 0.5:
        return BeaconReading(default_scheme, None, 0.0, "no stripes: the blob is evenly lit")

    readings: list[BeaconReading] = []
    man = [(s, v) for s, v in entries if s != "tone"]
    tones = [v for s, v in entries if s == "tone"]
    if man:
        readings.append(_decode_manchester(man, rows, pc, pn, row_time_s, slot_time_s, exposure_s, id_bits,
                                           min_score, min_margin))
    if tones:
        readings.append(_decode_tone(tones, rows, profile, pc, pn, row_time_s, exposure_s, tone_tolerance,
                                     min_score))
    decoded = [r for r in readings if r.value is not None]
    if decoded:
        return max(decoded, key=lambda r: r.confidence)
    return max(readings, key=lambda r: r.confidence)


def _decode_manchester(entries: list[tuple[str, int]], rows: FloatArray, pc: FloatArray, pn: float,
                       row_time_s: float, slot_time_s: float, exposure_s: float | None, id_bits: int,
                       min_score: float, min_margin: float) -> BeaconReading:
    e0 = exposure_s if exposure_s is not None else 1.25 * slot_time_s
    exposures = (exposure_s,) if exposure_s is not None else tuple(k * slot_time_s for k in EXPOSURE_GRID_SLOTS)
    step_s = min(slot_time_s, row_time_s) / 4.0
    def rank(e_s: float) -> list[_Match]:
        out = []
        for scheme, value in entries:
            slots = _slots_for(scheme, value, id_bits)
            wave = BeaconWaveform(slots, slot_time_s)
            phases = np.arange(0.0, wave.period_s, step_s)
            score, ph = _best_phase(wave, phases, rows, row_time_s, e_s, pc, pn)
            out.append(_Match(scheme, value, score, ph, e_s, slots, slot_time_s))
        return sorted(out, key=lambda m: -m.score)

    coarse = rank(e0)
    if exposure_s is None and len(coarse) > 1:
        # unknown exposure: estimate it on the leading entry, then rank every entry again with it
        lead = coarse[0]
        _, _, e_est = _refine(BeaconWaveform(lead.slots, slot_time_s), lead.phase_s, step_s, rows, row_time_s,
                              exposures, pc, pn)
        if e_est != e0:
            coarse = rank(e_est)
    refined: list[_Match] = []
    for m in coarse[:3]:
        wave = BeaconWaveform(m.slots, slot_time_s)
        score, ph, e = _refine(wave, m.phase_s, step_s, rows, row_time_s, exposures, pc, pn)
        refined.append(_Match(m.scheme, m.value, score, ph, e, m.slots, slot_time_s))
    refined.sort(key=lambda m: -m.score)
    best = refined[0]
    runner_up = refined[1].score if len(refined) > 1 else -1.0
    margin = best.score - max(runner_up, 0.0) if len(refined) > 1 else best.score
    if best.score < min_score:
        return BeaconReading(best.scheme, None, max(0.0, best.score) * 0.5,
                             f"no codebook entry fits the stripes (best correlation {best.score:.2f})")
    if len(refined) > 1 and best.score - runner_up < min_margin:
        return BeaconReading(best.scheme, None, max(0.0, best.score) * 0.5,
                             f"ambiguous: {best.scheme} {best.value} and {refined[1].value} fit equally "
                             f"({best.score:.3f} vs {runner_up:.3f})")
    # step 5: does another bit pattern fit the stripes clearly better than the best entry?
    bits, free_score = _bit_flip_ascent(best, rows, row_time_s, pc, pn, id_bits, step_s)
    if free_score > best.score + min_margin:
        found = {tuple(_payload_bits(sc, v, id_bits)): (sc, v) for sc, v in entries if sc == best.scheme}
        if tuple(bits) in found:
            # the better-fitting pattern is itself a venue beacon that the ranking had missed
            value = found[tuple(bits)][1]
            conf = float(np.clip(free_score, 0.0, 1.0) * min(1.0, (free_score - best.score) / (2.0 * min_margin)))
            return BeaconReading(best.scheme, value, conf)
        if best.scheme == "manchester":
            other = manchester.bits_to_int(bits)
            return BeaconReading(best.scheme, None, 0.0,
                                 f"the lamp sends id {other}, which is not in the venue's codebook")
        other_ext = manchester.decode_extended_bits(bits, id_bits=id_bits)
        if other_ext is None:
            return BeaconReading(best.scheme, None, 0.0, "mis-decoded: the best-fitting bits fail the CRC-4")
        return BeaconReading(best.scheme, None, 0.0,
                             f"the lamp sends id {other_ext}, which is not in the venue's codebook")
    # confidence: correlation × how clearly it wins (saturating at twice the required margin)
    conf = float(np.clip(best.score, 0.0, 1.0) * min(1.0, margin / (2.0 * min_margin)))
    return BeaconReading(best.scheme, best.value, conf)


def _bit_flip_ascent(best: _Match, rows: FloatArray, row_time_s: float, pc: FloatArray, pn: float,
                     id_bits: int, step_s: float) -> tuple[NDArray[np.int8], float]:
    """Greedy single-bit flips of the payload while the correlation rises: (bits, score)."""
    bits = _payload_bits(best.scheme, best.value, id_bits).copy()
    score = best.score
    fine = best.phase_s + np.linspace(-step_s, step_s, 5)
    for _ in range(bits.size):
        trial_scores = np.empty(bits.size)
        for i in range(bits.size):
            trial = bits.copy()
            trial[i] ^= 1
            wave = BeaconWaveform(_slots_from_bits(best.scheme, trial), best.slot_time_s)
            trial_scores[i], _ = _best_phase(wave, fine, rows, row_time_s, best.exposure_s, pc, pn)
        i = int(np.argmax(trial_scores))
        if trial_scores[i] <= score + 1e-6:
            break
        bits[i] ^= 1
        score = float(trial_scores[i])
    return bits, score


def _decode_tone(freqs: list[int], rows: FloatArray, profile: FloatArray, pc: FloatArray, pn: float,
                 row_time_s: float, exposure_s: float | None, tolerance: float,
                 min_score: float) -> BeaconReading:
    span_s = (rows[-1] - rows[0] + 1.0) * row_time_s
    f_lo = 0.5 * min(freqs)
    # the row sampling resolves at most half the row rate (Nyquist)
    f_hi = min(1.5 * max(freqs), 0.5 / row_time_s)
    if f_lo >= f_hi:
        return BeaconReading("tone", None, 0.0, "codebook tones are above the row-rate Nyquist limit")
    # periodogram on a fine grid: P(f) = |Σ w_k (y_k − ȳ) e^{−2πi f t_k}|², t_k = k · t_row
    t = rows * row_time_s
    w = np.hanning(rows.size + 2)[1:-1]
    y = pc * w
    df = 1.0 / (8.0 * span_s)
    grid = np.arange(f_lo, f_hi + df, df)
    spec = np.abs(np.exp(-2j * np.pi * grid[:, None] * t[None, :]) @ y) ** 2
    k = int(np.argmax(spec))
    f_est = float(grid[k])
    if 0 < k < grid.size - 1:
        a, b, c = spec[k - 1], spec[k], spec[k + 1]
        denom = a - 2 * b + c
        if denom < 0:
            # parabolic peak interpolation: offset = (a − c) / (2 (a − 2b + c)) bins
            f_est += 0.5 * (a - c) / denom * df
    if span_s * f_est < 1.5:
        return BeaconReading("tone", None, 0.0,
                             f"fewer than 1.5 stripe periods in the blob ({span_s * f_est:.1f})")
    order = sorted(freqs, key=lambda f: abs(f - f_est))
    nearest = order[0]
    tol_hz = tolerance * nearest
    if abs(nearest - f_est) > tol_hz:
        return BeaconReading("tone", None, 0.0,
                             f"stripe frequency {f_est:.0f} Hz matches no codebook tone within {tolerance:.0%}")
    if len(order) > 1 and abs(order[1] - f_est) <= tolerance * order[1]:
        return BeaconReading("tone", None, 0.0,
                             f"stripe frequency {f_est:.0f} Hz is within tolerance of {nearest} and {order[1]} Hz")
    # correlation with the expected square-wave profile at that tone, over all phases
    wave = BeaconWaveform(tone.tone_slots(), tone.tone_slot_time_s(nearest, 2))
    e = exposure_s if exposure_s is not None else 0.0
    phases = np.linspace(0.0, wave.period_s, 32, endpoint=False)
    score, _ = _best_phase(wave, phases, rows, row_time_s, e, pc, pn)
    if exposure_s is None:
        # unknown exposure: the best of a few box widths (fractions of the tone period)
        for frac in (0.1, 0.25, 0.4):
            s2, _ = _best_phase(wave, phases, rows, row_time_s, frac * wave.period_s, pc, pn)
            score = max(score, s2)
    if score < min_score:
        return BeaconReading("tone", None, max(0.0, score) * 0.5,
                             f"stripes at {f_est:.0f} Hz are not a clean square wave (correlation {score:.2f})")
    conf = float(np.clip(score, 0.0, 1.0) * (1.0 - abs(nearest - f_est) / tol_hz))
    return BeaconReading("tone", int(nearest), conf)
