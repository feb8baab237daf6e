"""Manchester beacon formats: Paper A's 8-bit id and our extended id with a CRC-4.

Both formats are lists of *slots* ("unit codes"): each slot is one optical level, 1 = LED on,
0 = LED off, held for ``slot_time_s`` (80 µs by default, Paper A Table 2). A controller plays one
period and repeats it forever.

Paper A format (``manchester``, ids 0–255)
------------------------------------------
Liu et al. 2022, §6.1 and Table 2: one period is 22 slots::

    slot  0..4   header: 1 1 1 1 1                    (5 slots = 400 µs)
    slot  5..20  8 data bits, MSB first, 2 slots each: bit 1 -> 1 0, bit 0 -> 0 1
    slot  21     tail: 0                              (80 µs)

Note (faithful to the paper): when the first data bit is 1 the header's high run continues into the
bit's first slot, so the brightest stripe is 6 slots long; Paper A's stripe classifier calls any
white stripe > 3x the shortest one "W5", so this still reads as the header.

Extended format (``manchester_ext``, ids 0 … 2**id_bits − 1, default id_bits = 16 → 0–65535)
-----------------------------------------------------------------------------------------
Ours. A period is ``2·id_bits + 15`` slots (47 slots = 3.76 ms for the default 16 bits)::

    slots 0..4           header: 1 1 1 1 1
    slot  5              guard: 0
    next 2·id_bits       id, MSB first, Manchester (bit 1 -> 1 0, bit 0 -> 0 1)
    next 8               CRC-4 of the id bits, MSB first, Manchester
    last slot            tail: 0

The guard slot stops the header run from merging with a leading "1 0" bit, and the tail stops a
trailing "0 1" bit from merging with the next header, so the header is *always* exactly 5 high
slots and every other run of equal slots is 1 or 2 slots long (no visible flicker, and the header
is unambiguous).

The checksum is CRC-4-ITU: generator g(x) = x⁴ + x + 1 (0b10011), initial register 0, no
reflection, no final XOR, computed over the ``id_bits`` id bits MSB first. Because g(x) has more
than one term it detects every single-bit error; because it is primitive (the order of x modulo g
is 15) it detects every 2-bit error whose positions differ by anything other than a multiple of 15,
i.e. 185 of the 190 possible 2-bit errors in the 20-bit codeword for id_bits = 16 (97 %), and 119
of 120 for id_bits = 12; it also detects every burst of length ≤ 4.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

IntArray = NDArray[np.int8]

#: slot ("unit code") time of Paper A, Table 2
DEFAULT_SLOT_TIME_S = 80e-6
#: header length in slots (Paper A Table 2: 400 µs / 80 µs); the extended format uses the same
HEADER_SLOTS = 5
#: Paper A: number of data bits per period
PAPER_A_DATA_BITS = 8
#: Paper A: slots per period = 5 + 2·8 + 1
PAPER_A_SLOT_COUNT = HEADER_SLOTS + 2 * PAPER_A_DATA_BITS + 1
#: extended format: default id length; 16 bits cover the service's manchester_ext range 0–65535
DEFAULT_ID_BITS = 16
#: extended format: checksum length in bits (CRC-4-ITU)
CRC_BITS = 4
#: CRC-4-ITU generator x⁴ + x + 1 without its leading x⁴ term
_CRC4_POLY = 0b0011
#: allowed id lengths of the extended format
MIN_ID_BITS = 1
MAX_ID_BITS = 32
#: ids (inclusive) Paper A's format carries: 8 data bits, 0–255 (the service's ``manchester`` scheme)
MANCHESTER_ID_RANGE = (0, (1 << PAPER_A_DATA_BITS) - 1)
#: ids (inclusive) the extended format carries at the default id length, 0–65535 (``manchester_ext``)
MANCHESTER_EXT_ID_RANGE = (0, (1 << DEFAULT_ID_BITS) - 1)


def _as_int(value: object, name: str) -> int:
    """Return ``value`` as a Python int (bool rejected), else raise ValueError naming ``name``."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer, got a bool")
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def _as_bits(bits: ArrayLike, name: str, length: int | None = None) -> IntArray:
    """Validate a 1-D sequence of 0/1 values; return it as an int8 array."""
    arr = np.asarray(bits)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have {length} entries, got {arr.shape[0]}")
    if arr.size and not np.all((arr == 0) | (arr == 1)):
        raise ValueError(f"{name} must contain only 0 and 1")
    return arr.astype(np.int8)


