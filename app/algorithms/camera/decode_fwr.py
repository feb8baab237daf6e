"""Paper A's fringe-width-ratio (FWR) decoder (Liu et al., JEIT 2022, §3.1 steps 1–8).

The paper's steps, quoted (our translation of §3.1; stripes are horizontal here, so the paper's
"column i" is our row i):

1. "The smartphone extracts several LED sub-images from the captured image." — the :class:`LedBlob`
   crop (detection does this step).
2. "Binarise the sub-images." — §3.2 (1): "after binarisation the pixels hold only 0 and 255, so the
   decoder no longer needs a hand-set threshold to judge a pixel's grey level."
3. "Take the RGB values of every pixel on the middle line of the sub-image and compute the grey level
   Gray(i) = 0.299·R(i) + 0.587·G(i) + 0.144·B(i)." (0.144 is a typo of BT.601's 0.114.)
4. "Compare the grey levels of neighbouring points: if Gray(i) > Gray(i − 1), column i starts a white
   stripe; if Gray(i) < Gray(i − 1), column i starts a black stripe."
5. "Is the second-longest white stripe wider than 90 % of the longest one? If so go to step 6-1,
   otherwise to step 6-2."
6-1. "The two longest stripes are both headers; decode the stripes between them. If stripe x (y) is
     the longest (second-longest), decoding starts at stripe i = x + 1."
6-2. "The sub-image holds only one complete header: decode from the 7th stripe before the header to
     the 8th stripe after it" — §3.2 (2): "16 stripes including the header … with a code sequence of
     its own for this decoding mode."
7. "Judge the stripe's colour. A black stripe wider than 1.65 times the shortest black stripe is
   black-2, otherwise black-1. A white stripe wider than 3 times the shortest white stripe is white-5,
   one between 1.6 and 3 times is white-2, otherwise white-1." — §3.2 (3)(2): the ratio is to "the
   shortest stripe of that colour in the sub-image".
8. "Is i = y, i.e. is the last stripe of the interval decoded? If so, stop; else i = i + 1, repeat 7."

Steps 5–8 — the fringe-width-ratio classification and both decoding modes — are implemented as the
paper states them. Step 2 is where the paper leaves room: it names no binarisation method, only that
no hand-set grey threshold remains. Real phone frames defeat one global threshold (Otsu over the crop,
this module's earlier choice): the ISP's tone curve lifts and compresses the dark stripes, and behind a
diffuser the lamp is peaked, stripes saturating in the middle and fading to a few per cent at the rim
(docs/physics.md §7b). So step 2 here is an **adaptive, envelope-following threshold along the middle
line** (Choice, "works on real frames"):

a. **Linear light.** The line's 8-bit codes are taken back to linear light with a display gamma,
   ``x = (code/255)^γ`` (γ = 2.2 by default: sRGB and the usual phone curves are about a 1/2.2 power,
   docs/physics.md §7b). In linear light a row's value is the fraction of its exposure the LED was on
   (docs/physics.md §1.1), so half-way between "on" and "off" is where a stripe edge lies; in gamma
   space half-way sits far too low and makes every dark stripe narrower (a B2 shrinks towards 1.6× a B1
   and reads as B1). Linear frames (γ = 1) decode as well with γ = 2.2 on the simulator, see the tests.
b. **Local extrema.** The alternating bright and dark extremes along the line are found with a
   hysteresis of ``HYSTERESIS_FRACTION`` of the line's linear range (noise wiggles smaller than that are
   not stripes).
c. **Per-edge threshold.** Between each bright extreme and the next dark one the threshold is half-way
   between *those two* values, so it follows the lamp's envelope (bright centre, dim rim) and splits a
   shallow dip between two saturated stripes as well as a deep one. The binarised line is the line
   compared with this piecewise-constant threshold; it is what step 4 reads.
d. **Sub-row edges.** A stripe edge is where the line crosses its threshold, interpolated linearly
   between the two rows around the crossing, so widths are not quantised to whole rows (a slot is only
   ~5 rows on Paper A's phone, and ±1 row of quantisation moves a W2/W1 ratio of 2 to 1.6–2.75).
e. **Local balance (eq. 7).** Where the lamp saturates, "on" is clipped and half-way between the
   clipped level and a shallow dip lies below the true half-on level: every white stripe there comes out
   wider and every black one narrower by the same amount b, while at the unsaturated rim b ≈ 0. One
   step-7 reference cannot absorb a bias that changes along the line (a rim B1 is then > 1.65× a
   narrowed middle B1 and reads B2). So b is measured locally with the paper's own eq. 7,
   W_B1 = W_W1: within ±``BALANCE_HALF_WINDOW`` stripes it is half the difference between the shortest
   white and the shortest black stripe, and each stripe's width is corrected by it (white − b,
   black + b) — the same as moving that neighbourhood's threshold to where eq. 7 holds.

Where the paper is ambiguous, this module chooses (each choice is marked "Choice" below):

* **Truncated stripes.** The first and last stripe on the line are cut by the lamp's edge; so is, often,
  the stripe next to each of them (the rim's blur dims the line's last rows, which puts an edge where
  the lamp ends rather than where the LED switched). Those four stripes are dropped before steps 5–7;
  their widths are only lower bounds and would become the "shortest stripe" of step 7.
* **"Shortest stripe of the same colour"** is taken over all remaining stripes on the line (the paper
  says "in the sub-image"), not just the decoding interval.
* **Interval of 6-1.** Step 6-1 names x (longest) and y (second-longest) and decodes from i = x + 1
  until i = y; we order the two headers by row and decode the stripes strictly between them. A tall
  blob (near lamp) can show three or more headers, and the two longest need not be neighbours; then
  y is the stripe passing the 90 % test that lies nearest to x.
* **Boundaries of step 7.** Ratio r > 3 → W5; 1.6 ≤ r ≤ 3 → W2; r < 1.6 → W1; black r > 1.65 → B2.
* **Header merged with a leading 1.** Paper A's ids 1–9 have MSB 0; for an id with MSB 1 the header
  run is 6 slots. In 6-1 the header then contributes 22 − (slots between headers) = 6 slots and the
  first data slot is restored as high; in 6-2 the code table is built from the true run structure, so it
  holds the merged W5 as well.
* **Code table collisions (6-2).** If two candidate ids give the same 16 stripe classes the window is
  ambiguous and the decoder reports failure rather than guess.

Known limits of the method (faithful, not fixed): an id whose period has no 1-slot white stripe
(e.g. 0x55: all data whites are W2) makes the shortest white a W2, so W2 reads as W1 and the decode
fails; likewise for blacks. Step 5 needs a complete header on the line, and step 6-2 seven stripes
before it and eight after it, so a lamp shorter than about 1.7 periods on the line (≈ 37 slots) often
cannot be decoded — with Paper A's camera that is the range beyond ≈ 1.75 m, where the paper's own rate
falls too. Step 7's single shortest-stripe reference is the weak point everywhere else: one stripe cut
short (by the lamp's edge inside the line, e.g. a lens halo around the shade that the middle line runs
into) makes every 1-slot stripe of that colour look like a 2-slot one. Measured figures are in
tests/algorithms/camera/test_decode_fwr.py.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from app.algorithms.beacons import manchester
from app.algorithms.camera.results import BeaconReading, LedBlob
from app.algorithms.camera.stripes import cyclic_runs_from_slots, middle_line_profile

SCHEME = "manchester"

#: Paper A step 5: two headers if the second-longest white stripe exceeds 90 % of the longest
TWO_HEADER_RATIO = 0.90
#: Paper A step 7 ratios to the shortest stripe of the same colour
BLACK_B2_RATIO = 1.65
WHITE_W2_RATIO = 1.6
WHITE_W5_RATIO = 3.0
#: Paper A step 6-2: the window is 7 stripes before the header to 8 after it (16 stripes)
WINDOW_BEFORE = 7
WINDOW_AFTER = 8

#: stripe classes → slots they stand for (eq. 7: W_B1 = W_W1 = W_B2/2 = W_W2/2 = W_W5/5)
CLASS_SLOTS = {"B1": 1, "B2": 2, "W1": 1, "W2": 2, "W5": 5}

#: step 2 (Choice a): display gamma assumed when taking 8-bit codes back to linear light
DEFAULT_TONE_GAMMA = 2.2
#: step 2 (Choice b): smallest swing between a bright and a dark extreme, as a fraction of the line's
#: linear range (max − min); smaller wiggles are noise, not stripes
HYSTERESIS_FRACTION = 0.10
#: step 2 (Choice c): the threshold sits this fraction of the way from the dark to the bright extreme
EDGE_LEVEL = 0.5
#: Choice "truncated stripes": complete stripes dropped at each end of the line besides the cut one
RIM_CUT_STRIPES = 1
#: step 2 (Choice e): stripes on either side of a stripe that estimate its local threshold bias —
#: 9 stripes ≈ 12 slots, about half a Paper A period: short against a saturated lamp middle, long
#: enough to hold a one-slot stripe of each colour for ids with runs of equal bits
BALANCE_HALF_WINDOW = 4


def classify_stripes(widths: np.ndarray, white: np.ndarray, min_white: float, min_black: float) -> list[str]:
    """Paper A step 7: stripe classes by width ratio to the shortest stripe of the same colour.

    Parameters
    ----------
    widths : ndarray of shape (n,)
        Stripe widths (rows, may be fractional).
    white : ndarray of shape (n,), bool
        Colour of each stripe.
    min_white, min_black : float
        Shortest white / black stripe width (rows) on the line.

    Returns
    -------
    list of str
        "W1", "W2", "W5", "B1" or "B2" per stripe.
    """
    out = []
    for w, is_white in zip(np.asarray(widths, float), np.asarray(white, bool)):
        if is_white:
            r = w / min_white
            # Paper A step 7: > 3× → W5; 1.6×–3× → W2; else W1
            out.append("W5" if r > WHITE_W5_RATIO else ("W2" if r >= WHITE_W2_RATIO else "W1"))
        else:
            r = w / min_black
            # Paper A step 7: > 1.65× → B2, else B1
            out.append("B2" if r > BLACK_B2_RATIO else "B1")
    return out


def _classes_of_runs(runs: list[tuple[bool, int]]) -> list[str]:
    """Ideal stripe classes of slot runs (what step 7 would output for noise-free stripes)."""
    out = []
    for high, n in runs:
        if high:
            out.append("W5" if n >= 5 else f"W{n}")
        else:
            out.append(f"B{n}")
    return out


@lru_cache(maxsize=16)
def single_header_code_table(ids: tuple[int, ...]) -> dict[tuple[str, ...], int | None]:
    """Paper A step 6-2's own code table: 16 stripe classes around the header → id.

    For every id the period's stripes are taken cyclically (header first), and the window of the
    7 stripes before the header, the header and the 8 after it is recorded. A window shared by two ids
    maps to None (ambiguous).

    Parameters
    ----------
    ids : tuple of int
        Candidate ids (0–255).

    Returns
    -------
    dict
        Tuple of 16 class names → id, or None when ambiguous.
    """
    table: dict[tuple[str, ...], int | None] = {}
    for beacon_id in ids:
        runs = cyclic_runs_from_slots(manchester.paper_a_slots(beacon_id))
        classes = _classes_of_runs(runs)
        n = len(classes)
        # cyclic window: stripes −7 … +8 around the header (index 0)
        window = tuple(classes[k % n] for k in range(-WINDOW_BEFORE, WINDOW_AFTER + 1))
        if window in table and table[window] != beacon_id:
            table[window] = None
        else:
            table[window] = beacon_id
    return table


def _check_line(line: NDArray, tone_gamma: float) -> NDArray[np.float64]:
    x = np.asarray(line, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"line must be 1-D, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("line must be finite")
    if not (np.isfinite(tone_gamma) and tone_gamma > 0):
        raise ValueError(f"tone_gamma must be positive and finite, got {tone_gamma!r}")
    return x


def linear_light(line: NDArray, tone_gamma: float = DEFAULT_TONE_GAMMA) -> NDArray[np.float64]:
    """Step 2 (Choice a): 8-bit codes back to linear light, ``(code/255)^γ``, shape as ``line``.

    Parameters
    ----------
    line : ndarray of shape (n,)
        Grey codes 0–255 along the middle line.
    tone_gamma : float
        Display gamma γ > 0 of the frame's tone curve (docs/physics.md §7b: sRGB ≈ 2.2; 1 for a
        linear frame).

    Returns
    -------
    ndarray of shape (n,)
        Relative linear light in [0, 1].
    """
    x = _check_line(line, tone_gamma)
    # docs/physics.md §7b: the ISP encodes V ≈ L^(1/γ); L = V^γ undoes it
    return np.power(np.clip(x, 0.0, 255.0) / 255.0, tone_gamma)


def _alternating_extrema(x: NDArray[np.float64], swing: float) -> list[int]:
    """Indices of alternating maxima and minima of ``x`` whose neighbours differ by ≥ ``swing``.

    A peak/valley detector with hysteresis: a running maximum is confirmed once the signal has fallen
    ``swing`` below it (likewise for minima), so noise smaller than ``swing`` never starts a stripe. The
    last running extreme is appended at the end of the line.
    """
    ext: list[int] = []
    i_hi = i_lo = 0
    seeking = 0  # 0: nothing confirmed yet, +1: seeking a maximum, −1: seeking a minimum
    for i in range(1, x.size):
        if x[i] > x[i_hi]:
            i_hi = i
        if x[i] < x[i_lo]:
            i_lo = i
        if seeking >= 0 and x[i_hi] - x[i] >= swing:
            # fallen ``swing`` below the running maximum: that maximum is a bright extreme
            ext.append(i_hi)
            seeking, i_lo = -1, i
        elif seeking <= 0 and x[i] - x[i_lo] >= swing:
            # risen ``swing`` above the running minimum: that minimum is a dark extreme
            ext.append(i_lo)
            seeking, i_hi = 1, i
    if seeking == 1:
        ext.append(i_hi)
    elif seeking == -1:
        ext.append(i_lo)
    return ext


def stripe_edges(
    line: NDArray, *, tone_gamma: float = DEFAULT_TONE_GAMMA
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Steps 2 and 4: the stripe edges of the middle line under the adaptive threshold (module doc).

    Parameters
    ----------
    line : ndarray of shape (n,)
        Grey codes 0–255 along the middle line, ordered by row.
    tone_gamma : float
        Display gamma used to go back to linear light (Choice a); 1 for a linear frame.

    Returns
    -------
    edges_row : ndarray of shape (m,)
        Edge positions (rows, fractional, increasing): where the line crosses its local threshold.
    rising : ndarray of shape (m,), bool
        True where a white stripe starts (Paper A step 4: Gray(i) > Gray(i − 1)), False where a black
        one starts.
    threshold : ndarray of shape (n,)
        The per-row threshold in linear light (step 2's binarisation is ``linear_light(line) > threshold``).
    """
    x = linear_light(line, tone_gamma)
    threshold = np.full(x.size, np.inf)
    empty = (np.zeros(0), np.zeros(0, dtype=bool), threshold)
    if x.size < 3:
        return empty
    span = float(x.max() - x.min())
    if span <= 0.0:
        return empty
    # Choice b: extremes that differ by at least HYSTERESIS_FRACTION of the line's range
    ext = _alternating_extrema(x, HYSTERESIS_FRACTION * span)
    if len(ext) < 2:
        return empty
    edges: list[float] = []
    rising: list[bool] = []
    for a, b in itertools.pairwise(ext):
        hi, lo = max(x[a], x[b]), min(x[a], x[b])
        # Choice c: half-way between this bright extreme and this dark one (linear light)
        t = lo + EDGE_LEVEL * (hi - lo)
        threshold[a : b + 1] = t
        seg = x[a : b + 1] > t
        flips = np.flatnonzero(seg[1:] != seg[:-1])
        if flips.size == 0:  # pragma: no cover - the extremes lie on both sides of t by construction
            continue
        # Choice d: linear interpolation of the crossing between rows j and j + 1; with noise the
        # signal may cross more than once near t, then the edge is the mean of the first and last crossing
        crossings = []
        for k in (int(flips[0]), int(flips[-1])):
            j = a + k
            x0, x1 = x[j], x[j + 1]
            crossings.append(j + (t - x0) / (x1 - x0))
        edges.append(0.5 * (crossings[0] + crossings[-1]))
        rising.append(bool(x[b] > x[a]))
    threshold[: ext[0]] = threshold[ext[0]]
    threshold[ext[-1] :] = threshold[ext[-1]]
    return np.asarray(edges), np.asarray(rising, dtype=bool), threshold


