"""Our default beacon decoder: matched filtering of the whole blob against the venue's codebook.

Model (docs/physics.md §1.1): row k of the lamp integrates the drive waveform s(t) over its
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
3. the best three entries are refined: a finer phase grid around their peak, a search over a clipped
   response min(k·g, 1) with the gains k of :data:`SATURATION_GAINS` (a lamp brighter than the sensor's
   full scale clips its on-level, so an exposure longer than a slot washes a short dark gap out of the
   clipped rows entirely while a linear template still expects it; docs/physics.md §1.1 saturation) and,
   when ``exposure_s`` is not given, a search over the exposure (0.25–3 slots) — this is how blur (a
   longer effective integration) and unknown exposure are absorbed;
4. the best entry must reach ``min_score`` and beat the runner-up by ``min_margin``, otherwise the
   reading is rejected (value None, reason) — the partial periods of a small blob that fit several
   entries equally well are rejected here;
5. unknown-id check: starting from the best entry's data bits, single bit flips are applied greedily
   while they raise the correlation; if the pattern that fits the stripes best is *not* the entry's
   (by more than ``min_margin``), the lamp is sending something else — an id outside the venue, or a
   mis-read (for ``manchester_ext`` the CRC-4 tells which) — and the reading is rejected.

Tone scheme: :func:`app.algorithms.camera.decode_tone.decode_tone` — a parametric fit of the box-filtered
square wave under a smooth per-row response (envelope, saturation and tone curve; docs/physics.md §1.1,
§1.3) over the lamp's untrimmed profile (optical blur darkens the rim but does not smear the stripes),
with the period count taken over the mask's full row extent. It reports the measured ``frequency_hz`` and
its ``frequency_sigma_hz`` and takes the nearest codebook tone within ``tone_tolerance`` only when the
frequency is ≥ 3σ (Student-t) on that tone's side of the midpoint to its neighbour; otherwise it rejects.

Confidence ∈ [0, 1]: score · min(1, margin / (2 · min_margin)) for the Manchester schemes (the
correlation times how clearly it wins); for tones decode_tone's score (√ adjusted R² of the stripe model
over a smooth envelope) times 1 − |Δf| / tolerance.

Implementation (speed; the decisions are those of the direct computation):

* the coarse search of step 2 is a cross-correlation. With the phase grid φ_j = j·δ and a row time
  t_row = M·δ (M = 4 when t_row ≤ slot; otherwise the grid is refined to the next divisor of t_row),
  the template of phase j at row r is G[j + M·r] with G[i] = g(i·δ), g(t) = (1/T_exp) ∫_t^{t+T_exp} s.
  So Σ_r G[j + M·r] x_r for all j at once is one FFT cross-correlation with x placed every M samples,
  and the per-phase template sum and energy (for the Pearson normalisation) are running sums of G and
  G² with stride M (contiguous rows) or the same correlation against the row indicator (rows with
  gaps). The spectra and running sums of every codebook entry depend only on (codebook, slot time,
  row time, exposure, FFT length) and are cached across calls (:func:`_coarse_bank`) — the venue's
  codebook is the same for every frame;
* the refinement evaluates the box filter for all its phases and exposures at once: g is piecewise
  linear in t, with kinks at the slot edges a·τ and at a·τ − T_exp (mod P), so linear interpolation
  between those knots (:func:`_box_knots`, cached) is exact; the closed form of
  :meth:`BeaconWaveform.mean_level`, vectorised over patterns (:func:`_mean_levels`), gives the knots,
  the zero-exposure case and the tone templates;
* bit-flip check: flipping bit i swaps its Manchester pair, which changes every window mean by
  ±(Λ_i(r1) − Λ_i(r0)) / T_exp with Λ_i a tent over the pair's two slots — all flips scored at once;
* a template whose variance is below 1e-12 per row (numerically flat; the sums above carry round-off
  of ~1e-14 per row) correlates with nothing (−1).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np
import scipy.fft
import scipy.ndimage
from numpy.typing import NDArray

from app.algorithms.beacons import manchester
from app.algorithms.camera.decode_tone import decode_tone
from app.algorithms.camera.results import BeaconReading, LedBlob
from app.algorithms.camera.stripes import mask_mean_profile

FloatArray = NDArray[np.float64]

SCHEMES = ("manchester", "manchester_ext", "tone")
#: exposure search grid (in slots) when exposure_s is not given
EXPOSURE_GRID_SLOTS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0)
#: gains k of the clipped response min(k·g, 1) tried in the refinement (1 = linear, unclipped). On the
#: realistic benchmark set (8-bit frames, peak 200–900 DN, exposure 30–250 µs) they raised Manchester ids
#: at ≤ 2 m with exposure ≤ 110 µs from 93 % to 100 % (a flat, clipped lamp whose single dark slots a
#: linear template mis-weights); a gamma on top of the clip changed nothing measurable and is not searched
SATURATION_GAINS = (1.0, 1.5, 2.2, 3.5, 6.0)
#: rows whose smoothed upper envelope reaches this fraction of the profile's maximum are the clipped zone
#: of a saturated peaked lamp (:func:`_clipped_envelope_responses`)
CLIPPED_ZONE_LEVEL = 0.97
#: smallest correlation the clipped-envelope look accepts: its per-row gains fit partial periods more
#: freely than one template, so it demands more. On 380 realistic lamps at ≤ 2 m (seeds 11, 12) a floor of
#: 0.80 read one wrong id, 0.85 none (and 9 fewer right ones), 0.90 none (24 fewer)
CLIPPED_LOOK_MIN_SCORE = 0.85
#: fewest usable rows for any decision
MIN_ROWS = 8
#: a template whose variance Σ (T − T̄)² is below this times the row count n is flat (levels are in
#: [0, 1]; the round-off of the FFT and running sums is ~1e-14 · n): it correlates with nothing
_FLAT_VAR_PER_ROW = 1e-12
#: largest coarse template a Manchester decode may build (samples of G: phases + M · rows). A row time
#: far below the slot time (1e-300 s) or far above it would otherwise ask for terabytes; real sensors
#: (0.1–1000 µs rows, lamps ≤ 20 000 rows) stay below it, and a 1080p frame at 15 µs needs ~10⁴
MAX_COARSE_SAMPLES = 2**19
#: coarse template banks kept (one per codebook group × exposure × FFT length; ~0.6 MB for 9 entries
#: at the largest FFT length of a 1080p blob)
_BANK_CACHE_SIZE = 32


@dataclass(frozen=True)
class _Match:
    scheme: str
    value: int
    score: float
    phase_s: float
    exposure_s: float
    slots: NDArray[np.int8]
    slot_time_s: float
    #: per-row gain A of the clipped response min(A·g, 1) that fitted best, shape (n,); None: linear
    response: FloatArray | None = None


def _pearson_rows(templates: FloatArray, profile_c: FloatArray, profile_norm: float) -> FloatArray:
    """Pearson correlation of each template (..., n) with a centred profile (n,), shape (...).

    r = Σ (T − T̄)·x / (‖T − T̄‖ ‖x‖) with x the centred profile, from the sums Σ T·x, Σ T and Σ T²:
    Σ (T − T̄)·x = Σ T·x − T̄·Σ x and ‖T − T̄‖² = Σ T² − (Σ T)² / n (levels are in [0, 1], so the
    round-off is ~1e-16 · n). A flat template (variance ≤ ``_FLAT_VAR_PER_ROW`` · n) correlates with
    nothing: −1.
    """
    n = templates.shape[-1]
    s1 = templates.sum(axis=-1)
    var = np.einsum("...i,...i->...", templates, templates) - s1 * s1 / n
    num = templates @ profile_c - s1 * (float(profile_c.sum()) / n)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = num / (np.sqrt(np.maximum(var, 0.0)) * profile_norm)
    return np.where(var > _FLAT_VAR_PER_ROW * n, r, -1.0)


def _mean_levels(
    slots: NDArray[np.int8], slot_time_s: float, t0_s: FloatArray, t1_s: FloatArray
) -> FloatArray:
    """Exact mean level of several slot patterns over the windows ``[t0_s, t1_s]``.

    The closed form of :meth:`BeaconWaveform.mean_level` (docs/physics.md §1.1) vectorised over
    patterns that share one slot count and slot time: a codebook group, or every bit-flip trial.

    Parameters
    ----------
    slots : ndarray of shape (m, L), 0/1
        One period of each pattern.
    slot_time_s : float
        Slot duration τ (s).
    t0_s, t1_s : ndarray of shape (m or 1, ...)
        Window starts and ends (s), broadcastable to each other; the leading axis is the pattern (length
        1: the same windows for every pattern); ``t1_s ≥ t0_s``.

    Returns
    -------
    ndarray of shape (m, ...), values in [0, 1]
    """
    s = np.asarray(slots, dtype=np.float64)
    m, n_slots = s.shape
    period = n_slots * slot_time_s
    t0, t1 = np.broadcast_arrays(np.asarray(t0_s, dtype=np.float64), np.asarray(t1_s, dtype=np.float64))
    # cumulative on-time at the slot boundaries, C_a = τ · Σ_{b<a} s_b, shape (m, L + 1)
    cum = np.concatenate([np.zeros((m, 1)), np.cumsum(s, axis=1)], axis=1) * slot_time_s
    pat = np.arange(m).reshape((m,) + (1,) * (t0.ndim - 1))
    top = np.nextafter(period, 0.0)

    def split(t: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
        # t = q·P + r, slot k = ⌊r / τ⌋; on-time since the period start F_P(r) = C_k + s_k · (r − k·τ)
        q = np.floor(t / period)
        r = np.clip(t - q * period, 0.0, top)
        k = np.minimum((r / slot_time_s).astype(np.intp), n_slots - 1)
        return q, cum[pat, k] + s[pat, k] * (r - k * slot_time_s), k

    q0, f0, k0 = split(t0)
    q1, f1, _ = split(t1)
    # ∫_{t0}^{t1} s dt = (q1 − q0)·S + F_P(r1) − F_P(r0), S = on-time per period
    on_s = (q1 - q0) * cum[:, -1].reshape(pat.shape) + (f1 - f0)
    span = t1 - t0
    with np.errstate(invalid="ignore", divide="ignore"):
        # a zero-length window sees the instantaneous level at its start
        mean = np.where(span > 0, on_s / np.where(span > 0, span, 1.0), s[pat, k0])
    return np.clip(mean, 0.0, 1.0)


@lru_cache(maxsize=1024)
def _box_knots(slots_key: bytes, slot_time_s: float, exposure_s: float) -> tuple[FloatArray, FloatArray]:
    """Knots (t, g(t)) over one period [0, P] of the box-filtered pattern g(t) = (1/E) ∫_t^{t+E} s.

    F(t) = ∫_0^t s is piecewise linear with kinks at the slot boundaries a·τ, so g(t) = (F(t + E) − F(t)) / E
    (E > 0) is piecewise linear with kinks at a·τ and at (a·τ − E) mod P: exact between its knots.
    """
    slots = np.frombuffer(slots_key, dtype=np.int8)
    period = slots.size * slot_time_s
    edges = np.arange(slots.size) * slot_time_s
    t = np.unique(np.concatenate([edges, np.mod(edges - exposure_s, period), [0.0, period]]))
    t = t[(t >= 0.0) & (t <= period)]
    g = _mean_levels(slots[None, :], slot_time_s, t[None, :], t[None, :] + exposure_s)[0]
    for arr in (t, g):
        arr.setflags(write=False)
    return t, g


def _box_levels(
    slots: NDArray[np.int8], slot_time_s: float, exposure_s: float, t0_s: FloatArray
) -> FloatArray:
    """Mean level of one pattern over [t0, t0 + E] (any shape): linear interpolation between exact knots."""
    if exposure_s <= 0.0:
        # instantaneous samples: the level is a step function, no knots to interpolate between
        t = np.asarray(t0_s, dtype=np.float64)
        return _mean_levels(np.asarray(slots)[None, :], slot_time_s, t[None], t[None])[0]
    knots_t, knots_g = _box_knots(np.asarray(slots, dtype=np.int8).tobytes(), slot_time_s, exposure_s)
    period = knots_t[-1]
    t = np.asarray(t0_s, dtype=np.float64)
    # g is periodic: evaluate at r = t − ⌊t / P⌋·P (interp clamps a round-off r ∉ [0, P] to g(0) = g(P))
    return np.interp(t - np.floor(t / period) * period, knots_t, knots_g)


def _payload_bits(scheme: str, value: int, id_bits: int) -> NDArray[np.int8]:
    return _payload_bits_cached(scheme, int(value), int(id_bits))


@lru_cache(maxsize=4096)
def _payload_bits_cached(scheme: str, value: int, id_bits: int) -> NDArray[np.int8]:
    if scheme == "manchester":
        bits = manchester.int_to_bits(value, manchester.PAPER_A_DATA_BITS)
    else:
        bits = manchester.extended_payload_bits(value, id_bits=id_bits)
    bits = np.asarray(bits, dtype=np.int8)
    bits.setflags(write=False)
    return bits


def _payload_offset(scheme: str) -> int:
    """Index of the first Manchester slot: after the header (and the guard slot of ``manchester_ext``)."""
    return manchester.HEADER_SLOTS + (0 if scheme == "manchester" else 1)


def _slots_from_bits(scheme: str, bits: NDArray[np.int8]) -> NDArray[np.int8]:
    """Slot periods of payload bits, shape (..., L): header, [guard], Manchester(bits), tail."""
    bits = np.asarray(bits, dtype=np.int8)
    lead = bits.shape[:-1]
    off = _payload_offset(scheme)
    out = np.zeros(lead + (off + 2 * bits.shape[-1] + 1,), dtype=np.int8)
    out[..., : manchester.HEADER_SLOTS] = 1
    # Manchester (Paper A §6.1): bit b → slots (b, 1 − b); guard and tail slots stay 0
    out[..., off : off + 2 * bits.shape[-1] : 2] = bits
    out[..., off + 1 : off + 2 * bits.shape[-1] : 2] = 1 - bits
    return out


@lru_cache(maxsize=4096)
def _slots_for(scheme: str, value: int, id_bits: int) -> NDArray[np.int8]:
    slots = _slots_from_bits(scheme, _payload_bits(scheme, value, id_bits))
    slots.setflags(write=False)
    return slots


def _coarse_grid(slot_time_s: float, row_time_s: float) -> tuple[float, float, int]:
    """(step δ of step 2, coarse phase step δ_c, rows-to-steps ratio M = t_row / δ_c, an integer).

    δ = min(slot, row) / 4 as in the module docstring. When t_row ≤ slot, t_row = 4·δ exactly and
    δ_c = δ; otherwise δ_c = t_row / ⌈t_row / δ⌉ ≤ δ (a grid at least as fine on which the row times fall).
    """
    step_s = min(slot_time_s, row_time_s) / 4.0
    ratio = row_time_s / step_s
    m_steps = round(ratio)
    if abs(ratio - m_steps) > 1e-9 * ratio:
        m_steps = math.ceil(ratio)
    return step_s, row_time_s / m_steps, m_steps


@dataclass(frozen=True)
class _Bank:
    """Coarse templates of one codebook group (one slot count) at one exposure, G[i] = g(i·δ_c), i < nfft."""

    phases_s: FloatArray  #: (N,) coarse phases j·δ_c over one period
    spec_g: NDArray[np.complex128]  #: (m, nfft//2 + 1) rfft of G − mean(G)
    spec_g2: NDArray[np.complex128]  #: (m, nfft//2 + 1) rfft of (G − mean(G))²
    cum_g: FloatArray  #: (m, M + nfft) stride-M running sums of G − mean(G), M leading zeros
    cum_g2: FloatArray  #: (m, M + nfft) the same for (G − mean(G))²
    slots: NDArray[np.int8]  #: (m, L)


def _stride_cumsum(g: FloatArray, m_steps: int) -> FloatArray:
    """C[i + M] = Σ_{l ≥ 0} g[i − l·M] (sum over the samples ≡ i mod M up to i), C[0:M] = 0."""
    m, n = g.shape
    k = -(-n // m_steps)
    padded = np.zeros((m, k * m_steps))
    padded[:, :n] = g
    cum = np.cumsum(padded.reshape(m, k, m_steps), axis=1).reshape(m, -1)[:, :n]
    return np.concatenate([np.zeros((m, m_steps)), cum], axis=1)


@lru_cache(maxsize=_BANK_CACHE_SIZE)
def _coarse_bank(
    group: tuple[tuple[str, int], ...],
    id_bits: int,
    slot_time_s: float,
    row_time_s: float,
    exposure_s: float,
    nfft: int,
) -> _Bank:
    """Cached coarse templates G[i] = g(i·δ_c), i < nfft, of every entry of ``group`` (same scheme)."""
    slots = np.stack([_slots_for(sc, v, id_bits) for sc, v in group])
    _, step_c, m_steps = _coarse_grid(slot_time_s, row_time_s)
    period = slots.shape[1] * slot_time_s
    phases = np.arange(0.0, period, step_c)
    t0 = cast(FloatArray, (np.arange(nfft) * step_c)[None, :])  # int array × float: float64
    g = _mean_levels(slots, slot_time_s, t0, t0 + exposure_s)
    # Pearson is offset-invariant: centring G keeps the energy sums free of cancellation
    g -= g.mean(axis=1, keepdims=True)
    bank = _Bank(
        phases,
        scipy.fft.rfft(g, axis=1),
        scipy.fft.rfft(g * g, axis=1),
        _stride_cumsum(g, m_steps),
        _stride_cumsum(g * g, m_steps),
        slots,
    )
    for arr in (bank.phases_s, bank.spec_g, bank.spec_g2, bank.cum_g, bank.cum_g2, bank.slots):
        arr.setflags(write=False)
    return bank


def _fft_size(n: int) -> int:
    """Smallest of 2^k, 1.25·2^k, 1.5·2^k (k ≥ 4) that is ≥ n: fast lengths, few distinct cached banks."""
    base = 1 << max(4, math.ceil(math.log2(max(n, 1))) - 1)
    for size in (base, base * 5 // 4, base * 3 // 2, 2 * base):
        if size >= n:
            return size
    return 2 * base


def _coarse_scores(
    group: tuple[tuple[str, int], ...],
    id_bits: int,
    slot_time_s: float,
    row_time_s: float,
    exposure_s: float,
    row_idx: NDArray[np.intp],
    pc: FloatArray,
    pn: float,
) -> tuple[FloatArray, FloatArray, NDArray[np.int8]]:
    """Pearson correlation of each entry of ``group`` at every coarse phase: (scores (m, N), phases, slots).

    ``row_idx`` are the profile's rows relative to the first (0 … r_max, increasing).
    """
    _, step_c, m_steps = _coarse_grid(slot_time_s, row_time_s)
    n_slots = _slots_for(*group[0], id_bits).size
    n_phase = int(np.arange(0.0, n_slots * slot_time_s, step_c).size)
    # samples of G used: j + M·r for j < N and r ≤ r_max
    need = n_phase + m_steps * int(row_idx[-1])
    nfft = _fft_size(need)
    bank = _coarse_bank(group, id_bits, slot_time_s, row_time_s, exposure_s, nfft)
    m = len(group)
    n = pc.size
    contiguous = int(row_idx[-1]) == n - 1
    # the profile (and, for rows with gaps, the row indicator) placed every M samples
    x = np.zeros((1 if contiguous else 2, nfft))
    x[0, m_steps * row_idx] = pc
    if not contiguous:
        x[1, m_steps * row_idx] = 1.0
    spec_x = np.conj(scipy.fft.rfft(x, axis=1))
    # circular cross-correlation (G ⋆ x)[j] = Σ_i G[j + i] · x[i] = irfft(rfft(G) · conj(rfft(x)))[j]
    if contiguous:
        dot = scipy.fft.irfft(bank.spec_g * spec_x[0], nfft, axis=1)[:, :n_phase]
        # Σ_{r<n} G[j + M·r] = C[j + M·n] − C[j] (stride-M running sums, M leading zeros)
        lo, hi = slice(0, n_phase), slice(m_steps * n, m_steps * n + n_phase)
        s1 = bank.cum_g[:, hi] - bank.cum_g[:, lo]
        s2 = bank.cum_g2[:, hi] - bank.cum_g2[:, lo]
    else:
        prods = np.concatenate([bank.spec_g * spec_x[0], bank.spec_g * spec_x[1], bank.spec_g2 * spec_x[1]])
        corr = scipy.fft.irfft(prods, nfft, axis=1)[:, :n_phase]
        dot, s1, s2 = corr[:m], corr[m : 2 * m], corr[2 * m :]
    # Σ (T − T̄)·x = Σ T·x − T̄·Σ x;  Σ (T − T̄)² = Σ T² − (Σ T)² / n
    num = dot - s1 * (float(pc.sum()) / n)
    var = s2 - s1 * s1 / n
    with np.errstate(invalid="ignore", divide="ignore"):
        r = num / (np.sqrt(np.maximum(var, 0.0)) * pn)
    return np.where(var > _FLAT_VAR_PER_ROW * n, r, -1.0), bank.phases_s, bank.slots


@lru_cache(maxsize=64)
def _fine_offsets(half_width_s: float, n_fine: int) -> FloatArray:
    offsets = np.linspace(-half_width_s, half_width_s, n_fine)
    offsets.setflags(write=False)
    return offsets


def _fine_windows(
    phases_s: FloatArray, half_width_s: float, n_fine: int, rows: FloatArray, row_time_s: float
) -> tuple[FloatArray, FloatArray]:
    """Phase grids φ ± half width (n_fine points) and their row start times t_k = φ + k·t_row."""
    fine = np.asarray(phases_s, dtype=np.float64)[:, None] + _fine_offsets(half_width_s, n_fine)
    return fine, fine[..., None] + rows * row_time_s


def _refine(
    slots: NDArray[np.int8],
    slot_time_s: float,
    phases_s: FloatArray,
    step_s: float,
    rows: FloatArray,
    row_time_s: float,
    exposures_s: tuple[float, ...],
    pc: FloatArray,
    pn: float,
    responses: FloatArray,
) -> list[tuple[float, float, float, int]]:
    """Finer phase grid (± 1 coarse step, step/8) over the exposure candidates and the clipped responses:
    (score, phase, exposure, response index) each.

    ``slots`` (m, L) and ``phases_s`` (m,) are the candidates; ``responses`` (n_resp, n) the per-row gains
    A of the clipped response min(A·g, 1) to try. The first response, then the first exposure, then the
    first phase reaching the best score wins (as nested loops in that order would pick).
    """
    fine, t0 = _fine_windows(phases_s, step_s, 17, rows, row_time_s)  # (m, 17), (m, 17, n)
    e = np.asarray(exposures_s, dtype=np.float64)
    # every candidate × exposure × phase × row window [t_k, t_k + T_exp]
    levels = np.empty((len(slots), e.size) + t0.shape[1:])
    period = slots.shape[1] * slot_time_s
    for i, pattern in enumerate(slots):
        key = np.asarray(pattern, dtype=np.int8).tobytes()
        # r = t − ⌊t / P⌋·P once for all exposures; g is exact-linear between its knots
        r = t0[i] - np.floor(t0[i] / period) * period
        for j, e_s in enumerate(exposures_s):
            if e_s > 0.0:
                knots_t, knots_g = _box_knots(key, slot_time_s, e_s)
                levels[i, j] = np.interp(r, knots_t, knots_g)
            else:
                levels[i, j] = _box_levels(pattern, slot_time_s, e_s, t0[i])
    # clipped response min(A·g, 1) for every candidate response A (A ≡ 1 leaves g unchanged: g ∈ [0, 1])
    a = np.asarray(responses, dtype=np.float64)[:, None, None, None, :]  # (n_resp, 1, 1, 1, n)
    r = _pearson_rows(np.minimum(a * levels[None], 1.0), pc, pn)  # (n_resp, m, n_exp, 17)
    r = np.moveaxis(r, 0, 1).reshape(len(slots), -1)  # (m, n_resp · n_exp · 17)
    out = []
    per_response = e.size * fine.shape[1]
    for i, k in enumerate(np.argmax(r, axis=1)):
        ia, rest = divmod(int(k), per_response)
        ie, ip = divmod(rest, fine.shape[1])
        out.append((float(r[i, k]), float(fine[i, ip]), float(e[ie]), ia))
    return out


def _check_inputs(
    row_time_s: float,
    slot_time_s: float,
    exposure_s: float | None,
    codebook: Collection[tuple[str, int]],
    id_bits: int,
) -> list[tuple[str, int]]:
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
            raise ValueError(
                f"codebook manchester_ext id must be within 0–{manchester.extended_max_id(id_bits)}"
            )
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
        Smallest accepted Pearson correlation of the best entry (Manchester); for tones the smallest
        accepted decode_tone score.
    min_margin : float
        Smallest accepted lead of the best entry's correlation over the runner-up.
    tone_tolerance : float
        Largest accepted relative distance between the measured and the codebook frequency.
        Tone readings carry ``frequency_hz`` and ``frequency_sigma_hz`` whenever a fit was made.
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
    row_time_s = float(row_time_s)
    slot_time_s = float(slot_time_s)
    exposure_s = None if exposure_s is None else float(exposure_s)
    profile, rows_i = mask_mean_profile(blob)
    full_profile, full_rows = profile, rows_i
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
        readings.append(
            _decode_manchester_enveloped(
                man,
                rows,
                profile,
                pc,
                pn,
                row_time_s,
                slot_time_s,
                exposure_s,
                id_bits,
                min_score,
                min_margin,
            )
        )
    if tones:
        # tones: the untrimmed profile (optical blur darkens the rim but does not smear the stripes, and the
        # envelope model of decode_tone absorbs the darkening) over the lamp's full row extent
        lamp_rows = np.flatnonzero(np.asarray(blob.mask, dtype=bool).any(axis=1))
        readings.append(
            decode_tone(
                full_profile,
                full_rows,
                row_time_s=row_time_s,
                exposure_s=exposure_s,
                tones_hz=tones,
                tolerance=tone_tolerance,
                min_score=min_score,
                span_rows=float(lamp_rows[-1] - lamp_rows[0] + 1),
            )
        )
    decoded = [r for r in readings if r.value is not None]
    if decoded:
        return max(decoded, key=lambda r: r.confidence)
    return max(readings, key=lambda r: r.confidence)


#: the display gamma phones encode frames with (sRGB is a 2.4-power curve with a linear toe, ≈ 2.2 overall)
SRGB_GAMMA = 2.2


def _envelope_normalised(profile: FloatArray, window_rows: int) -> FloatArray:
    """The row profile with its brightness envelope divided out: (p − L) / (U − L), shape as ``profile``.

    Behind a diffuser a lamp's stripes fall from saturation at the centre to a few per cent at the rim
    (and a phone's tone curve bends them further), so the on-level of the stripes is not constant over the
    lamp, which a constant-amplitude template cannot fit. U and L are the running maximum and minimum
    over ``window_rows`` (long enough to hold an on- and an off-run of the beacon everywhere), smoothed by a
    running mean of the same length; the result spans ~[0, 1] wherever the stripes do.
    """
    upper = scipy.ndimage.maximum_filter1d(profile, window_rows, mode="nearest")
    lower = scipy.ndimage.minimum_filter1d(profile, window_rows, mode="nearest")
    upper = scipy.ndimage.uniform_filter1d(upper, window_rows, mode="nearest")
    lower = scipy.ndimage.uniform_filter1d(lower, window_rows, mode="nearest")
    span = np.maximum(upper - lower, 1e-6 * max(1.0, float(np.abs(profile).max())))
    return cast(FloatArray, (profile - lower) / span)


def _saturation_responses(n_rows: int) -> FloatArray:
    """Uniform clipped responses A ≡ k for every k of :data:`SATURATION_GAINS`, shape (n_gains, n_rows)."""
    return np.asarray(SATURATION_GAINS, dtype=np.float64)[:, None] * np.ones(n_rows)


def _clipped_envelope_responses(profile: FloatArray, window_rows: int) -> FloatArray:
    """Clipped responses of a peaked lamp whose centre saturates, shape (n_gains, n).

    A diffuser lamp brighter than full scale clips only its centre rows: there A·g ≥ 1 wherever the
    stripes are on and a dark gap shorter than the exposure vanishes, while its dim rims keep every
    stripe at the envelope's level. The upper envelope U (running maximum over ``window_rows``, smoothed
    by a running mean of the same length) measures the per-row gain outside the clipped zone,
    A = U / max(profile); inside it (U ≥ 97 % of the maximum) the gain is unknown and takes every k of
    :data:`SATURATION_GAINS`.
    """
    upper = scipy.ndimage.maximum_filter1d(profile, window_rows, mode="nearest")
    upper = scipy.ndimage.uniform_filter1d(upper, window_rows, mode="nearest")
    top = max(float(profile.max()), 1e-9)
    gain = np.clip(upper / top, 1e-3, 1.0)
    clipped = upper >= CLIPPED_ZONE_LEVEL * top
    return np.stack([np.where(clipped, k, gain) for k in SATURATION_GAINS])


def _decode_manchester_enveloped(
    entries: list[tuple[str, int]],
    rows: FloatArray,
    profile: FloatArray,
    pc: FloatArray,
    pn: float,
    row_time_s: float,
    slot_time_s: float,
    exposure_s: float | None,
    id_bits: int,
    min_score: float,
    min_margin: float,
) -> BeaconReading:
    """:func:`_decode_manchester` on the raw profile, then — only when that reads nothing — on its
    envelope-normalised version (as recorded and in linear light), then — only when those read nothing —
    on the raw profile against templates clipped by its own envelope (:func:`_clipped_envelope_responses`:
    a peaked lamp whose centre saturates); the most confident reading of the first look that reads one.
    On the realistic benchmark set the saturation gains and the third look together raised Manchester ids at
    ≤ 2 m from 67 % to 85 % of lamps (seed 11; 81 % on seed 12; exposures 30–250 µs, 0 wrong), all of the third
    look's gain on exposures longer than a slot.

    The envelope window is half the longest slot period of the codebook (Paper A's 22-slot period: 11
    slots, more than its 5-slot header plus the longest off-run), in rows. A lamp without an envelope (a
    flat lamp) decodes the same either way; a peaked lamp's stripes only fit after normalisation.
    """
    raw = _decode_manchester(entries, rows, pc, pn, row_time_s, slot_time_s, exposure_s, id_bits, min_score,
                             min_margin)  # fmt: skip
    if raw.value is not None:
        return raw  # a lamp without an envelope (a flat lamp) needs no second look
    longest_slots = max(_slots_for(sc, v, id_bits).size for sc, v in entries)
    window = max(5, math.ceil(0.5 * longest_slots * slot_time_s / row_time_s))
    if profile.size < 2 * window:
        return raw

    def look(
        centred_source: FloatArray, score: float, responses: FloatArray | None = None
    ) -> BeaconReading | None:
        centred = centred_source - centred_source.mean()
        norm = float(np.linalg.norm(centred))
        if norm <= 0:
            return None
        return _decode_manchester(entries, rows, centred, norm, row_time_s, slot_time_s, exposure_s, id_bits,
                                  score, min_margin, responses)  # fmt: skip

    # a phone's frames are gamma-encoded (sRGB ≈ γ 2.2, docs/physics.md §1.6): each look also in linear light
    sources = (profile, 255.0 * np.clip(profile / 255.0, 0.0, 1.0) ** SRGB_GAMMA)
    clipped_score = max(min_score, CLIPPED_LOOK_MIN_SCORE)
    looks: tuple[Callable[[FloatArray], BeaconReading | None], ...] = (
        # second look: the envelope divided out
        lambda src: look(_envelope_normalised(src, window), min_score),
        # third look, a saturated peaked lamp: the profile as it is, templates clipped by its own envelope
        lambda src: look(src, clipped_score, _clipped_envelope_responses(src, window)),
    )
    best = raw
    for next_look in looks:
        for source in sources:
            trial = next_look(source)
            if (
                trial is not None
                and trial.value is not None
                and (best.value is None or trial.confidence > best.confidence)
            ):
                best = trial
        if best.value is not None:
            return best
    return best


def _decode_manchester(
    entries: list[tuple[str, int]],
    rows: FloatArray,
    pc: FloatArray,
    pn: float,
    row_time_s: float,
    slot_time_s: float,
    exposure_s: float | None,
    id_bits: int,
    min_score: float,
    min_margin: float,
    responses: FloatArray | None = None,
) -> BeaconReading:
    """Steps 2–5 of the module docstring on one centred profile ``pc`` (norm ``pn``).

    ``responses`` (n_resp, n): the per-row gains A of the clipped responses min(A·g, 1) the refinement
    tries; default :func:`_saturation_responses` (uniform gains).
    """
    if responses is None:
        responses = _saturation_responses(rows.size)
    e0 = exposure_s if exposure_s is not None else 1.25 * slot_time_s
    exposures = (
        (exposure_s,) if exposure_s is not None else tuple(k * slot_time_s for k in EXPOSURE_GRID_SLOTS)
    )
    step_s = min(slot_time_s, row_time_s) / 4.0
    row_idx = rows.astype(np.intp)
    groups = [tuple(e for e in entries if e[0] == sc) for sc in SCHEMES]
    groups = [g for g in groups if g]
    too_big = _template_too_large(groups, id_bits, slot_time_s, row_time_s, int(row_idx[-1]))
    if too_big is not None:
        return BeaconReading(groups[0][0][0], None, 0.0, too_big)

    def rank(e_s: float) -> list[_Match]:
        out = []
        for group in groups:
            scores, phases, slots = _coarse_scores(
                group, id_bits, slot_time_s, row_time_s, e_s, row_idx, pc, pn
            )
            best = np.argmax(scores, axis=1)
            for i, (scheme, value) in enumerate(group):
                out.append(
                    _Match(
                        scheme,
                        value,
                        float(scores[i, best[i]]),
                        float(phases[best[i]]),
                        e_s,
                        slots[i],
                        slot_time_s,
                    )
                )
        # ties keep the codebook order (entries are sorted), as a stable sort of the entries would
        order = {e: i for i, e in enumerate(entries)}
        return sorted(out, key=lambda m: (-m.score, order[(m.scheme, m.value)]))

    def refine(cands: list[_Match], exps: tuple[float, ...]) -> list[_Match]:
        # candidates of one slot count are refined together; the output keeps the input order
        out: list[_Match | None] = [None] * len(cands)
        for n_slots in {m.slots.size for m in cands}:
            idx = [i for i, m in enumerate(cands) if m.slots.size == n_slots]
            res = _refine(
                np.stack([cands[i].slots for i in idx]),
                slot_time_s,
                np.array([cands[i].phase_s for i in idx]),
                step_s,
                rows,
                row_time_s,
                exps,
                pc,
                pn,
                responses,
            )
            for i, (sc, ph, e, ia) in zip(idx, res):
                out[i] = _Match(
                    cands[i].scheme, cands[i].value, sc, ph, e, cands[i].slots, slot_time_s, responses[ia]
                )
        return [m for m in out if m is not None]

    coarse = rank(e0)
    if exposure_s is None and len(coarse) > 1:
        # unknown exposure: estimate it on the leading entry, then rank every entry again with it
        e_est = refine(coarse[:1], exposures)[0].exposure_s
        if e_est != e0:
            coarse = rank(e_est)
    refined = refine(coarse[:3], exposures)
    refined.sort(key=lambda m: -m.score)
    best = refined[0]
    runner_up = refined[1].score if len(refined) > 1 else -1.0
    margin = best.score - max(runner_up, 0.0) if len(refined) > 1 else best.score
    if best.score < min_score:
        return BeaconReading(
            best.scheme,
            None,
            max(0.0, best.score) * 0.5,
            f"no codebook entry fits the stripes (best correlation {best.score:.2f})",
        )
    if len(refined) > 1 and best.score - runner_up < min_margin:
        return BeaconReading(
            best.scheme,
            None,
            max(0.0, best.score) * 0.5,
            f"ambiguous: {best.scheme} {best.value} and {refined[1].value} fit equally "
            f"({best.score:.3f} vs {runner_up:.3f})",
        )
    # step 5: does another bit pattern fit the stripes clearly better than the best entry?
    bits, free_score = _bit_flip_ascent(best, rows, row_time_s, pc, pn, id_bits, step_s)
    if free_score > best.score + min_margin:
        found = {tuple(_payload_bits(sc, v, id_bits)): (sc, v) for sc, v in entries if sc == best.scheme}
        if tuple(bits) in found:
            # the better-fitting pattern is itself a venue beacon that the ranking had missed
            value = found[tuple(bits)][1]
            conf = float(
                np.clip(free_score, 0.0, 1.0) * min(1.0, (free_score - best.score) / (2.0 * min_margin))
            )
            return BeaconReading(best.scheme, value, conf)
        if best.scheme == "manchester":
            other = manchester.bits_to_int(bits)
            return BeaconReading(
                best.scheme, None, 0.0, f"the lamp sends id {other}, which is not in the venue's codebook"
            )
        other_ext = manchester.decode_extended_bits(bits, id_bits=id_bits)
        if other_ext is None:
            return BeaconReading(best.scheme, None, 0.0, "mis-decoded: the best-fitting bits fail the CRC-4")
        return BeaconReading(
            best.scheme, None, 0.0, f"the lamp sends id {other_ext}, which is not in the venue's codebook"
        )
    # confidence: correlation × how clearly it wins (saturating at twice the required margin)
    conf = float(np.clip(best.score, 0.0, 1.0) * min(1.0, margin / (2.0 * min_margin)))
    return BeaconReading(best.scheme, best.value, conf)


def _template_too_large(
    groups: list[tuple[tuple[str, int], ...]], id_bits: int, slot_time_s: float, row_time_s: float, r_max: int
) -> str | None:
    """Why the coarse templates of :func:`_coarse_scores` would be too large to build, or None.

    The coarse grid needs period/δ_c phases plus M·r_max samples (:func:`_coarse_grid`); the count is
    estimated in floating point before anything is allocated and compared with
    :data:`MAX_COARSE_SAMPLES`.
    """
    _, step_c, m_steps = _coarse_grid(slot_time_s, row_time_s)
    for group in groups:
        period_s = _slots_for(*group[0], id_bits).size * slot_time_s
        samples = period_s / step_c + float(m_steps) * r_max
        if not samples <= MAX_COARSE_SAMPLES:
            return (
                f"row time {row_time_s * 1e6:.3g} µs against {slot_time_s * 1e6:.3g} µs slots needs a "
                f"{samples:.3g}-sample template for {r_max + 1} rows (limit {MAX_COARSE_SAMPLES}): no "
                "rolling-shutter sensor reads rows at this rate"
            )
    return None


def _bit_flip_ascent(
    best: _Match, rows: FloatArray, row_time_s: float, pc: FloatArray, pn: float, id_bits: int, step_s: float
) -> tuple[NDArray[np.int8], float]:
    """Greedy single-bit flips of the payload while the correlation rises: (bits, score).

    Each round scores every single flip at once (trials × 5 phases × rows). Flipping bit i swaps its
    Manchester pair, slots a = a_i and a + 1: Δs_a = d_i = 1 − 2·s_a, Δs_{a+1} = −d_i, so the trial's
    window means are the current ones plus d_i · (Λ_i(r1) − Λ_i(r0)) / E, where Λ_i(r) = F_a(r) − F_{a+1}(r)
    = max(0, τ − |r − (a + 1)·τ|) is the pair's cumulative on-time difference (a tent; the whole-period
    parts cancel) and r0, r1 are the window ends within the period.
    """
    bits = _payload_bits(best.scheme, best.value, id_bits).copy()
    score = best.score
    gain = np.ones(rows.size) if best.response is None else best.response  # (n,)
    _, t0 = _fine_windows(np.array([best.phase_s]), step_s, 5, rows, row_time_s)  # (1, 5, n)
    e_s = best.exposure_s
    tau = best.slot_time_s
    if e_s <= 0.0:
        return _bit_flip_ascent_instant(best.scheme, bits, score, tau, t0, pc, pn, gain)
    period = best.slots.size * tau
    t1 = t0[0] + e_s
    r0 = t0[0] - np.floor(t0[0] / period) * period
    r1 = t1 - np.floor(t1 / period) * period
    off = _payload_offset(best.scheme)
    centres = ((off + 1 + 2 * np.arange(bits.size)) * tau)[:, None, None]  # (B, 1, 1)
    # (Λ_i(r1) − Λ_i(r0)) / E for every pair, shape (B, 5, n)
    delta = (np.maximum(0.0, tau - np.abs(r1 - centres)) - np.maximum(0.0, tau - np.abs(r0 - centres))) / e_s
    current = _box_levels(_slots_from_bits(best.scheme, bits), tau, e_s, t0[0])  # (5, n)
    for _ in range(bits.size):
        # d_i = 1 − 2·s_{a_i} = 1 − 2·b_i (the pair's first slot is the bit)
        d = (1.0 - 2.0 * bits).astype(np.float64)[:, None, None]
        levels = np.clip(current + d * delta, 0.0, 1.0)
        # scored through the best entry's clipped response min(A·g, 1), as in the refinement
        trial_scores = _pearson_rows(np.minimum(gain * levels, 1.0), pc, pn).max(axis=1)
        i = int(np.argmax(trial_scores))
        if trial_scores[i] <= score + 1e-6:
            break
        bits[i] ^= 1
        current = levels[i]
        score = float(trial_scores[i])
    return bits, score


def _bit_flip_ascent_instant(
    scheme: str,
    bits: NDArray[np.int8],
    score: float,
    tau: float,
    t0: FloatArray,
    pc: FloatArray,
    pn: float,
    gain: FloatArray | float = 1.0,
) -> tuple[NDArray[np.int8], float]:
    """:func:`_bit_flip_ascent` for a zero exposure (instantaneous samples), trials evaluated directly."""
    flip = np.eye(bits.size, dtype=np.int8)
    for _ in range(bits.size):
        trials = _slots_from_bits(scheme, bits[None, :] ^ flip)  # row i: bit i flipped
        trial_scores = _pearson_rows(np.minimum(gain * _mean_levels(trials, tau, t0, t0), 1.0), pc, pn).max(
            axis=1
        )
        i = int(np.argmax(trial_scores))
        if trial_scores[i] <= score + 1e-6:
            break
        bits[i] ^= 1
        score = float(trial_scores[i])
    return bits, score