def _check_id_bits(id_bits: object) -> int:
    n = _as_int(id_bits, "id_bits")
    if not MIN_ID_BITS <= n <= MAX_ID_BITS:
        raise ValueError(f"id_bits must be within {MIN_ID_BITS}–{MAX_ID_BITS}, got {n}")
    return n


def int_to_bits(value: int, n_bits: int) -> IntArray:
    """MSB-first binary digits of a non-negative integer, shape (n_bits,), values 0/1.

    Raises
    ------
    ValueError
        If ``value`` does not fit in ``n_bits`` bits.
    """
    value = _as_int(value, "value")
    n_bits = _as_int(n_bits, "n_bits")
    if n_bits < 1:
        raise ValueError(f"n_bits must be ≥ 1, got {n_bits}")
    if not 0 <= value < (1 << n_bits):
        raise ValueError(f"value must be within 0–{(1 << n_bits) - 1}, got {value}")
    # bit i (MSB first) = (value >> (n−1−i)) & 1
    shifts = np.arange(n_bits - 1, -1, -1, dtype=np.int64)
    return ((value >> shifts) & 1).astype(np.int8)


def bits_to_int(bits: ArrayLike) -> int:
    """Integer from MSB-first 0/1 digits (inverse of :func:`int_to_bits`)."""
    arr = _as_bits(bits, "bits")
    out = 0
    for b in arr.tolist():
        out = (out << 1) | int(b)
    return out


def manchester_encode(bits: ArrayLike) -> IntArray:
    """Manchester slots of data bits: bit 1 → (1, 0), bit 0 → (0, 1) (Paper A §6.1).

    Parameters
    ----------
    bits : array of shape (n,), values 0/1

    Returns
    -------
    ndarray of shape (2n,), int8 values 0/1
    """
    arr = _as_bits(bits, "bits")
    # first slot of each pair = the bit, second = its complement (Paper A: "10" for 1, "01" for 0)
    return np.stack([arr, 1 - arr], axis=1).reshape(-1).astype(np.int8)


def manchester_decode(slots: ArrayLike) -> IntArray | None:
    """Data bits from Manchester slot pairs; None if any pair is (0, 0) or (1, 1).

    Parameters
    ----------
    slots : array of shape (2n,), values 0/1

    Returns
    -------
    ndarray of shape (n,) or None
    """
    arr = _as_bits(slots, "slots")
    if arr.shape[0] % 2:
        raise ValueError(f"slots must have an even length, got {arr.shape[0]}")
    pairs = arr.reshape(-1, 2)
    # a valid Manchester symbol has exactly one high slot
    if np.any(pairs[:, 0] == pairs[:, 1]):
        return None
    return pairs[:, 0].astype(np.int8)


# --------------------------------------------------------------------------------------------
# Paper A
# --------------------------------------------------------------------------------------------


def paper_a_slots(beacon_id: int) -> IntArray:
    """One period of Paper A's beacon for ``beacon_id`` (0–255), shape (22,), int8 0/1.

    Layout (Paper A §6.1, Table 2): 5 high header slots, the 8 id bits MSB first as Manchester
    pairs (1 → 10, 0 → 01), 1 low tail slot.

    Raises
    ------
    ValueError
        If ``beacon_id`` is not an integer within 0–255.
    """
    beacon_id = _as_int(beacon_id, "beacon_id")
    if not 0 <= beacon_id <= 255:
        raise ValueError(f"beacon_id must be within 0–255 for the Paper A format, got {beacon_id}")
    header = np.ones(HEADER_SLOTS, dtype=np.int8)
    data = manchester_encode(int_to_bits(beacon_id, PAPER_A_DATA_BITS))
    tail = np.zeros(1, dtype=np.int8)
    return np.concatenate([header, data, tail])


def paper_a_decode_bits(bits: Sequence[int] | ArrayLike) -> int:
    """Paper A id from its 8 data bits, MSB first.

    Raises
    ------
    ValueError
        If ``bits`` is not 8 values of 0/1.
    """
    arr = _as_bits(bits, "bits", PAPER_A_DATA_BITS)
    return bits_to_int(arr)


