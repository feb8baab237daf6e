"""Shared 1-D tools for rolling-shutter stripes: row profiles, binarisation, run lengths.

Convention: stripes run horizontally, i.e. brightness varies along image rows v (the caller
transposes frames whose sensor reads columns, and un-mirrors front-camera frames first). A
"profile" is therefore one value per row of a blob's crop, shape (n_rows,), ordered by v.

Two profiles are offered:

* :func:`middle_line_profile` — the grey values along the crop's middle column, which is the single
  line across the stripes that Paper A (Liu et al., JEIT 2022, §3.1 step 3) reads;
* :func:`mask_mean_profile` — the mean over the lamp mask in each row, which our robust decoder
  uses (it averages out pixel noise over the whole chord instead of trusting one pixel per row).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from app.algorithms.camera.results import LedBlob

FloatArray = NDArray[np.float64]

#: ITU-R BT.601 luma weights (R, G, B). Paper A §3.1 step 3 prints 0.144 for blue, a typo of 0.114:
#: the printed weights would sum to 1.03 and push white pixels past 255.
GREY_WEIGHTS_RGB = (0.299, 0.587, 0.114)


def to_grey(image: NDArray) -> FloatArray:
    """Grey level of an image, float64, same (H, W) shape.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
        Grey, or colour in OpenCV's **BGR** channel order (uint8 or float, 0–255 scale).

    Returns
    -------
    ndarray of shape (H, W)
        Paper A §3.1 step 3: Gray = 0.299 R + 0.587 G + 0.114 B for colour input; grey input as is.

    Raises
    ------
    ValueError
        If ``image`` is not 2-D or 3-D with 3 channels, or is empty.
    """
    arr = np.asarray(image)
    if arr.size == 0:
        raise ValueError("image must not be empty")
    if arr.ndim == 2:
        return arr.astype(np.float64)
    if arr.ndim == 3 and arr.shape[2] == 3:
        b, g, r = (arr[:, :, i].astype(np.float64) for i in range(3))
        # Paper A §3.1 step 3: Gray(i) = 0.299 R(i) + 0.587 G(i) + 0.114 B(i)
        return GREY_WEIGHTS_RGB[0] * r + GREY_WEIGHTS_RGB[1] * g + GREY_WEIGHTS_RGB[2] * b
    raise ValueError(f"image must have shape (H, W) or (H, W, 3), got {arr.shape}")


def to_grey_u8(image: NDArray) -> NDArray[np.uint8]:
    """Like :func:`to_grey` but rounded and clipped to uint8, shape (H, W)."""
    arr = np.asarray(image)
    if arr.ndim == 2 and arr.dtype == np.uint8:
        return arr
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
        # same BT.601 weights as to_grey (Paper A step 3), done by OpenCV in fixed point
        return cast("NDArray[np.uint8]", cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY))  # uint8 in, uint8 out
    return np.clip(np.rint(to_grey(arr)), 0, 255).astype(np.uint8)


def _check_blob(blob: LedBlob) -> tuple[FloatArray, NDArray[np.bool_]]:
    if not isinstance(blob, LedBlob):
        raise ValueError(f"blob must be an LedBlob, got {type(blob).__name__}")
    grey = to_grey(blob.sub_image)
    mask = np.asarray(blob.mask, dtype=bool)
    if mask.shape != grey.shape:
        raise ValueError(f"blob.mask shape {mask.shape} does not match blob.sub_image shape {grey.shape}")
    return grey, mask


def middle_line_profile(blob: LedBlob, *, binarise_first: bool = False) -> FloatArray:
    """Grey values along the crop's middle column, restricted to the lamp's rows.

    Paper A §3.1 step 3 ("take the middle line of the sub-image"): the line across the stripes through
    the crop's centre. With horizontal stripes that is the middle *column*; its samples run along v.

    Parameters
    ----------
    blob : LedBlob
        The lamp; its ``sub_image`` may be grey (h, w) or BGR (h, w, 3).
    binarise_first : bool
        Paper A step 2 before step 3: Otsu-binarise the whole sub-image to {0, 255} first.

    Returns
    -------
    ndarray of shape (n,)
        Grey level per row, from the first to the last row where the middle column lies in the mask
        (n = 0 when the column misses the mask).
    """
    grey, mask = _check_blob(blob)
    if binarise_first:
        grey = binarise_image_otsu(grey).astype(np.float64) * 255.0
    column = grey.shape[1] // 2
    rows = np.flatnonzero(mask[:, column])
    if rows.size == 0:
        return np.zeros(0)
    return grey[rows[0] : rows[-1] + 1, column].copy()


def mask_mean_profile(
    blob: LedBlob, *, min_fraction: float = 0.15, edge_erode_px: int | None = None
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Mean grey over the lamp mask in each row.

    The disc's left/right rims are darkened by the optical blur, so the mask is first eroded
    horizontally (only horizontally: eroding vertically would eat rows and stripes). Rows whose eroded
    chord is shorter than ``min_fraction`` of the widest chord are dropped (too few pixels to trust).

    Parameters
    ----------
    blob : LedBlob
        The lamp.
    min_fraction : float
        Minimum chord length, as a fraction of the widest chord, for a row to be kept, in [0, 1).
    edge_erode_px : int, optional
        Horizontal erosion radius in pixels; default ``max(1, round(0.06 · crop width))``.

    Returns
    -------
    profile : ndarray of shape (n,)
        Mean grey per kept row.
    rows : ndarray of shape (n,), int
        Row indices (in the crop) of the kept rows, increasing; usually contiguous.
    """
    if not 0.0 <= min_fraction < 1.0:
        raise ValueError(f"min_fraction must be in [0, 1), got {min_fraction}")
    grey, mask = _check_blob(blob)
    if edge_erode_px is None:
        edge_erode_px = max(1, round(0.06 * mask.shape[1]))
    if edge_erode_px < 0:
        raise ValueError(f"edge_erode_px must be ≥ 0, got {edge_erode_px}")
    m = mask
    if edge_erode_px > 0:
        kernel = np.ones((1, 2 * edge_erode_px + 1), np.uint8)
        eroded = cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        # keep the raw row where erosion emptied it (the disc's very top and bottom)
        empty = ~eroded.any(axis=1)
        m = eroded.copy()
        m[empty] = mask[empty]
    counts = m.sum(axis=1)
    if counts.max(initial=0) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    keep = counts >= max(1.0, min_fraction * counts.max())
    rows = np.flatnonzero(keep).astype(np.int64)
    sums = (grey * m).sum(axis=1)
    return sums[rows] / counts[rows], rows


