"""Paper C's immune algorithm (Wang et al., AOS 2018, §2.2 and Table 1), generalised to L LEDs.

Needs ≥ 3 LEDs with signal, not collinear seen from above, for an unknown height (3 unknowns); ≥ 2 LEDs
with a known receiver height ``height_m`` (2 unknowns; see "Known receiver height").

Faithful to §2.2; where the paper is vague our reading is stated here (and nowhere else).

Encoding (§2.2 step 1, eqs. 9–10, 13)
    An individual is 3 + 2L binary chromosomes (X, Y, Z, ε_1…ε_L, γ_1…γ_L) of l bits each (Table 1:
    L = 4 LEDs → 11 chromosomes, l = 8). Decoding, eq. 13: ``x0 = L_room Σ_i X_i 2^(i−1) / (2^l − 1)``
    (bit i = 1 … l is weight 2^(i−1)); likewise y0 with W and z0 with H. *Generalisation:* the ranges
    may be any box (``room_size_m`` and an optional ``z_range_m``); the default is the paper's [0, H].
    *Our reading of the correction factors* (the paper gives no ranges): each decodes linearly onto a
    symmetric interval, ``γ_n ∈ [1 − γ_span, 1 + γ_span]`` (a multiplicative response-fit error,
    default ±0.5 %) and ``ε_n ∈ [−ε_max, +ε_max]`` with ``ε_max = ε_fraction · mean_n H(n)`` (an additive
    noise bias, default 0.5 % of the mean measured gain); the "±" of eq. 12 is the sign of ε_n.
    ``use_correction=False`` fixes γ = 1, ε = 0 (plain eq. 11).
Known receiver height (our addition; the paper always searches x, y, z)
    *Our reading:* with ``height_m`` the Z chromosome is dropped, not kept and ignored — an individual is
    2 + 2L chromosomes (X, Y, ε_1…ε_L, γ_1…γ_L), every remaining gene decodes exactly as above (eq. 13 on
    the room's x, y range; ε, γ unchanged), and the candidate is (x0, y0, height_m). A dead Z gene would
    still absorb 1/(3 + 2L) of the eq. 18 mutations and dilute the eq. 9 similarity with bits that do
    not affect the fitness. In eq. 12, ``h = z_Ln − height_m``; the result's z is ``height_m`` exactly.
    Like :mod:`solve_lsq`: ``height_m`` must lie in the search z range (room ∩ ``z_range_m``) and ≥ 1 mm
    below every LED with signal, else a failure "height_m is outside the allowed z range / above the
    LEDs"; a non-finite value raises ValueError. Two unknowns need ≥ 2 LEDs with signal. LEDs that are
    collinear seen from above (always so for two) leave the mirror image of the fix about their line
    with exactly the same eq. 15 fitness (every d_L(n) is unchanged): when that image lies inside the
    search box and more than ``twin_distinct_m`` (5 cm, a few grid steps) from the fix, the result is a
    failure "ambiguous: … add an LED off the line through these LEDs"; e.g. two LEDs on one wall of
    Paper C's room are fine (the image is outside the room), two diagonal ones are not. LEDs at one
    point seen from above leave a whole circle and are refused.
Fitness (step 2, eqs. 11, 12, 14, 15)
    With m = 1 and a horizontal receiver, eq. 11: ``d_c(n) = ⁴√(C h² P_t / P_r(n))`` and, corrected,
    eq. 12: ``d_c(n) = ⁴√(C h² / (γ_n H(n)(0) ± ε_n))``. *Our reading of h*: the vertical distance from
    the candidate to LED n, ``h = z_Ln − z0`` — it depends on the candidate's z0, which is what makes the
    unknown-height search possible at all; a candidate at or above an LED (h ≤ 0) gets fitness ∞.
    *Generalisation:* for any order m, ``P = K h^(m+1)/d^(m+3)`` gives
    ``d_c = (K h^(m+1) / (γ_n P_n + ε_n))^(1/(m+3))`` (K = C P_t; with m = 1 this is eq. 12 with ε in
    power units, ε_power = ε_gain · P_t). Eq. 14: d_L(n) = |(x0, y0, z0) − LED n|; eq. 15:
    ``f = sqrt(Σ_n (d_L(n) − d_c(n))²)``, lower is better.
Similarity (eq. 9)
    ``ζ = l_same / l`` over all genes (bits) of two individuals. A new individual of the initial
    population with ζ > ζ0 to any existing one is regenerated. *Note:* two random bit strings agree on
    half their bits on average, so with ζ0 = 0.5 almost every draw is "too similar" to one of ~100
    others; regeneration is therefore capped at ``max_similarity_retries`` draws, keeping the draw
    whose worst similarity is lowest. Crossover partners with ζ > ζ0 are re-drawn up to the same cap;
    if none is found the crossover is skipped (the paper crosses only dissimilar pairs).
Vaccine pool (end of step 2)
    The best M (Table 1: 15) individuals are cloned into a temporary population of size S (the pool
    repeated), crossed and mutated ("matured"), and the best M of pool ∪ matured clones are kept. *Our
    reading:* the old pool takes part in the re-selection, so the best individual is never lost.
Selection (step 3, eqs. 16–17)
    Roulette with ``p_t = 1 − F_t / Σ F_i``, normalised by its sum S − 1 so that it is a distribution;
    S − M individuals are selected (with replacement).
Crossover (step 4)
    Probability 0.5 per individual; the partner is a random other individual (similarity check above);
    *our reading of the operator* (unspecified): one-point crossover in every chromosome, the child
    taking the partner's bits from a random cut point on. The child replaces the individual.
Mutation (step 5, eq. 18)
    Probability 0.2 per individual: a random other individual, a random chromosome and a random
    segment of it; the two segments l1 (this individual), l2 (the other) become ``l1 ⊕ l2`` and
    ``l1 ⊙ l2`` (XOR, XNOR) in the respective individuals.
Vaccine injection (step 6) and termination (step 7)
    The pool is added to the S − M crossed/mutated individuals to form the next generation of S. Stop
    when the best fitness < 1e-4 or after 100 generations; the paper then "restarts" — we return the
    best individual with a caveat in ``reason`` (success stays True) unless its fitness exceeds
    ``max_accept_fitness_m`` (then success=False: no convergence). The acceptance threshold is ours, not
    the paper's.
Acceptance under model misfit (our addition, opt-in)
    The eq. 15 fitness at the *true* position is not small when the LEDs' gains are off: a relative
    power error δ_n moves d_c(n) by ≈ d_n δ_n / (m + 3) (eq. 12), i.e. ~2.5 % of a 3–4 m distance for a
    10 % gain error. Measured (known height 0.31 m, 40 dB, per-LED gain errors N(0, σ) applied to the
    true LEDs' P_t, 40–60 seeded points per case; Paper C's room with its 4 LEDs or 5 (one added at the
    centre), and a 4 × 4 × 3 m room with 5): median best fitness 0.3–0.6 cm at σ = 0, 11–15 cm at
    σ = 10 %, 24–32 cm at σ = 20 % (the algorithm goes below the fitness at the truth, 1.8–2.3, 19–24,
    39–49 cm). The absolute ``max_accept_fitness_m = 0.1`` then refuses 42–73 % of fixes at σ = 10 % and
    88–100 % at 20 %, while the refused fixes are no worse than the accepted ones (median xy error
    13–20 cm either way at 10 %) nor than :func:`~.solve_lsq.solve_lsq`'s on the same powers (18–25 cm):
    the test measures the gain error, not the fix. ``max_accept_relative_fitness`` (default None = the
    absolute test above, unchanged) instead accepts iff ``f / sqrt(Σ_n d_L(n)²) ≤`` the given value at the fix: an RMS relative distance misfit,
    ≈ the RMS relative power misfit / (m + 3), independent of the room's size. At 0.05 (≈ 20 % RMS power
    misfit for m = 1) it accepted all fixes at σ = 10 % and 85–88 % at σ = 20 %, and refused every case of
    one LED's power ×3 or ×0.3 and of powers in a wrong unit (×1e3); two swapped LEDs slip through in
    40–60 % of cases. 0.1 is too loose: it accepts almost every ×3 LED (xy errors 0.6–0.8 m).

What to expect: the 8-bit grid alone limits accuracy to steps of 3/255 ≈ 1.2 cm in x, y and 4/255 ≈
1.6 cm in z (RMS quantisation ≈ 0.7 cm), and the correction factors let the fitness reach zero away
from the truth (8 extra unknowns for 4 measurements). The fitness with h = z_L − z0 also loses its z
sensitivity where h ≈ horizontal range (∂(d_L − d_c)/∂h ∝ h² − ρ² at the truth) — together with the
exact twin solution of a rectangle of LEDs (:mod:`solve_lsq`), why its error grows with height. With a
known height neither applies: on Paper C's 200 grid points at 40 dB (seeded) the xy error was 2.2 cm
mean, 4.3 cm p95, 5.6 cm max, flat over height (the 3-D search on the same powers: 4.1 cm xy, 9.8 cm
3-D mean), ~150 ms per fix — 100 generations, since with noise the 1e-4 m tolerance is never reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.photodiode.bounds import search_bounds
from app.algorithms.photodiode.channel import LedArrays, LedEmitter, Receiver, led_arrays, unusable_gain
from app.algorithms.photodiode.results import RssSolverResult
from app.algorithms.photodiode.solve_trilateration import validate_powers

FloatArray = NDArray[np.float64]
Genome = NDArray[np.uint8]
METHOD = "immune"


@dataclass(frozen=True)
class ImmuneParams:
    """Paper C Table 1 defaults, plus our readings of what the paper leaves open (module docstring)."""

    population: int = 100  #: S
    chromosome_bits: int = 8  #: l
    vaccine_pool: int = 15  #: M
    max_generations: int = 100
    crossover_prob: float = 0.5
    mutation_prob: float = 0.2
    similarity_threshold: float = 0.5  #: ζ0
    fitness_tolerance_m: float = 1e-4  #: "convergence accuracy"
    use_correction: bool = True  #: ε, γ of eq. 12 (False: eq. 11)
    gamma_span: float = 0.005  #: γ_n ∈ [1 − span, 1 + span] (our reading)
    epsilon_fraction: float = 0.005  #: ε_max = fraction · mean measured power (our reading)
    max_similarity_retries: int = 10
    max_accept_fitness_m: float = 0.1  #: above this best fitness the fix is reported as failed
    #: our addition, off by default: when set, accept iff f ≤ this × sqrt(Σ_n d_L(n)²) at the fix (an RMS
    #: relative distance misfit, ≈ RMS relative power misfit / (m + 3)) instead of max_accept_fitness_m;
    #: 0.05 tolerates ~20 % gain errors (module docstring, "Acceptance under model misfit")
    max_accept_relative_fitness: float | None = None
    #: known height, collinear LEDs: a mirror image farther than this from the fix and inside the search
    #: box is a competing fix (ambiguous); closer, both are the same fix (a few 8-bit grid steps)
    twin_distinct_m: float = 0.05

    def __post_init__(self) -> None:
        if self.population < 4 or not (1 <= self.vaccine_pool < self.population):
            raise ValueError("population must be ≥ 4 and 1 ≤ vaccine_pool < population")
        if not (2 <= self.chromosome_bits <= 30):
            raise ValueError("chromosome_bits must be in [2, 30]")
        if self.max_generations < 1 or self.max_similarity_retries < 1:
            raise ValueError("max_generations and max_similarity_retries must be ≥ 1")
        for name in ("crossover_prob", "mutation_prob", "similarity_threshold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
        if not (0.0 <= self.gamma_span < 1.0 and self.epsilon_fraction >= 0.0):
            raise ValueError("gamma_span must be in [0, 1) and epsilon_fraction ≥ 0")
        if not (self.fitness_tolerance_m > 0.0 and self.max_accept_fitness_m > 0.0):
            raise ValueError("fitness_tolerance_m and max_accept_fitness_m must be > 0")
        if self.max_accept_relative_fitness is not None and not self.max_accept_relative_fitness > 0.0:
            raise ValueError("max_accept_relative_fitness must be > 0 (or None)")
        if not self.twin_distinct_m >= 0.0:
            raise ValueError("twin_distinct_m must be ≥ 0")


class _Fitness:
    """Decode genomes (S, G, l) and evaluate Paper C eq. 15 for all of them at once.

    ``height_m`` None: genes (X, Y, Z, ε…, γ…), G = 3 + 2L. A known height: genes (X, Y, ε…, γ…),
    G = 2 + 2L, and every candidate's z is ``height_m`` (module docstring, "Known receiver height").
    """

    def __init__(
        self,
        arr: LedArrays,
        p: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        params: ImmuneParams,
        height_m: float | None = None,
    ) -> None:
        self.arr, self.p, self.lo, self.hi, self.params = arr, p, lo, hi, params
        self.height_m = height_m
        self.n_position_genes = 3 if height_m is None else 2  #: X, Y (, Z) chromosomes
        bits = params.chromosome_bits
        self.weights = 2.0 ** np.arange(bits)  # bit i (1-based) has weight 2^(i−1)
        self.denominator = 2.0**bits - 1.0
        self.eps_max = params.epsilon_fraction * float(np.mean(p))
        self.evaluations = 0

    @property
    def n_chromosomes(self) -> int:
        """G: position chromosomes plus ε_n and γ_n per LED (eq. 10 generalised)."""
        return self.n_position_genes + 2 * self.arr.count

    def unit(self, genomes: Genome) -> FloatArray:
        # eq. 13: Σ_i X_i 2^(i−1) / (2^l − 1) ∈ [0, 1], per chromosome
        return genomes @ self.weights / self.denominator

    def decode(self, genomes: Genome) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Positions (S, 3) m, additive corrections ε (S, L) in power units, factors γ (S, L)."""
        u = self.unit(genomes)  # (S, G)
        n, k = self.arr.count, self.n_position_genes
        # eq. 13 on the search box: x0 = lo + (hi − lo) u (u ∈ [0, 1]); z0 = height_m when known
        pos_free = self.lo[:k] + (self.hi[:k] - self.lo[:k]) * u[:, :k]
        if self.height_m is None:
            pos = pos_free
        else:
            pos = np.column_stack([pos_free, np.full(u.shape[0], self.height_m)])
        if self.params.use_correction:
            eps = self.eps_max * (2.0 * u[:, k : k + n] - 1.0)  # ε_n ∈ [−ε_max, ε_max]
            gam = 1.0 + self.params.gamma_span * (2.0 * u[:, k + n : k + 2 * n] - 1.0)  # γ_n ∈ [1 ± span]
        else:
            eps = np.zeros((u.shape[0], n))
            gam = np.ones((u.shape[0], n))
        return pos, eps, gam

    def __call__(self, genomes: Genome) -> FloatArray:
        self.evaluations += genomes.shape[0]
        pos, eps, gam = self.decode(genomes)
        arr = self.arr
        h = arr.positions_m[None, :, 2] - pos[:, 2:3]  # h = z_Ln − z0 (our reading; z0 = height_m if known)
        corrected = gam * self.p[None, :] + eps  # γ_n P_n ± ε_n (eq. 12, power units)
        valid = (h > 0.0) & (corrected > 0.0)
        h_s = np.where(valid, h, 1.0)
        c_s = np.where(valid, corrected, 1.0)
        m = arr.orders_m[None, :]
        # eq. 12 generalised: d_c = (K h^(m+1) / (γ P + ε))^(1/(m+3)); m = 1 → ⁴√(C h² P_t / P)
        d_c = (arr.gains_k[None, :] * h_s ** (m + 1.0) / c_s) ** (1.0 / (m + 3.0))
        d_l = np.linalg.norm(pos[:, None, :] - arr.positions_m[None, :, :], axis=2)  # eq. 14
        f = np.sqrt(np.sum((d_l - d_c) ** 2, axis=1))  # eq. 15
        return np.where(valid.all(axis=1), f, np.inf)