def paper_a_decode_slots(slots: ArrayLike) -> int | None:
    """Paper A id from one period of 22 slots starting at the header; None if malformed.

    The header must be 5 high slots, the tail low and every data pair a valid Manchester symbol.
    """
    arr = _as_bits(slots, "slots", PAPER_A_SLOT_COUNT)
    if not np.all(arr[:HEADER_SLOTS] == 1) or arr[-1] != 0:
        return None
    bits = manchester_decode(arr[HEADER_SLOTS:-1])
    return None if bits is None else paper_a_decode_bits(bits)


# --------------------------------------------------------------------------------------------
# Extended format
# --------------------------------------------------------------------------------------------


def crc4(bits: ArrayLike) -> IntArray:
    """CRC-4-ITU (x⁴ + x + 1, init 0, MSB first) of a bit sequence, shape (4,), MSB first."""
    arr = _as_bits(bits, "bits")
    register = 0
    for b in arr.tolist():
        # shift register long division by g(x): feedback = register MSB xor input bit
        feedback = ((register >> 3) & 1) ^ int(b)
        register = (register << 1) & 0xF
        if feedback:
            register ^= _CRC4_POLY
    return int_to_bits(register, CRC_BITS)


def extended_max_id(id_bits: int = DEFAULT_ID_BITS) -> int:
    """Largest id the extended format carries with ``id_bits`` id bits: 2**id_bits − 1."""
    return (1 << _check_id_bits(id_bits)) - 1


def extended_slot_count(id_bits: int = DEFAULT_ID_BITS) -> int:
    """Slots per period of the extended format: 5 header + 1 guard + 2·(id_bits + 4) + 1 tail."""
    n = _check_id_bits(id_bits)
    return HEADER_SLOTS + 1 + 2 * (n + CRC_BITS) + 1


def extended_payload_bits(beacon_id: int, *, id_bits: int = DEFAULT_ID_BITS) -> IntArray:
    """The id bits followed by their CRC-4, MSB first, shape (id_bits + 4,)."""
    n = _check_id_bits(id_bits)
    beacon_id = _as_int(beacon_id, "beacon_id")
    if not 0 <= beacon_id < (1 << n):
        raise ValueError(f"beacon_id must be within 0–{(1 << n) - 1} for id_bits={n}, got {beacon_id}")
    id_part = int_to_bits(beacon_id, n)
    return np.concatenate([id_part, crc4(id_part)])


def extended_slots(beacon_id: int, *, id_bits: int = DEFAULT_ID_BITS) -> IntArray:
    """One period of the extended beacon, shape (2·id_bits + 15,), int8 0/1.

    Layout (module docstring): header 1 1 1 1 1, guard 0, Manchester(id MSB first), Manchester(CRC-4),
    tail 0.

    Raises
    ------
    ValueError
        If ``id_bits`` is outside 1–32 or ``beacon_id`` outside 0 … 2**id_bits − 1.
    """
    payload = extended_payload_bits(beacon_id, id_bits=id_bits)
    header = np.ones(HEADER_SLOTS, dtype=np.int8)
    guard = np.zeros(1, dtype=np.int8)
    tail = np.zeros(1, dtype=np.int8)
    return np.concatenate([header, guard, manchester_encode(payload), tail])


def decode_extended_bits(bits: ArrayLike, *, id_bits: int = DEFAULT_ID_BITS) -> int | None:
    """Id from the extended format's data bits (id then CRC-4, MSB first); None if the CRC fails.

    Parameters
    ----------
    bits : array of shape (id_bits + 4,), values 0/1

    Raises
    ------
    ValueError
        If ``id_bits`` is invalid or ``bits`` has the wrong length or values other than 0/1.
    """
    n = _check_id_bits(id_bits)
    arr = _as_bits(bits, "bits", n + CRC_BITS)
    id_part, check = arr[:n], arr[n:]
    if not np.array_equal(crc4(id_part), check):
        return None
    return bits_to_int(id_part)


def decode_extended_slots(slots: ArrayLike, *, id_bits: int = DEFAULT_ID_BITS) -> int | None:
    """Id from one full period of extended slots starting at the header; None if malformed.

    Checks the 5-slot header, the guard and tail slots, every Manchester pair, and the CRC-4.
    """
    n_slots = extended_slot_count(id_bits)
    arr = _as_bits(slots, "slots", n_slots)
    if not np.all(arr[:HEADER_SLOTS] == 1) or arr[HEADER_SLOTS] != 0 or arr[-1] != 0:
        return None
    bits = manchester_decode(arr[HEADER_SLOTS + 1 : -1])
    return None if bits is None else decode_extended_bits(bits, id_bits=id_bits)