def otsu_threshold(values: NDArray) -> float:
    """Otsu's between-class-variance threshold of a set of values (any shape), same units.

    Returns the midpoint of the range when all values are equal (nothing to separate).
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise ValueError("values must not be empty")
    lo, hi = float(v.min()), float(v.max())
    if hi - lo < 1e-12:
        return lo
    hist, edges = np.histogram(v, bins=256, range=(lo, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * centres)
    mu0 = s0 / np.maximum(w0, 1e-12)
    mu1 = (s0[-1] - s0) / np.maximum(w1, 1e-12)
    # Otsu 1979: maximise the between-class variance w0 w1 (mu0 − mu1)²
    between = w0 * w1 * (mu0 - mu1) ** 2
    k = int(np.argmax(between[:-1]))
    return float(edges[k + 1])


def binarise_image_otsu(grey: NDArray) -> NDArray[np.bool_]:
    """Paper A §3.1 step 2: binarise a sub-image (Otsu, no hand-set threshold), shape as input."""
    g = np.asarray(grey, dtype=np.float64)
    return g > otsu_threshold(g)


def binarise_profile(profile: NDArray, *, threshold: float | None = None) -> NDArray[np.bool_]:
    """Bright (True) / dark (False) per row; ``threshold`` None means Otsu on the profile itself."""
    p = np.asarray(profile, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError(f"profile must be 1-D, got shape {p.shape}")
    if p.size == 0:
        return np.zeros(0, dtype=bool)
    thr = otsu_threshold(p) if threshold is None else float(threshold)
    return p > thr


@dataclass(frozen=True)
class Runs:
    """Run-length description of a binary row profile.

    Attributes
    ----------
    white : ndarray of shape (n,), bool
        True for a bright stripe, False for a dark one; colours alternate.
    start_row : ndarray of shape (n,), int
        First row of each stripe (index into the profile).
    width_rows : ndarray of shape (n,), int
        Stripe width in rows.
    truncated : ndarray of shape (n,), bool
        True for the first and last stripe: the blob's edge cuts them, so their width is a lower bound.
    """

    white: NDArray[np.bool_]
    start_row: NDArray[np.int64]
    width_rows: NDArray[np.int64]
    truncated: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.white.size)


def run_lengths(binary: NDArray) -> Runs:
    """Split a binary profile into alternating white/black stripes.

    Paper A §3.1 step 4: a rise Gray(i) > Gray(i−1) starts a white stripe, a fall starts a black one.
    The first sample starts a stripe of its own colour.

    Parameters
    ----------
    binary : array of shape (n,)
        Booleans (or 0/1, 0/255): True/nonzero = bright.
    """
    b = np.asarray(binary)
    if b.ndim != 1:
        raise ValueError(f"binary must be 1-D, got shape {b.shape}")
    b = b.astype(bool)
    if b.size == 0:
        e = np.zeros(0, dtype=np.int64)
        return Runs(np.zeros(0, dtype=bool), e, e.copy(), np.zeros(0, dtype=bool))
    # Paper A step 4: a stripe starts where Gray(i) != Gray(i−1)
    change = np.flatnonzero(b[1:] != b[:-1]) + 1
    starts = np.concatenate(([0], change)).astype(np.int64)
    ends = np.concatenate((change, [b.size])).astype(np.int64)
    truncated = np.zeros(starts.size, dtype=bool)
    truncated[0] = True
    truncated[-1] = True
    return Runs(b[starts].copy(), starts, ends - starts, truncated)


def complete_runs(runs: Runs) -> Runs:
    """The runs without the truncated first and last one."""
    keep = ~runs.truncated
    return Runs(runs.white[keep], runs.start_row[keep], runs.width_rows[keep], runs.truncated[keep])


def runs_from_slots(slots: NDArray) -> list[tuple[bool, int]]:
    """Run-length encode a 0/1 slot sequence: [(is_high, n_slots), …] (non-cyclic)."""
    s = np.asarray(slots).astype(bool).ravel()
    if s.size == 0:
        return []
    r = run_lengths(s)
    return [(bool(w), int(n)) for w, n in zip(r.white, r.width_rows)]


def cyclic_runs_from_slots(slots: NDArray) -> list[tuple[bool, int]]:
    """Run-length encode one period of a repeating 0/1 slot sequence, joining the wrap-around run.

    The list is rotated so that it starts with the longest high run (the header). Returns
    [(is_high, n_slots), …]; a constant sequence gives one run.
    """
    s = np.asarray(slots).astype(bool).ravel()
    if s.size == 0:
        raise ValueError("slots must not be empty")
    if s.all() or not s.any():
        return [(bool(s[0]), int(s.size))]
    # rotate so that a run starts at index 0: pick i with s[i] != s[i−1] (cyclically)
    boundary = int(np.flatnonzero(s != np.roll(s, 1))[0])
    rotated = np.roll(s, -boundary)
    runs = runs_from_slots(rotated)
    highs = [i for i, (w, n) in enumerate(runs) if w]
    longest = max(highs, key=lambda i: runs[i][1])
    return runs[longest:] + runs[:longest]
