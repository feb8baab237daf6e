"""Find the lamps in a rolling-shutter frame and measure each one (centre, diameter, circularity).

A beaconing lamp does not image as a bright disc but as a disc cut by dark horizontal stripes (the
LED is off while those rows expose), so a plain threshold breaks it into bars. The detector

1. converts to grey and, for speed, area-downscales the frame by an integer factor;
2. thresholds it (Otsu, floored by ``min_grey`` so a dark, noisy frame yields nothing);
3. closes the stripe gaps with a *vertical* morphological closing whose length comes from the
   frame's own stripe gaps (the longest dark run between two bright pixels of a column, see
   :func:`estimate_stripe_gap_px`), then finds the external contours as candidates;
4. refines every candidate at full resolution in its own window (same threshold, full-resolution
   closing, holes filled), replaces the outline by its convex hull (a dark stripe leaves a notch
   wherever a column's lit span starts inside it; a lamp is convex, and a blob much less solid than
   its hull is rejected), and measures the hull:

   * plain centre = centroid of the filled region;
   * circularity α = 4πS/L² (Paper B, Sun et al. OPE 2020, §2.2 eq. 1), S the contour area and L
     its perimeter;
   * weighted centre O = α·O1 + (1 − α)·O2 (Paper B eq. 1), O1 the contour centroid and O2 the
     centre of the ellipse fitted to the contour;
   * diameter = major axis of the fitted ellipse (the axis that perspective does not foreshorten);
5. rejects blobs with α outside (α_min, 1] (Paper B: α ∈ (0.4, 1.0); here α of the hull, so the
   gate rejects elongated blobs, and the solidity gate concave ones) or smaller than
   ``min_diameter_px``, and keeps the ``max_leds`` largest.

Pixel convention: (u, v) = (column, row), pixel centres at integers.
"""

from __future__ import annotations

import math
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from app.algorithms.camera.results import LedBlob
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


#: a lamp's lit stripes stand at least this far (grey levels) above the frame's median (the ceiling)
MIN_CONTRAST_GREY = 40.0


