"""The hard-threshold stripe decoder Paper A compares against ("Liu [12]", DIMLOC).

Paper A (Liu et al., JEIT 2022) §2.2 and Fig. 3 describe the existing decoder: the header is the
widest bright stripe; its width gives the unit bit width (header = 5 units); every other stripe is
judged against that unit with fixed (hard) width thresholds, after a hand-set grey threshold has told
bright pixels from dark ones. Paper A blames exactly those two hard thresholds for its failures under
blur and changing light (§3.2 (1), §6.2). It also notes that this decoder needs the full period
*after* the header (§3.2 (2)): with only one header and the period cut by the blob edge it fails and a
new frame must be taken.

Implementation choices (the paper gives no numbers for [12]'s thresholds):

* grey threshold: a fixed ``grey_threshold`` (default 128 of 255) on the middle line;
* unit width u = W_header / 5; a stripe of width w is the nearest n of {1, 2} units (dark) or
  {1, 2, 5, 6} (bright; 6 = header merged with a leading data slot) if |w/u − n| ≤ ``width_tolerance``
  — with the default 0.5 these are fixed width thresholds at 1.5 u, 2.5 u, 3.5 u, 5.5 u, 6.5 u — and
  anything else fails the decode;
* the slots after the header are read until 22 slots (one period) are complete; fewer → failure.

Realism (phone tone curve, peaked diffuser lamps): Paper A gives [12] a hand-set grey threshold and
hard width thresholds and blames exactly them for its failures under changing light (§3.2 (1), §6.2),
so none of the FWR decoder's adaptive treatment (linear light, envelope-following threshold, sub-row
edges) is given to this baseline. On sRGB frames the fixed grey level 128 is only ≈ 22 % of full scale
in linear light, the dark stripes shrink far below a unit and the hard thresholds reject them: the
baseline reads almost nothing there, which is the paper's point (measured in
tests/algorithms/camera/test_decode_classic.py).
"""

from __future__ import annotations

import numpy as np

from app.algorithms.beacons import manchester
from app.algorithms.camera.results import BeaconReading, LedBlob
from app.algorithms.camera.stripes import binarise_profile, complete_runs, middle_line_profile, run_lengths

SCHEME = "manchester"


def decode_classic(
    blob: LedBlob,
    *,
    grey_threshold: float = 128.0,
    width_tolerance: float = 0.5,
) -> BeaconReading:
    """Decode Paper A's 8-bit beacon with the classic widest-stripe / hard-threshold method.

    Parameters
    ----------
    blob : LedBlob
        The lamp (stripes horizontal).
    grey_threshold : float
        Hard grey threshold (0–255) between dark and bright pixels on the middle line.
    width_tolerance : float
        Largest accepted |w/u − n| for a stripe of n units (u = header width / 5), in (0, 0.5].

    Returns
    -------
    BeaconReading
        ``value`` is the id (0–255), or None with ``reason``; confidence 1 on success (the method
        has no soft measure), 0 on failure.

    Raises
    ------
    ValueError
        If ``blob`` is not an LedBlob or a parameter is out of range.
    """
    if not 0.0 < width_tolerance <= 0.5:
        raise ValueError(f"width_tolerance must be in (0, 0.5], got {width_tolerance}")
    if not 0.0 <= grey_threshold <= 255.0:
        raise ValueError(f"grey_threshold must be within 0–255, got {grey_threshold}")
    line = middle_line_profile(blob)
    if line.size < 2:
        return BeaconReading(SCHEME, None, 0.0, "blob too small: no middle line")
    runs = complete_runs(run_lengths(binarise_profile(line, threshold=grey_threshold)))
    if not runs.white.any():
        return BeaconReading(SCHEME, None, 0.0, "no complete bright stripe")
    white_idx = np.flatnonzero(runs.white)
    # Liu [12]: the header is the widest bright stripe
    header = int(white_idx[np.argmax(runs.width_rows[white_idx])])
    # Liu [12]: unit bit width = header width / 5 (Paper A Table 2: header = 5 slots)
    unit_rows = runs.width_rows[header] / manchester.HEADER_SLOTS
    if unit_rows < 1.0:
        return BeaconReading(SCHEME, None, 0.0, "stripes narrower than a row")
    allowed = {True: (1, 2, 5, 6), False: (1, 2)}
    slots: list[int] = []
    # the header, then the stripes after it, until one period of 22 slots is read
    for i in range(header, len(runs)):
        ratio = runs.width_rows[i] / unit_rows
        white = bool(runs.white[i])
        n = min(allowed[white], key=lambda k: abs(ratio - k))
        # hard width threshold: |w/u − n| ≤ tolerance
        if abs(ratio - n) > width_tolerance:
            return BeaconReading(
                SCHEME, None, 0.0, f"stripe {i} is {ratio:.2f} units wide, outside the hard thresholds"
            )
        if i == header and n not in (5, 6):
            return BeaconReading(SCHEME, None, 0.0, "widest bright stripe is not 5 units: no header")
        slots.extend([int(white)] * n)
        if len(slots) >= manchester.PAPER_A_SLOT_COUNT:
            break
    if len(slots) < manchester.PAPER_A_SLOT_COUNT:
        return BeaconReading(SCHEME, None, 0.0, "period after the header is cut by the blob edge")
    if len(slots) > manchester.PAPER_A_SLOT_COUNT:
        # the tail (low) is always followed by the next header (high): a period ends on a stripe edge
        return BeaconReading(SCHEME, None, 0.0, "period does not end on a stripe edge")
    period = np.asarray(slots, dtype=np.int8)
    value = manchester.paper_a_decode_slots(period)
    if value is None:
        return BeaconReading(SCHEME, None, 0.0, "slots are not a valid Manchester period")
    return BeaconReading(SCHEME, value, 1.0)