def _similarity(a: Genome, b: Genome) -> FloatArray:
    """eq. 9: ζ = l_same / l over all bits; a (G, l) against b (K, G, l) → (K,)."""
    return (a[None] == b).reshape(b.shape[0], -1).mean(axis=1)


def _initial_population(rng: np.random.Generator, shape: tuple[int, int], params: ImmuneParams) -> Genome:
    n_chrom, bits = shape
    pop = np.empty((params.population, n_chrom, bits), dtype=np.uint8)
    for i in range(params.population):
        best, best_sim = None, math.inf
        for _ in range(params.max_similarity_retries):
            cand = rng.integers(0, 2, size=(n_chrom, bits), dtype=np.uint8)
            sim = float(_similarity(cand, pop[:i]).max()) if i else 0.0
            if sim < best_sim:
                best, best_sim = cand, sim
            if sim <= params.similarity_threshold:  # eq. 9: regenerate while ζ > ζ0
                break
        # the first of the ≥ 1 draws (max_similarity_retries ≥ 1) always sets best: its sim < inf
        assert best is not None
        pop[i] = best
    return pop


def _crossover(pop: Genome, rng: np.random.Generator, params: ImmuneParams) -> Genome:
    """Step 4: one-point crossover per chromosome with a dissimilar partner, probability p_c."""
    s, n_chrom, bits = pop.shape
    out = pop.copy()
    crossing = np.flatnonzero(rng.random(s) < params.crossover_prob)
    if crossing.size == 0:
        return out
    partners = np.full(crossing.size, -1)
    pending = np.arange(crossing.size)
    flat = pop.reshape(s, -1)
    for _ in range(params.max_similarity_retries):
        draw = rng.integers(0, s - 1, size=pending.size)
        draw = draw + (draw >= crossing[pending])  # a random *other* individual
        zeta = (flat[crossing[pending]] == flat[draw]).mean(axis=1)  # eq. 9
        ok = zeta <= params.similarity_threshold
        partners[pending[ok]] = draw[ok]
        pending = pending[~ok]
        if pending.size == 0:
            break
    have = partners >= 0
    i, j = crossing[have], partners[have]
    if i.size == 0:
        return out
    cut = rng.integers(1, bits, size=(i.size, n_chrom, 1))
    take = np.arange(bits)[None, None, :] >= cut  # bits from the cut point on come from the partner
    out[i] = np.where(take, pop[j], pop[i])
    return out


