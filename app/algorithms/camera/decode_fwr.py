"""Paper A's fringe-width-ratio (FWR) decoder (Liu et al., JEIT 2022, §3.1 steps 1–8).

Steps as implemented (stripes horizontal, so the paper's "column i" is our row i):

1. the sub-image of one lamp is the :class:`LedBlob` crop (detection does step 1);
2. the sub-image is binarised — Otsu over the whole crop (the paper only says "binarise", with no
   hand-set grey threshold afterwards, §3.2 (1));
3. the middle line across the stripes is taken (the crop's middle column, from the first to the last
   lamp pixel on it); colour input is turned to grey with Gray = 0.299 R + 0.587 G + 0.114 B (the paper
   prints 0.144, a typo);
4. a rise Gray(i) > Gray(i−1) starts a white stripe, a fall a black one (run lengths);
5. if the second-longest white stripe is longer than 90 % of the longest, two headers are in view
   (step 6-1), otherwise one (step 6-2);
6-1. the stripes strictly between the two headers are decoded;
6-2. the 16 stripes from the 7th before the header to the 8th after it are decoded and looked up in a
     code table of their own (built here from the beacon format for every candidate id);
7. each stripe is classified against the shortest stripe of its colour: black > 1.65× → B2, else B1;
   white > 3× → W5, 1.6×–3× → W2, else W1;
8. repeat to the end of the interval.

Where the paper is ambiguous, this module chooses (each choice is marked "Choice" below):

* **Truncated stripes.** The first and last stripe on the line are cut by the lamp's edge; the paper
  does not say what to do with them. They are dropped before steps 5–7 (their widths are only lower
  bounds and would become the "shortest stripe" of step 7).
* **"Shortest stripe of the same colour"** is taken over all complete stripes on the line, not just the
  decoding interval (the paper says "in the sub-image").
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
fails; likewise for blacks. Step 5 also needs a complete header on the line.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

import numpy as np

from app.algorithms.beacons import manchester
from app.algorithms.camera.results import BeaconReading, LedBlob
from app.algorithms.camera.stripes import (
    complete_runs,
    cyclic_runs_from_slots,
    middle_line_profile,
    run_lengths,
)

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


def classify_stripes(widths: np.ndarray, white: np.ndarray, min_white: float, min_black: float) -> list[str]:
    """Paper A step 7: stripe classes by width ratio to the shortest stripe of the same colour.

    Parameters
    ----------
    widths : ndarray of shape (n,)
        Stripe widths (rows).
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


def decode_fwr(blob: LedBlob, *, ids: Iterable[int] | None = None) -> BeaconReading:
    """Decode Paper A's 8-bit beacon with the fringe-width-ratio method (module docstring).

    Parameters
    ----------
    blob : LedBlob
        The lamp (stripes horizontal).
    ids : iterable of int, optional
        Ids the single-header code table (step 6-2) is built for; default all 0–255. The two-header
        path (6-1) decodes any id.

    Returns
    -------
    BeaconReading
        Scheme "manchester"; ``value`` the id or None with ``reason``. Confidence is 1 on success
        (the paper's decision has no soft measure), 0 on failure.

    Raises
    ------
    ValueError
        If ``blob`` is not an LedBlob or an id is outside 0–255.
    """
    id_tuple = tuple(range(256)) if ids is None else tuple(sorted({int(i) for i in ids}))
    if any(not 0 <= i <= 255 for i in id_tuple):
        raise ValueError("ids must be within 0–255")
    # steps 2–3: binarise the sub-image, then take the middle line
    line = middle_line_profile(blob, binarise_first=True)
    if line.size < 2:
        return BeaconReading(SCHEME, None, 0.0, "blob too small: no middle line")
    # step 4: rises start white stripes, falls black ones. Choice: drop the two edge-cut stripes.
    runs = complete_runs(run_lengths(line > 127.5))
    white_idx = np.flatnonzero(runs.white)
    black_idx = np.flatnonzero(~runs.white)
    if white_idx.size < 1 or black_idx.size < 1:
        return BeaconReading(SCHEME, None, 0.0, "too few complete stripes")
    widths = runs.width_rows.astype(float)
    min_white = float(widths[white_idx].min())
    min_black = float(widths[black_idx].min())
    classes = classify_stripes(widths, runs.white, min_white, min_black)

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
