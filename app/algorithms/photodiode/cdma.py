"""CDMA separation of the LEDs at one photodiode (docs/physics.md §2.3; Paper C §2.1, §3.1).

Codes
-----
* **Walsh–Hadamard** (synchronous LEDs): rows of the Sylvester Hadamard matrix of order N (a power of
  two), ±1. Row 0 (all ones) is never used; code index k plays row k + 1, so N chips carry up to N − 1
  LEDs. Rows 1… are balanced and mutually orthogonal, so ambient DC and the other LEDs cancel exactly
  when the LEDs are chip- and frame-synchronous.
* **Gold** (asynchronous LEDs): length N = 2ⁿ − 1 from a preferred pair of m-sequences u, v
  (n = 5: x⁵+x²+1 & x⁵+x⁴+x³+x²+1; n = 6: x⁶+x+1 & x⁶+x⁵+x²+x+1; n = 7: x⁷+x³+1 & x⁷+x³+x²+x+1).
  Code index 0 is u, 1 is v, 2 + k is u ⊕ Tᵏv (k = 0…N−1), N + 2 codes in all. Cross-correlations are
  three-valued {−1, −t, t − 2}, t = 1 + 2^⌊(n+2)/2⌋ (§2.3), so the residual multiple-access interference
  after a plain correlation is ≈ t/N of each other LED; the joint least-squares despreader below removes
  it for known phases.

Drive and reception
-------------------
An LED plays its code as on/off chips (bit 1 → "on" level, bit 0 → "off" level) at ``chip_rate_hz``,
repeating forever. The photodiode stream is ``r[n] = b + Σ_i a_i u_i[n] + noise`` with the unipolar chip
``u_i ∈ {0, 1}``, ``a_i = h_i (P_on − P_off)`` (the received on–off swing: the RSS the solvers take
when P_off = 0) and ``b`` the ambient plus all off-levels.

Despreading: jointly least-squares fit (b, a_1 … a_L) to the whole stream with the design matrix
[1, u_1, …, u_L] — for orthogonal balanced codes this equals correlating with the zero-mean bipolar
code, ``a_j = (2/N) Σ r w_j`` (§2.3), and in general it cancels DC and the other LEDs exactly. The noise
estimate is the LS covariance s² (AᵀA)⁻¹ with s² the residual variance per sample. For asynchronous
LEDs the code phase (in samples, one period = N·samples_per_chip) is found first by circular
correlation of the period-folded stream with each bipolar code, strongest LED first, cancelling each
found LED before searching the next (successive interference cancellation). Clock drift between LEDs
and receiver is not modelled: a phase is constant over the stream.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import hadamard

from app.algorithms.photodiode.results import DespreadResult

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: preferred pairs of m-sequence feedback polynomials, exponents of the non-leading terms (incl. 0)
GOLD_PREFERRED_PAIRS: dict[int, tuple[tuple[int, ...], tuple[int, ...]]] = {
    5: ((2, 0), (4, 3, 2, 0)),
    6: ((1, 0), (5, 2, 1, 0)),
    7: ((3, 0), (3, 2, 1, 0)),
}


def walsh_codes(length: int) -> NDArray[np.int8]:
    """All Walsh–Hadamard rows of order ``length`` (Sylvester order), ±1, shape (length, length)."""
    if not isinstance(length, (int, np.integer)) or length < 2 or (length & (length - 1)) != 0:
        raise ValueError("length must be a power of two ≥ 2")
    return hadamard(int(length)).astype(np.int8)


def walsh_rows(length: int, rows: ArrayLike) -> NDArray[np.int8]:
    """Rows of the Sylvester Hadamard matrix of order ``length`` without building it, ±1, shape (L, length).

    H[k, j] = (−1)^popcount(k AND j) is exactly :func:`walsh_codes` (scipy's Sylvester construction),
    in O(L·N) memory instead of N² — a 4096-chip request used to allocate 134 MB and take ~1.7 s.
    """
    if not isinstance(length, (int, np.integer)) or length < 2 or (length & (length - 1)) != 0:
        raise ValueError("length must be a power of two ≥ 2")
    k = np.asarray(rows, dtype=np.int64).reshape(-1, 1)
    if np.any(k < 0) or np.any(k >= length):
        raise ValueError(f"rows must lie in [0, {length - 1}]")
    parity = np.bitwise_count(np.bitwise_and(k, np.arange(length, dtype=np.int64))) & 1
    return (1 - 2 * parity).astype(np.int8)


def m_sequence(degree: int, taps: tuple[int, ...]) -> NDArray[np.uint8]:
    """One period (2ⁿ − 1 bits) of the m-sequence of x^n + Σ x^t (t in ``taps``), LFSR seeded with ones.

    Recurrence a[k+n] = Σ_t a[k+t] mod 2 over the polynomial's non-leading terms.
    """
    n = int(degree)
    if n < 2 or any(t < 0 or t >= n for t in taps):
        raise ValueError("taps must lie in [0, degree)")
    length = (1 << n) - 1
    a = np.zeros(length + n, dtype=np.uint8)
    a[:n] = 1
    for k in range(length):
        a[k + n] = np.bitwise_xor.reduce(a[[k + t for t in taps]])  # a[k+n] = Σ c_t a[k+t] (mod 2)
    return a[:length]


def gold_codes(degree: int) -> NDArray[np.int8]:
    """The N + 2 Gold codes of length N = 2ⁿ − 1 (module docstring for the index order), ±1, (N+2, N)."""
    if degree not in GOLD_PREFERRED_PAIRS:
        raise ValueError(f"degree must be one of {sorted(GOLD_PREFERRED_PAIRS)}")
    taps_u, taps_v = GOLD_PREFERRED_PAIRS[degree]
    u = m_sequence(degree, taps_u)
    v = m_sequence(degree, taps_v)
    n = u.shape[0]
    rows = [u, v] + [np.bitwise_xor(u, np.roll(v, -k)) for k in range(n)]  # Gold set: u ⊕ Tᵏ v
    bits = np.stack(rows)
    return (2 * bits.astype(np.int8) - 1).astype(np.int8)  # bit 1 → +1 (on), bit 0 → −1 (off)


def spreading_codes(scheme: str, length: int, code_indices: ArrayLike) -> NDArray[np.int8]:
    """Bipolar (±1) code per LED, shape (L, N), from the scheme, code length and each LED's code index.

    Parameters
    ----------
    scheme : {"walsh", "gold"}
    length : int
        Walsh: a power of two; Gold: 31, 63 or 127.
    code_indices : array of int, shape (L,)
        Walsh: 0 … N − 2 (plays row index + 1); Gold: 0 … N + 1. Must be distinct.
    """
    idx = np.asarray(code_indices, dtype=int).reshape(-1)
    if idx.size == 0:
        raise ValueError("code_indices must not be empty")
    if np.unique(idx).size != idx.size:
        raise ValueError("code_indices must be distinct")
    if scheme == "walsh":
        if not isinstance(length, (int, np.integer)) or length < 2 or (length & (length - 1)) != 0:
            raise ValueError("length must be a power of two ≥ 2")
        if np.any(idx < 0) or np.any(idx >= length - 1):
            raise ValueError(f"code_indices must lie in [0, {length - 2}] for {scheme}-{length}")
        return walsh_rows(length, idx + 1)  # row 0 (all ones) is never used: index k plays row k + 1
    if scheme == "gold":
        degree = round(math.log2(length + 1))
        if (1 << degree) - 1 != length:
            raise ValueError("length must be 2**n − 1 for Gold codes")
        table = gold_codes(degree)
    else:
        raise ValueError("scheme must be 'walsh' or 'gold'")
    if np.any(idx < 0) or np.any(idx >= table.shape[0]):
        raise ValueError(f"code_indices must lie in [0, {table.shape[0] - 1}] for {scheme}-{length}")
    return table[idx]


def chip_sequence(code: ArrayLike) -> NDArray[np.uint8]:
    """What a controller plays per chip: 1 = LED on, 0 = LED off, shape (N,)."""
    c = np.asarray(code).reshape(-1)
    if c.size == 0 or not np.all(np.isin(c, (-1, 1))):
        raise ValueError("code must be a non-empty ±1 sequence")
    return ((c + 1) // 2).astype(np.uint8)  # unipolar u = (1 + w)/2


#: why a stream whose least-squares sums overflow is not despread
_OVERFLOW_REASON = (
    "numerical failure: the least-squares sums over the samples overflow (sample values near the float "
    "limit); send the stream in a smaller unit"
)


def _samples_per_chip(sample_rate_hz: float, chip_rate_hz: float) -> int:
    if not (math.isfinite(chip_rate_hz) and chip_rate_hz > 0.0):
        raise ValueError("chip_rate_hz must be a finite number > 0")
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0.0):
        raise ValueError("sample_rate_hz must be a finite number > 0")
    ratio = sample_rate_hz / chip_rate_hz
    if not math.isfinite(ratio):
        raise ValueError("sample_rate_hz / chip_rate_hz overflows: the chip rate is far too low")
    spc = round(ratio)
    if spc < 1 or abs(ratio - spc) > 1e-9 * max(1.0, ratio):
        raise ValueError("sample_rate_hz must be an integer multiple (≥ 1) of chip_rate_hz")
    return spc


def unipolar_samples(
    code: ArrayLike, n_samples: int, samples_per_chip: int, phase_samples: int = 0
) -> FloatArray:
    """u[n] ∈ {0, 1} of a code repeated over ``n_samples``, delayed by ``phase_samples``, shape (n_samples,).

    Sample n plays chip ``((n − phase) mod (N·spc)) // spc``.
    """
    chips = chip_sequence(code).astype(float)
    period = chips.size * samples_per_chip
    n = np.arange(n_samples)
    return chips[((n - phase_samples) % period) // samples_per_chip]


def drive_waveform(
    code: ArrayLike,
    *,
    chip_rate_hz: float,
    sample_rate_hz: float,
    n_periods: int,
    on_level_w: float,
    off_level_w: float = 0.0,
    phase_samples: int = 0,
) -> FloatArray:
    """An LED's optical output sampled at ``sample_rate_hz`` over ``n_periods`` code periods (W).

    ``x[n] = P_off + (P_on − P_off) u[n]`` with the unipolar chip u (module docstring), shape
    (n_periods · N · sample_rate/chip_rate,).
    """
    spc = _samples_per_chip(sample_rate_hz, chip_rate_hz)
    if n_periods < 1:
        raise ValueError("n_periods must be ≥ 1")
    if not (math.isfinite(on_level_w) and math.isfinite(off_level_w) and 0.0 <= off_level_w < on_level_w):
        raise ValueError("on_level_w and off_level_w must be finite with 0 ≤ off_level_w < on_level_w")
    n_chips = np.asarray(code).reshape(-1).size
    u = unipolar_samples(code, n_periods * n_chips * spc, spc, phase_samples)
    return off_level_w + (on_level_w - off_level_w) * u  # x = P_off + (P_on − P_off) u


def _search_phases(folded: FloatArray, codes: NDArray[np.int8], spc: int) -> IntArray:
    """Code phase (samples) of every LED from one folded period, strongest first with cancellation."""
    period = folded.size
    n_leds = codes.shape[0]
    refs = np.stack([2.0 * unipolar_samples(c, period, spc, 0) - 1.0 for c in codes])  # bipolar, (L, P)
    refs_f = np.fft.rfft(refs, axis=1)
    phases = np.zeros(n_leds, dtype=np.int64)
    found: list[int] = []
    residual = folded - folded.mean()
    for _ in range(n_leds):
        # circular correlation c_i[s] = Σ_n y[n] w_i[n − s] via FFT
        corr = np.fft.irfft(np.fft.rfft(residual)[None, :] * np.conj(refs_f), n=period, axis=1)
        corr[found, :] = -np.inf
        best_led, best_shift = np.unravel_index(int(np.argmax(corr)), corr.shape)
        phases[best_led] = best_shift
        found.append(int(best_led))
        cols = [np.ones(period)] + [unipolar_samples(codes[j], period, spc, int(phases[j])) for j in found]
        design = np.stack(cols, axis=1)
        coef, *_ = np.linalg.lstsq(design, folded, rcond=None)
        residual = folded - design @ coef
    return phases


def despread(
    samples: ArrayLike,
    *,
    sample_rate_hz: float,
    chip_rate_hz: float,
    codes: ArrayLike,
    phases_samples: ArrayLike | None = None,
    search_phase: bool = False,
) -> DespreadResult:
    """Each LED's received power (on–off swing) and its noise from a raw photodiode sample stream.

    Parameters
    ----------
    samples : array of shape (S,)
        Photodiode samples (any linear unit: W of optical power, A, or ADC counts).
    sample_rate_hz, chip_rate_hz : float
        The sample rate must be an integer multiple of the chip rate.
    codes : array of shape (L, N)
        Each LED's bipolar code (:func:`spreading_codes`).
    phases_samples : array of int, shape (L,), optional
        Known code phases (samples; default 0 = synchronous with the stream start).
    search_phase : bool
        Find each LED's phase by circular correlation (asynchronous Gold LEDs). Needs ≥ 1 whole period.

    Returns
    -------
    DespreadResult
        ``powers`` (L,), ``sigmas`` (L,), ``ambient``; ``success`` False with a reason when the stream is
        too short, the codes cannot be separated (rank-deficient design, e.g. repeated codes), or the
        fit fails numerically ("numerical failure: …" — samples so large that the sums overflow).
    """
    r = np.asarray(samples, dtype=float).reshape(-1)
    if r.size == 0 or not np.all(np.isfinite(r)):
        raise ValueError("samples must be a non-empty array of finite numbers")
    c = np.asarray(codes)
    if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 2 or not np.all(np.isin(c, (-1, 1))):
        raise ValueError("codes must be an (L, N) array of ±1 with N ≥ 2")
    c = c.astype(np.int8)
    spc = _samples_per_chip(sample_rate_hz, chip_rate_hz)
    n_leds, n_chips = c.shape
    period = n_chips * spc
    if phases_samples is not None and search_phase:
        raise ValueError("give phases_samples or search_phase, not both")
    if phases_samples is None:
        phases = np.zeros(n_leds, dtype=np.int64)
    else:
        phases = np.asarray(phases_samples, dtype=np.int64).reshape(-1)
        if phases.shape != (n_leds,):
            raise ValueError("phases_samples must have shape (L,)")
    if r.size < period:
        return DespreadResult(False, f"stream of {r.size} samples is shorter than one code period ({period})")
    if search_phase:
        k = r.size // period
        with np.errstate(over="ignore", invalid="ignore"):
            folded = r[: k * period].reshape(k, period).mean(axis=0)  # coherent average over whole periods
        if not np.all(np.isfinite(folded)):
            return DespreadResult(False, _OVERFLOW_REASON)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                phases = _search_phases(folded, c, spc)
        except np.linalg.LinAlgError:
            return DespreadResult(False, _OVERFLOW_REASON)
    design = np.empty((r.size, n_leds + 1))
    design[:, 0] = 1.0
    for i in range(n_leds):
        design[:, i + 1] = unipolar_samples(c[i], r.size, spc, int(phases[i]))
    # joint LS: r = b + Σ a_i u_i  (module docstring; equals bipolar correlation for orthogonal codes)
    gram = design.T @ design
    if np.linalg.matrix_rank(gram) < n_leds + 1:
        return DespreadResult(False, "codes are not separable over this stream (rank-deficient design)")
    with np.errstate(over="ignore", invalid="ignore"):
        coef = np.linalg.solve(gram, design.T @ r)
        residual = r - design @ coef
    dof = r.size - (n_leds + 1)
    if dof < 1:
        return DespreadResult(False, "too few samples to estimate the noise (need more than L + 1)")
    with np.errstate(over="ignore", invalid="ignore"):
        s2 = float(residual @ residual) / dof  # residual variance per sample
        cov = s2 * np.linalg.inv(gram)  # LS covariance s² (AᵀA)⁻¹
    if not (np.all(np.isfinite(coef)) and np.all(np.isfinite(cov))):
        return DespreadResult(False, _OVERFLOW_REASON)
    return DespreadResult(
        success=True,
        reason=None,
        powers=coef[1:].copy(),
        sigmas=np.sqrt(np.diag(cov)[1:]),
        ambient=float(coef[0]),
        phases_samples=phases,
        residual_rms=math.sqrt(s2),
    )