def _mutate(pop: Genome, rng: np.random.Generator, params: ImmuneParams) -> Genome:
    """Step 5, eq. 18: segments l1, l2 of two individuals → l1 ⊕ l2 and l1 ⊙ l2 (XOR / XNOR)."""
    s, n_chrom, bits = pop.shape
    out = pop.copy()
    for i in np.flatnonzero(rng.random(s) < params.mutation_prob):
        j: int | np.intp = int(rng.integers(0, s - 1))
        j += j >= i  # int + numpy bool: j becomes a numpy integer
        c = int(rng.integers(0, n_chrom))
        a = int(rng.integers(0, bits))
        b = int(rng.integers(a + 1, bits + 1))
        l1 = out[i, c, a:b].copy()
        l2 = out[j, c, a:b].copy()
        out[i, c, a:b] = l1 ^ l2  # l1' = l1 XOR l2
        out[j, c, a:b] = 1 - (l1 ^ l2)  # l2' = l1 XNOR l2
    return out


def _roulette(fitness: FloatArray, count: int, rng: np.random.Generator) -> NDArray[np.intp]:
    """eq. 17: p_t = 1 − F_t / Σ F_i, normalised by its sum (S − 1); infinite F gets p = 0."""
    f = fitness.copy()
    finite = np.isfinite(f)
    if not finite.any():
        return rng.integers(0, f.size, size=count)
    f[~finite] = np.max(f[finite]) * 10.0 + 1.0
    total = float(f.sum())
    p = 1.0 - f / total if total > 0 else np.ones_like(f)
    p[~finite] = 0.0
    p = np.maximum(p, 0.0)
    p = p / p.sum() if p.sum() > 0 else np.full(f.size, 1.0 / f.size)
    return rng.choice(f.size, size=count, p=p)