def line_stripes(
    line: NDArray, *, tone_gamma: float = DEFAULT_TONE_GAMMA
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The complete stripes of a middle line: widths and colours (steps 2–4 with the rim choice).

    Parameters
    ----------
    line : ndarray of shape (n,)
        Grey codes 0–255 along the middle line.
    tone_gamma : float
        Display gamma (Choice a).

    Returns
    -------
    widths_rows : ndarray of shape (k,)
        Stripe widths in rows (fractional), in row order, without the cut stripes at either end.
    white : ndarray of shape (k,), bool
        Colour of each stripe.
    """
    edges, rising, _ = stripe_edges(line, tone_gamma=tone_gamma)
    if edges.size < 2:
        return np.zeros(0), np.zeros(0, dtype=bool)
    # a stripe runs from one edge to the next; the runs before the first and after the last edge are
    # the truncated ones and are never formed
    widths = np.diff(edges)
    white = rising[:-1].copy()
    # Choice "truncated stripes": the stripe next to each truncated one may be cut by the rim as well
    k = RIM_CUT_STRIPES
    if widths.size <= 2 * k:
        return np.zeros(0), np.zeros(0, dtype=bool)
    widths, white = widths[k : widths.size - k], white[k : white.size - k]
    return balance_widths(widths, white), white


def balance_widths(
    widths_rows: NDArray, white: NDArray, *, half_window: int | None = None
) -> NDArray[np.float64]:
    """Step 2 (Choice e): remove the local threshold bias with eq. 7's W_B1 = W_W1.

    A threshold that sits below the true half-on level widens every white stripe and narrows every
    black one by the same amount b (on a linear ramp the edge moves by b/2 on each side); a saturated
    lamp middle has a large b, its dim rim none. Around each stripe, within ``half_window`` stripes on
    either side, b is estimated as half the difference between the shortest white and the shortest
    black stripe there (eq. 7: both are one slot wide), and the stripe's width is corrected by it.

    Parameters
    ----------
    widths_rows : ndarray of shape (n,)
        Stripe widths (rows), in row order.
    white : ndarray of shape (n,), bool
        Colour of each stripe.
    half_window : int, optional
        Stripes on either side used for the local estimate; default ``BALANCE_HALF_WINDOW``.

    Returns
    -------
    ndarray of shape (n,)
        Corrected widths (rows): white − b, black + b.
    """
    w = np.asarray(widths_rows, dtype=np.float64)
    c = np.asarray(white, dtype=bool)
    if w.shape != c.shape or w.ndim != 1:
        raise ValueError("widths_rows and white must be 1-D arrays of the same length")
    n = BALANCE_HALF_WINDOW if half_window is None else int(half_window)
    if n < 1:
        raise ValueError(f"half_window must be ≥ 1, got {half_window!r}")
    out = w.copy()
    for i in range(w.size):
        lo, hi = max(0, i - n), min(w.size, i + n + 1)
        ww, cc = w[lo:hi], c[lo:hi]
        if not (cc.any() and (~cc).any()):
            continue
        # eq. 7, W_W1 = W_B1: the local bias is half the gap between the shortest white and black
        bias = 0.5 * (float(ww[cc].min()) - float(ww[~cc].min()))
        out[i] = w[i] - bias if c[i] else w[i] + bias
    return out


def decode_fwr(
    blob: LedBlob, *, ids: Iterable[int] | None = None, tone_gamma: float = DEFAULT_TONE_GAMMA
) -> BeaconReading:
    """Decode Paper A's 8-bit beacon with the fringe-width-ratio method (module docstring).

    Parameters
    ----------
    blob : LedBlob
        The lamp (stripes horizontal).
    ids : iterable of int, optional
        Ids the single-header code table (step 6-2) is built for; default all 0–255. The two-header
        path (6-1) decodes any id.
    tone_gamma : float
        Display gamma of the frame's tone curve, used by step 2's threshold (Choice a). The default 2.2
        suits phone (sRGB) frames and decodes linear frames as well; pass 1 for a frame known to be
        linear.

    Returns
    -------
    BeaconReading
        Scheme "manchester"; ``value`` the id or None with ``reason``. Confidence is 1 on success
        (the paper's decision has no soft measure), 0 on failure.

    Raises
    ------
    ValueError
        If ``blob`` is not an LedBlob, an id is outside 0–255 or ``tone_gamma`` is not positive.
    """
    id_tuple = tuple(range(256)) if ids is None else tuple(sorted({int(i) for i in ids}))
    if any(not 0 <= i <= 255 for i in id_tuple):
        raise ValueError("ids must be within 0–255")
    # step 3: the middle line (grey = 0.299 R + 0.587 G + 0.114 B for colour crops)
    line = middle_line_profile(blob)
    if line.size < 2:
        return BeaconReading(SCHEME, None, 0.0, "blob too small: no middle line")
    # steps 2 and 4: adaptive threshold along the line, stripe edges, complete stripes
    widths, white = line_stripes(line, tone_gamma=tone_gamma)
    white_idx = np.flatnonzero(white)
    black_idx = np.flatnonzero(~white)
    if white_idx.size < 1 or black_idx.size < 1:
        return BeaconReading(SCHEME, None, 0.0, "too few complete stripes")
    # step 7's references: the shortest stripe of each colour on the line
    min_white = float(widths[white_idx].min())
    min_black = float(widths[black_idx].min())
    if min_white <= 0.0 or min_black <= 0.0:
        return BeaconReading(SCHEME, None, 0.0, "a stripe has no width left after the local balance")
    classes = classify_stripes(widths, white, min_white, min_black)

    order = white_idx[np.argsort(-widths[white_idx], kind="stable")]
    longest = int(order[0])
    # step 5: second-longest white > 90 % of the longest → two headers
    if order.size >= 2 and widths[order[1]] > TWO_HEADER_RATIO * widths[longest]:
        # Choice: a tall blob can hold three or more headers; the second header is then the one of
        # those passing the 90 % test that lies nearest the longest (the two longest may be apart)
        headers = [int(i) for i in order if widths[i] > TWO_HEADER_RATIO * widths[longest] and i != longest]
        partner = min(headers, key=lambda i: abs(i - longest))
        first, second = sorted((longest, partner))
        return _decode_between_headers(classes, first, second)
    return _decode_single_header(classes, longest, id_tuple)


def _decode_between_headers(classes: list[str], first: int, second: int) -> BeaconReading:
    """Step 6-1 (with steps 7–8): stripes strictly between the two headers → slots → id."""
    slots: list[int] = []
    for cls in classes[first + 1 : second]:
        if cls == "W5":
            return BeaconReading(SCHEME, None, 0.0, "a third header-wide stripe between the headers")
        slots.extend([1 if cls[0] == "W" else 0] * CLASS_SLOTS[cls])
    # the header stripe holds 22 − len(slots) slots: 5, or 6 when the first data slot is high (Choice)
    header_slots = manchester.PAPER_A_SLOT_COUNT - len(slots)
    if header_slots == manchester.HEADER_SLOTS + 1:
        slots = [1] + slots
    elif header_slots != manchester.HEADER_SLOTS:
        return BeaconReading(
            SCHEME, None, 0.0, f"{len(slots)} slots between the headers, a period needs 17 (or 16)"
        )
    period = np.asarray([1] * manchester.HEADER_SLOTS + slots, dtype=np.int8)
    value = manchester.paper_a_decode_slots(period)
    if value is None:
        return BeaconReading(
            SCHEME, None, 0.0, "stripes between the headers are not a valid Manchester period"
        )
    return BeaconReading(SCHEME, value, 1.0)


def _decode_single_header(classes: list[str], header: int, ids: tuple[int, ...]) -> BeaconReading:
    """Step 6-2 (with steps 7–8): the 16-stripe window around the header, looked up in its table."""
    if classes[header] != "W5":
        return BeaconReading(SCHEME, None, 0.0, "no header: the longest white stripe is not W5")
    lo, hi = header - WINDOW_BEFORE, header + WINDOW_AFTER
    if lo < 0 or hi >= len(classes):
        return BeaconReading(
            SCHEME, None, 0.0, "one header, but fewer than 7 stripes before or 8 after it on the line"
        )
    window = tuple(classes[lo : hi + 1])
    table = single_header_code_table(ids)
    if window not in table:
        return BeaconReading(SCHEME, None, 0.0, "16-stripe window matches no entry of the code table")
    value = table[window]
    if value is None:
        return BeaconReading(SCHEME, None, 0.0, "16-stripe window is shared by several ids")
    return BeaconReading(SCHEME, value, 1.0)
