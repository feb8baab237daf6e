"""Paper A's 22-slot beacon and our extended Manchester + CRC-4 beacon."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms.beacons import manchester as m


def _runs(slots: np.ndarray) -> list[tuple[int, int]]:
    """(level, length) of each run of equal slots, in order (not circular)."""
    out: list[tuple[int, int]] = []
    for level, group in itertools.groupby(slots.tolist()):
        out.append((int(level), len(list(group))))
    return out


def _poly_mod2_remainder(bits: list[int], generator: list[int]) -> list[int]:
    """Remainder of a GF(2) polynomial (MSB-first coefficients) by ``generator`` — long division."""
    work = list(bits)
    for i in range(len(work) - len(generator) + 1):
        if work[i]:
            for j, g in enumerate(generator):
                work[i + j] ^= g
    return work[-(len(generator) - 1) :]


# ---------------------------------------------------------------------------------------- Paper A


def test_paper_a_layout_matches_the_paper():
    # 0b10110010 = 178: header 11111, then 10 01 10 10 01 01 10 01, tail 0 (Paper A §6.1)
    expected = [1, 1, 1, 1, 1] + [1, 0, 0, 1, 1, 0, 1, 0, 0, 1, 0, 1, 1, 0, 0, 1] + [0]
    slots = m.paper_a_slots(0b10110010)
    assert slots.shape == (22,)
    assert slots.tolist() == expected


@pytest.mark.parametrize("beacon_id", range(256))
def test_paper_a_round_trip_every_id(beacon_id):
    slots = m.paper_a_slots(beacon_id)
    assert m.paper_a_decode_slots(slots) == beacon_id
    assert m.paper_a_decode_bits(m.manchester_decode(slots[5:21])) == beacon_id
    # never more than 2 equal slots inside the data part (Paper A: no flicker)
    assert max(length for _, length in _runs(slots[5:21])) <= 2


@pytest.mark.parametrize("bad", [-1, 256, 1000])
def test_paper_a_rejects_out_of_range(bad):
    with pytest.raises(ValueError, match="beacon_id"):
        m.paper_a_slots(bad)


@pytest.mark.parametrize("bad", [1.5, "3", True, None])
def test_paper_a_rejects_non_integers(bad):
    with pytest.raises(ValueError, match="beacon_id"):
        m.paper_a_slots(bad)


def test_paper_a_decode_bits_msb_first_and_validation():
    assert m.paper_a_decode_bits([1, 0, 0, 0, 0, 0, 0, 0]) == 128
    assert m.paper_a_decode_bits(np.array([0, 0, 0, 0, 0, 1, 0, 1])) == 5
    with pytest.raises(ValueError, match="bits"):
        m.paper_a_decode_bits([1, 0, 1])
    with pytest.raises(ValueError, match="bits"):
        m.paper_a_decode_bits([2, 0, 0, 0, 0, 0, 0, 0])


def test_manchester_decode_rejects_invalid_symbols():
    assert m.manchester_decode([1, 0, 0, 1]).tolist() == [1, 0]
    assert m.manchester_decode([1, 1, 0, 1]) is None
    assert m.manchester_decode([0, 0]) is None
    with pytest.raises(ValueError, match="slots"):
        m.manchester_decode([1, 0, 1])


def test_paper_a_decode_slots_rejects_a_broken_header():
    slots = m.paper_a_slots(77).copy()
    slots[2] = 0
    assert m.paper_a_decode_slots(slots) is None


# --------------------------------------------------------------------------------------- extended


def test_extended_defaults_cover_the_service_range():
    assert m.DEFAULT_ID_BITS == 16
    assert m.extended_max_id() == 65535
    assert m.extended_max_id(16) == 65535
    assert m.extended_max_id(12) == 4095
    assert m.extended_slots(65535).shape == (m.extended_slot_count(),) == (47,)
    assert m.extended_slots(4095, id_bits=12).shape == (39,)


@pytest.mark.parametrize("beacon_id, id_bits", [(65536, 16), (-1, 16), (4096, 12), (2, 1)])
def test_extended_rejects_out_of_range_ids(beacon_id, id_bits):
    with pytest.raises(ValueError, match="beacon_id"):
        m.extended_slots(beacon_id, id_bits=id_bits)


@pytest.mark.parametrize("id_bits", [0, 33, 2.5])
def test_extended_rejects_bad_id_bits(id_bits):
    with pytest.raises(ValueError, match="id_bits"):
        m.extended_slots(0, id_bits=id_bits)


def test_extended_layout():
    slots = m.extended_slots(0xA5C3)
    bits = m.int_to_bits(0xA5C3, 16).tolist() + m.crc4(m.int_to_bits(0xA5C3, 16)).tolist()
    expected = [1, 1, 1, 1, 1, 0] + [s for b in bits for s in (b, 1 - b)] + [0]
    assert slots.tolist() == expected


@settings(max_examples=300, deadline=None)
@given(id_bits=st.integers(1, 20), data=st.data())
def test_extended_round_trip_and_run_lengths(id_bits, data):
    beacon_id = data.draw(st.integers(0, (1 << id_bits) - 1))
    slots = m.extended_slots(beacon_id, id_bits=id_bits)
    assert m.decode_extended_slots(slots, id_bits=id_bits) == beacon_id
    payload = m.extended_payload_bits(beacon_id, id_bits=id_bits)
    assert m.decode_extended_bits(payload, id_bits=id_bits) == beacon_id
    # the header is exactly 5 high slots and, repeated forever (circularly), every other run is ≤ 2
    rotated = np.roll(slots, -5)  # start right after the header so the circular wrap is inside
    runs = _runs(rotated[:-5])
    assert max(length for _, length in runs) <= 2
    assert _runs(slots)[0] == (1, 5)
    assert slots[5] == 0 and slots[-1] == 0  # guard and tail bound the header with lows


@settings(max_examples=200, deadline=None)
@given(beacon_id=st.integers(0, 65535))
def test_codeword_is_a_multiple_of_the_generator(beacon_id):
    # independent check of the CRC: id·x⁴ + crc ≡ 0 (mod x⁴ + x + 1) over GF(2)
    payload = m.extended_payload_bits(beacon_id).tolist()
    assert _poly_mod2_remainder(payload, [1, 0, 0, 1, 1]) == [0, 0, 0, 0]


@settings(max_examples=200, deadline=None)
@given(beacon_id=st.integers(0, 65535))
def test_checksum_rejects_every_single_bit_flip(beacon_id):
    payload = m.extended_payload_bits(beacon_id)
    for i in range(payload.shape[0]):
        flipped = payload.copy()
        flipped[i] ^= 1
        assert m.decode_extended_bits(flipped) is None


@settings(max_examples=50, deadline=None)
@given(beacon_id=st.integers(0, 65535))
def test_checksum_two_bit_flips_miss_only_separation_15(beacon_id):
    # x⁴+x+1 is primitive (order 15): a 2-bit error escapes iff the positions differ by 15 —
    # 5 of the 190 pairs in a 20-bit codeword (module docstring's 97 %)
    payload = m.extended_payload_bits(beacon_id)
    missed = []
    for i, j in itertools.combinations(range(payload.shape[0]), 2):
        flipped = payload.copy()
        flipped[[i, j]] ^= 1
        if m.decode_extended_bits(flipped) is not None:
            missed.append((i, j))
    assert missed == [(i, i + 15) for i in range(5)]


def test_decode_extended_bits_validation_and_bad_slots():
    with pytest.raises(ValueError, match="bits"):
        m.decode_extended_bits([0] * 19)
    with pytest.raises(ValueError, match="bits"):
        m.decode_extended_bits([3] * 20)
    slots = m.extended_slots(1234).copy()
    slots[10], slots[11] = 1, 1  # an invalid Manchester symbol
    assert m.decode_extended_slots(slots) is None
    with pytest.raises(ValueError, match="slots"):
        m.decode_extended_slots(slots[:-1])
