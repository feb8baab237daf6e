"""Find the lamps in a rolling-shutter frame and measure each one (centre, diameter, circularity).

A beaconing lamp does not image as a bright disc but as a disc cut by dark horizontal stripes (the
LED is off while those rows expose), so a plain threshold breaks it into bars; behind a diffuser it is
also *peaked*: its stripes fall from saturation at the centre to a few per cent at the rim. The detector

1. converts to grey and, for speed, area-downscales the frame by an integer factor;
2. thresholds twice (hysteresis): a **seed** level (Otsu, floored by ``min_grey`` and by the
   background median + :data:`MIN_CONTRAST_GREY`, so a dark, noisy or evenly lit frame yields nothing)
   that a lamp's bright core must reach, and a **rim** level just above the background (median +
   max(:data:`MIN_RIM_CONTRAST_GREY`, :data:`RIM_NOISE_SIGMAS` × the background's robust σ)) that
   takes in a lamp's dim stripes — the whole lamp, not only its core;
3. closes the stripe gaps with a *vertical* morphological closing as long as the longest dark run the
   venue's beacons can make (``max_dark_rows``, from the codebook and the row time; measured from the
   frame's own stripe gaps when not given, :func:`estimate_stripe_gap_px`), so lamps one above the other
   never close into one; a closed region that still holds two lamps shows a waist in its row widths
   and is split there (:func:`_split_rows`);
4. keeps the regions holding a seed pixel, refines each at full resolution in its own window, takes
   its convex hull (a dark stripe leaves notches where a column's lit span starts inside it; a lamp is
   convex; a region much less solid than its hull is dropped) and measures:

   * **centre and diameter** (ours): an ellipse fitted (``cv2.fitEllipseDirect``) through the left and
     right edges of the lamp's fully lit rows. Those edges lie on the lamp's outline whichever rows a
     dark stripe hides, so the centre is not pulled off by a dark rim row, and the outline tells when
     the lamp reaches past the frame edge (``cut_by_edge``) even where the edge rows are dark;
     diameter = the ellipse's major axis (the axis perspective does not foreshorten);
   * circularity α = 4πS/L² (Paper B, Sun et al. OPE 2020, §2.2 eq. 1), S the hull's area and L its
     perimeter;
   * weighted centre O = α·O1 + (1 − α)·O2 (Paper B eq. 1), O1 the hull's centroid and O2 the centre
     of the ellipse fitted to the hull;
5. drops regions with α outside (α_min, 1] (Paper B: α ∈ (0.4, 1.0)), too concave or smaller than
   ``min_diameter_px``, and keeps the ``max_leds`` largest; every dropped region is reported with its
   reason (:class:`Detection`), so "not detected" can be told from "not in view".

Pixel convention: (u, v) = (column, row), pixel centres at integers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from app.algorithms.camera.results import DroppedCandidate, LedBlob
from app.algorithms.camera.stripes import to_grey_u8

#: Paper B §2.2: α ∈ (0.4, 1.0) for a lamp; below that the blob is not a lamp
DEFAULT_MIN_CIRCULARITY = 0.4


def estimate_stripe_gap_px(
    binary: NDArray[np.bool_], *, percentile: float = 99.0, max_gap_px: int = 256, max_columns: int = 256
) -> int:
    """Length of the dark stripe gaps inside bright regions, in rows.

    For every column, the dark runs that have a bright pixel both above and below them are measured;
    the ``percentile``-th percentile of their lengths (weighted by occurrence) is returned. Gaps
    between two *different* lamps are rare (few columns) and long, so a high percentile still skips
    them, while every stripe gap of a striped lamp (many columns) is counted.

    Parameters
    ----------
    binary : ndarray of shape (H, W), bool
        Thresholded frame, True = bright.
    percentile : float
        In (0, 100].
    max_gap_px : int
        Runs longer than this are ignored outright (they separate lamps).
    max_columns : int
        At most this many (evenly spaced) lit columns are examined, for speed.

    Returns
    -------
    int
        Gap length in rows, 0 if there are no internal dark runs.
    """
    b = np.asarray(binary, dtype=bool)
    if b.ndim != 2:
        raise ValueError(f"binary must be 2-D, got shape {b.shape}")
    cols = np.flatnonzero(b.any(axis=0))
    if cols.size == 0:
        return 0
    if cols.size > max_columns:
        cols = cols[:: math.ceil(cols.size / max_columns)]
    rows = np.flatnonzero(b.any(axis=1))
    sub = b[rows[0] : rows[-1] + 1][:, cols].astype(np.int8)
    # transitions along v: +1 bright→dark (a gap starts), −1 dark→bright (a gap ends)
    d = sub[:-1] - sub[1:]
    starts_r, starts_c = np.nonzero(d == 1)
    ends_r, ends_c = np.nonzero(d == -1)
    if starts_r.size == 0 or ends_r.size == 0:
        return 0
    # order by (column, row) so each start pairs with the next end in the same column
    s_order = np.lexsort((starts_r, starts_c))
    e_order = np.lexsort((ends_r, ends_c))
    sr, sc = starts_r[s_order], starts_c[s_order]
    er, ec = ends_r[e_order], ends_c[e_order]
    # for each start, the first end in the same column below it
    key_s = sc.astype(np.int64) * (sub.shape[0] + 1) + sr
    key_e = ec.astype(np.int64) * (sub.shape[0] + 1) + er
    idx = np.searchsorted(key_e, key_s, side="right")
    valid = idx < key_e.size
    idx = idx[valid]
    same_col = ec[idx] == sc[valid]
    lengths = (er[idx] - sr[valid])[same_col]
    lengths = lengths[(lengths > 0) & (lengths <= max_gap_px)]
    if lengths.size == 0:
        return 0
    return math.ceil(np.percentile(lengths, percentile))


def _close_vertical(binary_u8: NDArray[np.uint8], gap_px: int) -> NDArray[np.uint8]:
    """Morphological closing with a (2·gap+1)×1 vertical line: bridges dark gaps ≤ 2·gap rows."""
    if gap_px <= 0:
        return binary_u8
    kernel = np.ones((2 * gap_px + 1, 1), np.uint8)
    # pad so that dilation does not leak across the frame border and erosion does not eat the edge
    padded = cv2.copyMakeBorder(binary_u8, gap_px, gap_px, 0, 0, cv2.BORDER_CONSTANT, value=0)
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return cast("NDArray[np.uint8]", closed[gap_px:-gap_px])  # morphology keeps the uint8 depth


#: a lamp's bright core stands at least this far (grey levels) above the frame's median (the ceiling)
MIN_CONTRAST_GREY = 40.0
#: a lamp's dim rim stripes stand at least this far above the background …
MIN_RIM_CONTRAST_GREY = 12.0
#: … and at least this many robust σ of the background's pixel noise (a 6-σ level is crossed by noise in
#: about 1 pixel in 10⁹, so the rim level admits no noise pixels of its own)
RIM_NOISE_SIGMAS = 6.0
#: a region whose row width falls below this fraction of the widest row on both sides holds two lamps
WAIST_FRACTION = 0.5
#: rows whose mean brightness is below this fraction of the brightest row are partly lit (the exposure
#: straddles an on/off edge): their edges lie inside the outline and are not fitted
FULLY_LIT_FRACTION = 0.6
#: fewest fully lit rows through whose edges an outline ellipse is fitted (else the hull's ellipse is used)
MIN_FIT_ROWS = 4
#: the outline reaching this close (px) to the frame edge makes a lamp cut by it
EDGE_MARGIN_PX = 1.0


@dataclass(frozen=True)
class Detection:
    """Lamps found in a frame (largest first) and the bright regions considered and dropped (with why)."""

    lamps: tuple[LedBlob, ...]
    dropped: tuple[DroppedCandidate, ...]


@dataclass(frozen=True)
class _Levels:
    seed: float  #: a lamp's core reaches this grey level
    rim: float  #: a lamp's pixels (dim rim stripes included) exceed this grey level


def _levels(
    grey: NDArray[np.uint8], small: NDArray[np.uint8], min_grey: float, threshold: float | None
) -> _Levels:
    if threshold is not None:
        return _Levels(float(threshold), float(threshold))
    otsu, _ = cv2.threshold(small, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    step_v, step_u = max(1, grey.shape[0] // 64), max(1, grey.shape[1] // 64)
    sample = grey[::step_v, ::step_u].astype(np.float64)
    background = float(np.median(sample))
    # robust σ of the background: 1.4826 × the median absolute deviation (Gaussian-consistent); the
    # lamps are a small fraction of the sampled pixels and barely move the median
    sigma = max(1.0, 1.4826 * float(np.median(np.abs(sample - background))))
    # Otsu splits even a featureless noise frame or a textured, evenly lit ceiling; the absolute floor
    # and the contrast floor above the median background keep such a frame empty
    seed = max(float(otsu), float(min_grey), background + MIN_CONTRAST_GREY)
    rim = min(seed, background + max(MIN_RIM_CONTRAST_GREY, RIM_NOISE_SIGMAS * sigma))
    return _Levels(seed, rim)


def detect_leds(
    image: NDArray,
    *,
    min_diameter_px: float = 6.0,
    max_leds: int = 64,
    min_circularity: float = DEFAULT_MIN_CIRCULARITY,
    min_solidity: float = 0.6,
    min_grey: float = 40.0,
    threshold: float | None = None,
    downscale: int | None = None,
    stripe_gap_px: int | None = None,
    margin_px: int = 2,
) -> list[LedBlob]:
    """The lamps of :func:`detect_lamps` (largest first), without the dropped regions."""
    return list(
        detect_lamps(
            image, min_diameter_px=min_diameter_px, max_leds=max_leds, min_circularity=min_circularity,
            min_solidity=min_solidity, min_grey=min_grey, threshold=threshold, downscale=downscale,
            max_dark_rows=stripe_gap_px, margin_px=margin_px,
        ).lamps
    )  # fmt: skip


def detect_lamps(
    image: NDArray,
    *,
    max_dark_rows: int | None = None,
    min_diameter_px: float = 6.0,
    max_leds: int = 64,
    min_circularity: float = DEFAULT_MIN_CIRCULARITY,
    min_solidity: float = 0.6,
    min_grey: float = 40.0,
    threshold: float | None = None,
    downscale: int | None = None,
    margin_px: int = 2,
) -> Detection:
    """Detect beaconing lamps (striped bright discs, dim rims included) in a frame.

    Parameters
    ----------
    image : ndarray of shape (H, W) uint8 grey, or (H, W, 3) uint8 BGR
        The frame, stripes horizontal (brightness varying along rows v).
    max_dark_rows : int, optional
        Longest dark run (rows, full resolution) inside a lamp: the longest off-time of the venue's beacons
        divided by the row time. Gaps up to it are closed, longer ones separate lamps. Default: measured
        from the frame (:func:`estimate_stripe_gap_px`), which two lamps one above the other can fool.
    min_diameter_px : float
        Smallest lamp diameter (px, full resolution) to report.
    max_leds : int
        At most this many lamps are returned (the largest by area), ≥ 1.
    min_circularity : float
        Paper B eq. 1 gate: keep α = 4πS/L² in (min_circularity, 1].
    min_solidity : float
        Keep regions whose closed outline fills at least this fraction of its convex hull (a striped disc
        ≈ 0.95, an off-axis lamp's uneven bars ≈ 0.75; an L-shaped reflection much less).
    min_grey : float
        Floor (grey levels) under the seed level; a frame with nothing brighter has no lamp.
    threshold : float, optional
        One fixed grey threshold for seed and rim instead of the measured levels.
    downscale : int, optional
        Integer area-downscale factor for the candidate search; default chosen from
        ``min_diameter_px`` (a smallest lamp still spans ≥ 3 px) and the frame size (≤ 4).
    margin_px : int
        Extra pixels around each lamp's bounding box in its crop.

    Returns
    -------
    Detection
        ``lamps`` sorted by decreasing area, ``dropped`` the seeded regions that are not lamps.

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D grey or 3-channel image, or a parameter is out of range.
    """
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3) or arr.size == 0:
        raise ValueError(f"image must be (H, W) grey or (H, W, 3) BGR, got shape {arr.shape}")
    if not min_diameter_px > 0:
        raise ValueError(f"min_diameter_px must be positive, got {min_diameter_px}")
    if int(max_leds) < 1:
        raise ValueError(f"max_leds must be ≥ 1, got {max_leds}")
    if not 0.0 <= min_circularity < 1.0:
        raise ValueError(f"min_circularity must be in [0, 1), got {min_circularity}")
    if margin_px < 0:
        raise ValueError(f"margin_px must be ≥ 0, got {margin_px}")
    if max_dark_rows is not None and max_dark_rows < 0:
        raise ValueError(f"max_dark_rows must be ≥ 0, got {max_dark_rows}")
    grey = to_grey_u8(arr)
    H, W = grey.shape
    empty = Detection((), ())

    if downscale is None:
        downscale = int(max(1, min(4, min_diameter_px // 3, min(H, W) // 64)))
    if int(downscale) < 1:
        raise ValueError(f"downscale must be ≥ 1, got {downscale}")
    f = int(downscale)
    # resizing keeps the uint8 depth
    small = (
        grey
        if f == 1
        else cast("NDArray[np.uint8]", cv2.resize(grey, (W // f, H // f), interpolation=cv2.INTER_AREA))
    )
    if small.size == 0:
        return empty
    levels = _levels(grey, small, min_grey, threshold)
    small_seed = small > levels.seed
    if not small_seed.any():
        return empty
    small_rim = (small > levels.rim).astype(np.uint8)
    if max_dark_rows is None:
        gap_small = estimate_stripe_gap_px(small_seed)
        gap_full = gap_small * f + f  # rows; + f for the sub-sampling uncertainty
    else:
        gap_full = int(max_dark_rows)
        gap_small = math.ceil(gap_full / f)
    closed_small = _close_vertical(small_rim, (gap_small + 1) // 2 + 1)
    candidates, _ = cv2.findContours(closed_small, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    rects = [cv2.boundingRect(c) for c in candidates]
    # largest regions first, so a lamp claims its pixels before a fragment of it does
    order = sorted(range(len(rects)), key=lambda i: -rects[i][2] * rects[i][3])

    half_gap_full = (gap_full + 1) // 2 + 1
    pad = margin_px + half_gap_full + f
    lamps: list[tuple[float, LedBlob]] = []
    dropped: list[DroppedCandidate] = []
    claimed: list[LedBlob] = []  # lamps found so far: their pixels are not another lamp's
    for i in order:
        x, y, w, h = rects[i]
        if max(w, h) * f < 0.5 * min_diameter_px:  # generous at low resolution (closing, averaging)
            continue
        if not small_seed[y : y + h, x : x + w].any():
            continue  # no bright core anywhere near: not a lamp candidate
        u0, v0 = max(0, x * f - pad), max(0, y * f - pad)
        u1, v1 = min(W, (x + w) * f + pad), min(H, (y + h) * f + pad)
        window = grey[v0:v1, u0:u1]
        lit = window > levels.rim
        for other in claimed:
            _unclaim(lit, (u0, v0), other)
        closed = _close_vertical(lit.astype(np.uint8), half_gap_full)
        contours, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            cx, cy, cw, ch = cv2.boundingRect(contour)
            if max(cw, ch) < 0.5 * min_diameter_px:
                continue
            crop = (slice(cy, cy + ch), slice(cx, cx + cw))
            if not (window[crop] > levels.seed).any():
                continue  # a dim fragment without a bright core: not a lamp candidate
            region = np.zeros((ch, cw), np.uint8)
            cv2.drawContours(region, [contour], -1, 1, thickness=cv2.FILLED, offset=(-cx, -cy))
            region_b = region.astype(bool)
            for part in _split_rows(region_b, min_diameter_px):
                outcome = _measure(
                    grey, window[crop], lit[crop] & part, part, (u0 + cx, v0 + cy), min_diameter_px,
                    min_circularity, margin_px, min_solidity,
                )  # fmt: skip
                if isinstance(outcome, DroppedCandidate):
                    dropped.append(outcome)
                    continue
                area, blob = outcome
                claimed.append(blob)
                lamps.append((area, blob))
    lamps.sort(key=lambda ab: -ab[0])
    for _, blob in lamps[int(max_leds) :]:
        dropped.append(
            DroppedCandidate(
                blob.centre_u_px,
                blob.centre_v_px,
                blob.bbox,
                f"more than {int(max_leds)} lamps in the frame: only the largest are kept",
            )
        )
    return Detection(tuple(b for _, b in lamps[: int(max_leds)]), tuple(dropped))


def _unclaim(lit: NDArray[np.bool_], offset: tuple[int, int], lamp: LedBlob) -> None:
    """Clear, in a window at ``offset`` (u, v), the pixels of a lamp already found (in place)."""
    bu, bv, bw, bh = lamp.bbox
    wu, wv = offset
    u0, v0 = max(bu, wu), max(bv, wv)
    u1, v1 = min(bu + bw, wu + lit.shape[1]), min(bv + bh, wv + lit.shape[0])
    if u1 > u0 and v1 > v0:
        lit[v0 - wv : v1 - wv, u0 - wu : u1 - wu] &= ~lamp.mask[v0 - bv : v1 - bv, u0 - bu : u1 - bu]


def _split_rows(region: NDArray[np.bool_], min_diameter_px: float) -> list[NDArray[np.bool_]]:
    """Split a closed region that holds lamps one above the other at the waists of its row widths.

    A lamp's row widths rise and fall once (a disc's chords); two lamps closed into one region show a
    waist: a row narrower than :data:`WAIST_FRACTION` of the widest row both above and below it, with
    both parts at least ``min_diameter_px`` tall. Splitting is repeated on each part.
    """
    parts: list[NDArray[np.bool_]] = []
    stack = [region]
    while stack:
        part = stack.pop()
        widths = part.sum(axis=1).astype(np.float64)
        rows = np.flatnonzero(widths)
        if rows.size < 2 * min_diameter_px:
            parts.append(part)
            continue
        r0, r1 = int(rows[0]), int(rows[-1]) + 1
        w = np.convolve(widths[r0:r1], np.ones(3) / 3.0, mode="same")  # 3-row mean against pixel jitter
        above = np.maximum.accumulate(w)
        below = np.maximum.accumulate(w[::-1])[::-1]
        ratio = w / np.maximum(np.minimum(above, below), 1e-9)
        lo = math.ceil(min_diameter_px)
        inner = ratio[lo : w.size - lo]
        if inner.size == 0 or float(inner.min()) >= WAIST_FRACTION:
            parts.append(part)
            continue
        cut = r0 + lo + int(np.argmin(inner))
        top, bottom = part.copy(), part.copy()
        top[cut:] = False
        bottom[: cut + 1] = False
        stack.extend([top, bottom])
    return parts


def _outline_ellipse(
    lit: NDArray[np.bool_], window: NDArray[np.uint8]
) -> tuple[tuple[float, float], tuple[float, float], float] | None:
    """Ellipse through the left/right edges of the fully lit rows (window coordinates), or None.

    Each lit row's leftmost and rightmost lit pixels bound its chord; the outline passes half a pixel
    outside their centres. Rows whose mean brightness is below :data:`FULLY_LIT_FRACTION` of the
    brightest row's are left out (their exposure straddles an on/off edge and their chord is short).
    """
    counts = lit.sum(axis=1)
    rows = np.flatnonzero(counts >= 2)
    if rows.size < MIN_FIT_ROWS:
        return None
    sums = np.where(lit[rows], window[rows].astype(np.float64), 0.0).sum(axis=1)
    means = sums / counts[rows]
    full = rows[means >= FULLY_LIT_FRACTION * float(means.max())]
    if full.size < MIN_FIT_ROWS:
        return None
    sub = lit[full]
    left_lit = np.argmax(sub, axis=1)
    right_lit = sub.shape[1] - 1 - np.argmax(sub[:, ::-1], axis=1)
    grey_rows = window[full].astype(np.float64)
    left = _step_edge(grey_rows, left_lit, -1)
    right = _step_edge(grey_rows, right_lit, +1)
    v = full.astype(np.float64)
    points = np.concatenate([np.stack([left, v], axis=1), np.stack([right, v], axis=1)]).astype(np.float32)
    try:
        (cu, cv_), (ax1, ax2), angle = cv2.fitEllipseDirect(points)
    except cv2.error:
        return None
    if not all(math.isfinite(x) for x in (cu, cv_, ax1, ax2, angle)) or min(ax1, ax2) <= 1.0:
        return None
    return (float(cu), float(cv_)), (float(ax1), float(ax2)), float(angle)


#: pixels inside the first lit pixel over which a row's outermost brightness step is read (its top = the
#: brightest of them): the rim level lies up to ~3 σ of the optical blur outside the edge and the step
#: takes ~3 σ to rise, σ ≤ 2 px for a focused phone camera (docs/physics.md §1.5: 0.5–2 px)
STEP_INSIDE_PX = 8
#: pixels outside the first lit pixel at which the local background is read
STEP_OUTSIDE_PX = 3


def _step_edge(
    rows_grey: NDArray[np.float64], first_lit: NDArray[np.intp], outward: int
) -> NDArray[np.float64]:
    """Sub-pixel position of each row's outermost brightness step (its half-height crossing).

    The rim level marks where a row's light starts, a blur tail beyond the lamp's true edge. The edge
    of a lamp is its *outermost step*: from the local background (``STEP_OUTSIDE_PX`` outside the first
    lit pixel) up to the level ``STEP_INSIDE_PX`` inside it — a flat lamp's plateau, or a diffuser's
    dim rim, which ends in a step at the lampshade. For a step blurred by a symmetric PSF the edge is
    where the row crosses half that height; it is found by linear interpolation between the pixels
    that bracket it. ``outward`` is −1 for left edges (outside = lower u), +1 for right edges.

    Returns
    -------
    ndarray of shape (n,)
        Edge positions (u, window pixels; pixel centres at integers).
    """
    n, width = rows_grey.shape
    r = np.arange(n)
    # offsets from outside (−STEP_OUTSIDE_PX) to inside (+STEP_INSIDE_PX), along the inward direction
    steps = np.arange(-STEP_OUTSIDE_PX, STEP_INSIDE_PX + 1)
    cols = np.clip(first_lit[:, None] - outward * steps[None, :], 0, width - 1)
    values = rows_grey[r[:, None], cols]  # (n, k) from outside to inside
    outside = values[:, 0]
    inside = values[:, STEP_OUTSIDE_PX:].max(axis=1)
    level = 0.5 * (outside + inside)
    # first sample (going inward) at or above the half level; bracket it with the one before
    above = values >= level[:, None]
    k = np.argmax(above, axis=1)
    k = np.clip(k, 1, steps.size - 1)
    lo, hi = values[r, k - 1], values[r, k]
    frac = np.where(hi > lo, (level - lo) / np.where(hi > lo, hi - lo, 1.0), 0.5)
    offset = steps[k - 1] + np.clip(frac, 0.0, 1.0)  # inward offset of the crossing from first_lit
    return first_lit.astype(np.float64) - outward * offset


def _ellipse_half_extent(axes: tuple[float, float], angle_deg: float) -> tuple[float, float]:
    """Half-widths along u and v of an ellipse with full axes ``axes`` turned by ``angle_deg``."""
    a, b = 0.5 * axes[0], 0.5 * axes[1]
    t = math.radians(angle_deg)
    # extent of a rotated ellipse: √(a² cos²θ + b² sin²θ) along u, √(a² sin²θ + b² cos²θ) along v
    return math.hypot(a * math.cos(t), b * math.sin(t)), math.hypot(a * math.sin(t), b * math.cos(t))


def _measure(
    grey: NDArray[np.uint8],
    window: NDArray[np.uint8],
    lit: NDArray[np.bool_],
    region: NDArray[np.bool_],
    offset: tuple[int, int],
    min_diameter_px: float,
    min_circularity: float,
    margin_px: int,
    min_solidity: float,
) -> tuple[float, LedBlob] | DroppedCandidate:
    """Measure one closed region (window coordinates): a lamp, or why it is not one."""
    ou, ov = offset
    contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        ys, xs = np.nonzero(region)
        return DroppedCandidate(float(xs.mean() + ou), float(ys.mean() + ov), (ou, ov, 1, 1), "empty region")
    contour = max(contours, key=cv2.contourArea)
    x, y, w, h = cv2.boundingRect(contour)
    box = (int(x + ou), int(y + ov), int(w), int(h))
    box_centre = (x + ou + 0.5 * (w - 1), y + ov + 0.5 * (h - 1))

    def drop(reason: str) -> DroppedCandidate:
        return DroppedCandidate(float(box_centre[0]), float(box_centre[1]), box, reason)

    raw_area = float(cv2.contourArea(contour))
    # A dark stripe cuts a notch into the closed disc wherever a column's lit span starts or ends
    # inside the stripe (nothing above it to bridge to), so the closed outline is a staircase. A lamp
    # is convex: measure its convex hull, and drop regions far from convex (solidity = S / S_hull).
    hull = cv2.convexHull(contour)
    area = float(cv2.contourArea(hull))
    if len(hull) < 5 or area <= 0:  # a hull of < 5 corners is no disc (and cv2.fitEllipse needs 5 points)
        return drop(f"too small to be a lamp ({max(w, h)} px)")
    if raw_area / area < min_solidity:
        return drop(
            f"not a lamp: its outline fills {raw_area / area:.0%} of its convex hull (< {min_solidity:.0%})"
        )
    # perimeter of the hull with its pixel staircase smoothed away (a 1-px staircase would inflate L
    # by up to ~8 % on a digital circle and bias α low); epsilon 0.75 px keeps every real corner
    perimeter = float(cv2.arcLength(cv2.approxPolyDP(hull, 0.75, True), True))
    if perimeter <= 0:
        return drop("degenerate outline")
    # Paper B eq. 1: circularity α = 4π S_c / L_c²
    alpha = 4.0 * math.pi * area / perimeter**2
    if not min_circularity < alpha:
        return drop(f"not round enough for a lamp (circularity α = {alpha:.2f} ≤ {min_circularity:g})")
    alpha = min(alpha, 1.0)  # digitisation can push a tiny blob marginally past 1
    m = cv2.moments(hull)
    if m["m00"] <= 0:
        return drop("degenerate outline")
    # O1: hull centroid (Paper B eq. 1)
    o1 = np.array([m["m10"] / m["m00"] + ou, m["m01"] / m["m00"] + ov])
    (ecx, ecy), (ax1, ax2), hull_angle = cv2.fitEllipse(hull)
    # O2: centre of the ellipse fitted to the hull (Paper B eq. 1)
    o2 = np.array([ecx + ou, ecy + ov])
    # Paper B eq. 1: O = α·O1 + (1 − α)·O2
    weighted = alpha * o1 + (1.0 - alpha) * o2

    hull_mask = np.zeros(region.shape, np.uint8)
    cv2.drawContours(hull_mask, [hull], -1, 1, thickness=cv2.FILLED)
    outline = _outline_ellipse(lit & hull_mask.astype(bool), window)
    hull_major = float(max(ax1, ax2)) + 1.0  # the hull runs through boundary-pixel centres: + 1 px
    if outline is not None and 0.5 * hull_major <= max(outline[1]) <= 2.0 * hull_major:
        (cu, cv_), axes, angle = outline
        diameter = float(max(axes))
    else:  # too few fully lit rows (a tiny or badly blurred lamp): the hull's own ellipse
        cu, cv_ = ecx, ecy
        axes, angle = (float(ax1) + 1.0, float(ax2) + 1.0), float(hull_angle)
        diameter = hull_major
    if not (math.isfinite(diameter) and diameter >= min_diameter_px):
        return drop(f"too small to be a lamp (diameter {diameter:.1f} px < {min_diameter_px:g} px)")
    centre_u, centre_v = cu + ou, cv_ + ov
    H, W = grey.shape
    half_u, half_v = _ellipse_half_extent(axes, angle)
    # the outline reaching the frame's edge pixels (centres 0 and W − 1, H − 1, edges ±½ px further)
    cut = (
        centre_u - half_u < EDGE_MARGIN_PX - 0.5
        or centre_v - half_v < EDGE_MARGIN_PX - 0.5
        or centre_u + half_u > W - 0.5 - EDGE_MARGIN_PX
        or centre_v + half_v > H - 0.5 - EDGE_MARGIN_PX
    )

    # the lamp's pixels: its hull and its fitted outline (rows a dark stripe hides at the rim included)
    lo_u, lo_v, hi_u, hi_v = x + ou, y + ov, x + ou + w, y + ov + h
    if outline is not None:
        lo_u, hi_u = min(lo_u, math.floor(centre_u - half_u)), max(hi_u, math.ceil(centre_u + half_u) + 1)
        lo_v, hi_v = min(lo_v, math.floor(centre_v - half_v)), max(hi_v, math.ceil(centre_v + half_v) + 1)
    bu0, bv0 = max(0, lo_u - margin_px), max(0, lo_v - margin_px)
    bu1, bv1 = min(W, hi_u + margin_px), min(H, hi_v + margin_px)
    mask_u8 = np.zeros((bv1 - bv0, bu1 - bu0), np.uint8)
    cv2.drawContours(mask_u8, [hull], -1, 1, thickness=cv2.FILLED, offset=(ou - bu0, ov - bv0))
    if outline is not None:
        cv2.ellipse(mask_u8, ((centre_u - bu0, centre_v - bv0), axes, angle), 1, thickness=-1)
    mask = mask_u8.astype(bool)
    blob = LedBlob(
        centre_u_px=float(centre_u),
        centre_v_px=float(centre_v),
        diameter_px=float(diameter),
        circularity=float(alpha),
        weighted_centre_u_px=float(weighted[0]),
        weighted_centre_v_px=float(weighted[1]),
        bbox=(int(bu0), int(bv0), int(bu1 - bu0), int(bv1 - bv0)),
        sub_image=grey[bv0:bv1, bu0:bu1].copy(),
        mask=mask,
        cut_by_edge=bool(cut),
    )
    return float(area), blob