def _threshold(grey: NDArray[np.uint8], min_grey: float, threshold: float | None) -> float:
    if threshold is not None:
        return float(threshold)
    otsu, _ = cv2.threshold(grey, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    # Otsu splits even a featureless noise frame or a textured, evenly lit ceiling; the absolute floor
    # and the contrast floor above the median background keep such a frame empty
    background = float(np.median(grey[:: max(1, grey.shape[0] // 64), :: max(1, grey.shape[1] // 64)]))
    return max(float(otsu), float(min_grey), background + MIN_CONTRAST_GREY)


def detect_leds(
    image: NDArray,
    *,
    min_diameter_px: float = 6.0,
    max_leds: int = 64,
    min_circularity: float = DEFAULT_MIN_CIRCULARITY,
    min_solidity: float = 0.8,
    min_grey: float = 40.0,
    threshold: float | None = None,
    downscale: int | None = None,
    stripe_gap_px: int | None = None,
    margin_px: int = 2,
) -> list[LedBlob]:
    """Detect beaconing lamps (striped bright discs) in a frame.

    Parameters
    ----------
    image : ndarray of shape (H, W) uint8 grey, or (H, W, 3) uint8 BGR
        The frame, stripes horizontal (brightness varying along rows v).
    min_diameter_px : float
        Smallest lamp diameter (px, full resolution) to report.
    max_leds : int
        At most this many blobs are returned (the largest by area), ≥ 1.
    min_circularity : float
        Paper B eq. 1 gate: keep α = 4πS/L² in (min_circularity, 1].
    min_solidity : float
        Keep blobs whose closed outline fills at least this fraction of its convex hull (a striped
        disc ≈ 0.98; an L-shaped reflection much less).
    min_grey : float
        Floor (grey levels) under the Otsu threshold; a frame with nothing brighter has no lamp.
    threshold : float, optional
        Fixed grey threshold instead of Otsu/floor.
    downscale : int, optional
        Integer area-downscale factor for the candidate search; default chosen from
        ``min_diameter_px`` (a smallest lamp still spans ≥ 3 px) and the frame size (≤ 4).
    stripe_gap_px : int, optional
        Longest dark stripe gap to close (px, full resolution); default measured from the frame.
    margin_px : int
        Extra pixels around each blob's bounding box in the refinement window.

    Returns
    -------
    list of LedBlob
        Sorted by decreasing area; empty when no lamp is found.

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
    grey = to_grey_u8(arr)
    H, W = grey.shape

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
        return []

    thr = _threshold(small, min_grey, threshold)
    small_bin = (small > thr).astype(np.uint8)
    if not small_bin.any():
        return []
    if stripe_gap_px is None:
        gap_small = estimate_stripe_gap_px(small_bin > 0)
        gap_full = gap_small * f + f  # rows; + f for the sub-sampling uncertainty
    else:
        if stripe_gap_px < 0:
            raise ValueError(f"stripe_gap_px must be ≥ 0, got {stripe_gap_px}")
        gap_full = int(stripe_gap_px)
        gap_small = math.ceil(gap_full / f)
    closed_small = _close_vertical(small_bin, (gap_small + 1) // 2 + 1)
    contours, _ = cv2.findContours(closed_small, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)

    half_gap_full = (gap_full + 1) // 2 + 1
    pad = margin_px + half_gap_full + f
    blobs: list[tuple[float, LedBlob]] = []
    taken = np.zeros((H, W), dtype=bool)  # full-res pixels already assigned to a blob
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        # candidate size gate at low resolution (generous: closing and area averaging)
        if max(w, h) * f < 0.5 * min_diameter_px:
            continue
        u0, v0 = max(0, x * f - pad), max(0, y * f - pad)
        u1, v1 = min(W, (x + w) * f + pad), min(H, (y + h) * f + pad)
        window = grey[v0:v1, u0:u1]
        win_bin = (window > thr).astype(np.uint8)
        win_bin[taken[v0:v1, u0:u1]] = 0
        closed = _close_vertical(win_bin, half_gap_full)
        cs, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        for contour in cs:
            blob = _measure(
                grey, contour, (u0, v0), min_diameter_px, min_circularity, margin_px, min_solidity
            )
            if blob is None:
                continue
            area, b = blob
            bu, bv, bw, bh = b.bbox
            taken[bv : bv + bh, bu : bu + bw] |= b.mask
            blobs.append((area, b))
    blobs.sort(key=lambda ab: -ab[0])
    return [b for _, b in blobs[: int(max_leds)]]


def _measure(
    grey: NDArray[np.uint8],
    contour: NDArray,
    offset: tuple[int, int],
    min_diameter_px: float,
    min_circularity: float,
    margin_px: int,
    min_solidity: float,
) -> tuple[float, LedBlob] | None:
    """Measure one closed contour (window coordinates); None if it is not a lamp."""
    if len(contour) < 5:
        return None
    raw_area = float(cv2.contourArea(contour))
    # A dark stripe cuts a notch into the closed disc wherever a column's lit span starts or ends
    # inside the stripe (nothing above it to bridge to), so the closed outline is a staircase. A lamp
    # is convex: measure its convex hull, and reject blobs far from convex (solidity = S / S_hull).
    hull = cv2.convexHull(contour)
    area = float(cv2.contourArea(hull))
    if area <= 0 or raw_area / area < min_solidity:
        return None
    contour = hull
    if len(contour) < 5:  # a hull of < 5 corners is no disc (and cv2.fitEllipse needs 5 points)
        return None
    # perimeter of the contour with its pixel staircase smoothed away (a 1-px staircase would inflate
    # L by up to ~8 % on a digital circle and bias α low); epsilon 0.75 px keeps every real corner
    perimeter = float(cv2.arcLength(cv2.approxPolyDP(contour, 0.75, True), True))
    if area <= 0 or perimeter <= 0:
        return None
    # Paper B eq. 1: circularity α = 4π S_c / L_c²
    alpha = 4.0 * math.pi * area / perimeter**2
    if not min_circularity < alpha:
        return None
    alpha = min(alpha, 1.0)  # digitisation can push a tiny blob marginally past 1
    m = cv2.moments(contour)
    if m["m00"] <= 0:
        return None
    ou = offset[0]
    ov = offset[1]
    # O1: contour centroid (Paper B eq. 1)
    o1 = np.array([m["m10"] / m["m00"] + ou, m["m01"] / m["m00"] + ov])
    (ecx, ecy), (ax1, ax2), _ = cv2.fitEllipse(contour)
    # O2: centre of the fitted ellipse (Paper B eq. 1)
    o2 = np.array([ecx + ou, ecy + ov])
    # the contour runs through boundary-pixel centres, half a pixel inside the lamp's edge: + 1 px
    major = float(max(ax1, ax2)) + 1.0
    diameter = major if math.isfinite(major) and major > 1.0 else 2.0 * math.sqrt(area / math.pi) + 1.0
    if diameter < min_diameter_px:
        return None
    # Paper B eq. 1: O = α·O1 + (1 − α)·O2
    weighted = alpha * o1 + (1.0 - alpha) * o2

    x, y, w, h = cv2.boundingRect(contour)
    H, W = grey.shape
    u0, v0 = max(0, x + ou - margin_px), max(0, y + ov - margin_px)
    u1, v1 = min(W, x + ou + w + margin_px), min(H, y + ov + h + margin_px)
    mask = np.zeros((v1 - v0, u1 - u0), np.uint8)
    cv2.drawContours(mask, [contour], -1, 1, thickness=cv2.FILLED, offset=(ou - u0, ov - v0))
    mask_b = mask.astype(bool)
    mm = cv2.moments(mask, binaryImage=True)
    if mm["m00"] <= 0:
        return None
    # plain centre: centroid of the filled region (pixel centres)
    centre_u = mm["m10"] / mm["m00"] + u0
    centre_v = mm["m01"] / mm["m00"] + v0
    blob = LedBlob(
        centre_u_px=centre_u,
        centre_v_px=centre_v,
        diameter_px=diameter,
        circularity=float(alpha),
        weighted_centre_u_px=float(weighted[0]),
        weighted_centre_v_px=float(weighted[1]),
        bbox=(int(u0), int(v0), int(u1 - u0), int(v1 - v0)),
        sub_image=grey[v0:v1, u0:u1].copy(),
        mask=mask_b,
    )
    return float(mm["m00"]), blob