def _known_height(height_m: float | None) -> float | None:
    """``height_m`` as a float, or None; ValueError for anything that is not a finite number."""
    if height_m is None:
        return None
    try:
        value = float(height_m)
    except (TypeError, ValueError):
        raise ValueError("height_m must be a finite number (m)") from None
    if not math.isfinite(value):
        raise ValueError("height_m must be finite")
    return value


def _mirror_about_led_line(xy_m: FloatArray, led_xy_m: FloatArray) -> FloatArray:
    """Reflection (2,) of ``xy_m`` (2,) about the line through collinear LEDs ``led_xy_m`` (L, 2), seen from above.

    The line passes through the LEDs' centroid c along their principal direction e (first right singular
    vector of the centred points); the reflection is ``c + 2 e (e·(p − c)) − (p − c)``. Every LED lies on
    the vertical plane through that line, so every distance d_L(n) — hence eq. 15 — is the same at both.
    """
    c = led_xy_m.mean(axis=0)
    _, _, vt = np.linalg.svd(led_xy_m - c)
    e = vt[0]
    r = xy_m - c
    return c + 2.0 * e * float(e @ r) - r


def solve_immune(
    powers: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter],
    receiver: Receiver,
    *,
    room_size_m: tuple[float, float, float],
    rng: np.random.Generator,
    params: ImmuneParams = ImmuneParams(),
    z_range_m: tuple[float, float] | None = None,
    height_m: float | None = None,
) -> RssSolverResult:
    """Paper C's immune-algorithm RSS fix (module docstring).

    Parameters
    ----------
    powers : array of shape (L,)
        Received power per LED (unit of the LEDs' K: W for physical LEDs). Non-finite values raise;
        LEDs with power ≤ 0 are set aside ("no signal").
    leds : sequence of LedEmitter, length L
        Assumed facing down; the receiver is assumed horizontal (Paper C §2.2). At least 3 LEDs with
        signal, not collinear seen from above, for an unknown height; at least 2 (any layout) with
        ``height_m``.
    receiver : Receiver
    room_size_m : (L, W, H)
        The search box [0, L] × [0, W] × [0, H] (eq. 13).
    rng : numpy.random.Generator
        All randomness (initial population, selection, crossover, mutation).
    params : ImmuneParams
        Table 1 defaults.
    z_range_m : (z_low, z_high), optional
        Narrower height search interval (a height prior); default [0, H] as in the paper.
    height_m : float, optional
        Known receiver height (m): solve (x, y) only, the Z chromosome is dropped and z = ``height_m``
        (module docstring). It must lie in the search z range and below every LED with signal
        (≥ 1 mm), else the result is a failure; a non-finite value raises ValueError.

    Returns
    -------
    RssSolverResult
        ``method="immune"``, ``residual`` = best fitness f (m), ``iterations`` = generations,
        ``function_evaluations`` = individuals evaluated, no covariance. With ``height_m`` the
        position's z is exactly ``height_m``.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    height = _known_height(height_m)
    arr_all = led_arrays(leds, receiver)
    p_all = validate_powers(powers, arr_all.count)
    if room_size_m is None:
        raise ValueError("room_size_m is required: it is the immune algorithm's search box (eq. 13)")
    lo, hi = search_bounds(room_size_m, z_range_m)
    if lo[2] >= hi[2]:
        raise ValueError("z_range_m does not overlap the room")
    set_aside = {int(i): "no signal (power ≤ 0)" for i in np.flatnonzero(p_all <= 0.0)}
    gain_problem = unusable_gain(arr_all)
    if gain_problem is not None:
        return RssSolverResult(False, METHOD, gain_problem, set_aside=set_aside)
    use = np.flatnonzero(p_all > 0.0)
    if height is None and use.size < 3:
        return RssSolverResult(False, METHOD, f"{use.size} LEDs with signal; need ≥ 3", set_aside=set_aside)
    if height is not None and use.size < 2:
        return RssSolverResult(
            False, METHOD, f"{use.size} LED(s) with signal; need ≥ 2 (known height)", set_aside=set_aside
        )
    xy1 = np.column_stack([arr_all.positions_m[use, :2], np.ones(use.size)])
    xy_rank = int(np.linalg.matrix_rank(xy1, tol=1e-6))
    if height is None and xy_rank < 3:
        return RssSolverResult(
            False,
            METHOD,
            "LEDs with signal are collinear seen from above: position ambiguous",
            set_aside=set_aside,
        )
    if height is not None and xy_rank < 2:
        return RssSolverResult(
            False,
            METHOD,
            "LEDs with signal are at one point seen from above: every position on a circle around them "
            "fits equally well",
            set_aside=set_aside,
        )
    arr = arr_all.subset(use)
    if height is None and float(arr.positions_m[:, 2].max()) <= lo[2]:
        return RssSolverResult(
            False,
            METHOD,
            "every LED with signal is at or below the lowest candidate height",
            set_aside=set_aside,
        )
    if height is not None:
        z_top = min(float(hi[2]), float(arr.positions_m[:, 2].min()) - 1e-3)  # stay below the LED plane
        if not (lo[2] <= height <= z_top):
            return RssSolverResult(
                False,
                METHOD,
                f"height_m is outside the allowed z range / above the LEDs (height_m = {height:g} m, "
                f"allowed {lo[2]:g}–{z_top:g} m)",
                set_aside=set_aside,
            )
    fitness = _Fitness(arr, p_all[use], lo, hi, params, height)
    shape = (fitness.n_chromosomes, params.chromosome_bits)
    s, m_pool = params.population, params.vaccine_pool

    pop = _initial_population(rng, shape, params)  # step 1
    fit = fitness(pop)  # step 2
    order = np.argsort(fit)
    pool, pool_fit = pop[order[:m_pool]].copy(), fit[order[:m_pool]].copy()
    generations = 0
    for generations in range(1, params.max_generations + 1):
        # vaccine pool: clone to S, cross, mutate ("mature"), re-select the best M (with the old pool)
        clones = pool[np.arange(s) % m_pool]
        clones = _mutate(_crossover(clones, rng, params), rng, params)
        clone_fit = fitness(clones)
        cand = np.concatenate([pool, clones])
        cand_fit = np.concatenate([pool_fit, clone_fit])
        best = np.argsort(cand_fit)[:m_pool]
        pool, pool_fit = cand[best].copy(), cand_fit[best].copy()
        # step 3–5 on the population: roulette, crossover, mutation
        chosen = pop[_roulette(fit, s - m_pool, rng)]
        chosen = _mutate(_crossover(chosen, rng, params), rng, params)
        chosen_fit = fitness(chosen)
        # step 6: vaccine injection → next generation of S
        pop = np.concatenate([chosen, pool])
        fit = np.concatenate([chosen_fit, pool_fit])
        best = np.argsort(fit)[:m_pool]
        pool, pool_fit = pop[best].copy(), fit[best].copy()
        if pool_fit[0] < params.fitness_tolerance_m:  # step 7
            break
    best_fit = float(pool_fit[0])
    if not math.isfinite(best_fit):
        return RssSolverResult(
            False,
            METHOD,
            f"numerical failure: no candidate position in {generations} generations had a finite fitness "
            "(the Lambertian distances d_c of eq. 12 under- or overflow: powers far outside what the LEDs' "
            "gains can produce?)",
            set_aside=set_aside,
            iterations=generations,
            function_evaluations=fitness.evaluations,
        )
    pos, _, _ = fitness.decode(pool[:1])
    position = pos[0]
    if params.max_accept_relative_fitness is None:
        refused = best_fit > params.max_accept_fitness_m
        limit = ""
    else:
        # relative acceptance: f / sqrt(Σ_n d_L(n)²) is the RMS relative distance misfit of eq. 15, and a
        # relative power error δ on LED n moves d_c(n) by ≈ d·δ/(m+3) (eq. 12), so the test does not
        # tighten with the room size the way an absolute threshold in metres does
        d_norm_m = float(np.linalg.norm(position[None, :] - arr.positions_m))  # sqrt(Σ_n d_L(n)²), eq. 14
        relative = best_fit / d_norm_m
        refused = relative > params.max_accept_relative_fitness
        limit = (
            f" ({relative:.3g} × the LED distances sqrt(Σ d_L²) = {d_norm_m:.3g} m; limit "
            f"{params.max_accept_relative_fitness:g})"
        )
    if refused:
        return RssSolverResult(
            False,
            METHOD,
            f"no convergence: best fitness {best_fit:.3g} m{limit} after {generations} generations",
            set_aside=set_aside,
            iterations=generations,
            function_evaluations=fitness.evaluations,
        )
    if height is not None and xy_rank < 3:
        # collinear LEDs (e.g. only two) at a known height: the mirror image about their line has the
        # same eq. 15 fitness; it is a competing fix unless the search box excludes it
        twin_xy = _mirror_about_led_line(position[:2], arr.positions_m[:, :2])
        inside = bool(np.all(twin_xy >= lo[:2]) and np.all(twin_xy <= hi[:2]))
        if inside and float(np.linalg.norm(twin_xy - position[:2])) > params.twin_distinct_m:
            twin = np.array([twin_xy[0], twin_xy[1], height])
            return RssSolverResult(
                False,
                METHOD,
                f"ambiguous: {np.round(position, 3).tolist()} and {np.round(twin, 3).tolist()} explain the "
                "powers equally well; add an LED off the line through these LEDs (its mirror image fits "
                "equally well)",
                set_aside=set_aside,
                iterations=generations,
                function_evaluations=fitness.evaluations,
            )
    reason = None
    if best_fit >= params.fitness_tolerance_m:
        reason = f"generation limit reached; best fitness {best_fit:.2e} m (tolerance {params.fitness_tolerance_m:g})"
    return RssSolverResult(
        success=True,
        method=METHOD,
        reason=reason,
        position_m=position,
        residual=best_fit,
        set_aside=set_aside,
        iterations=generations,
        function_evaluations=fitness.evaluations,
    )
