"""The controller wire protocol's codec: every valid frame round-trips; no byte string crashes the reader."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.provisioning import protocol
from app.provisioning.protocol import (
    ChannelConfig,
    ChannelReadback,
    Frame,
    FrameError,
    FrameReader,
    Identity,
    config_for_beacon,
    waveform_crc,
)

frames = st.builds(
    Frame,
    seq=st.integers(0, 0xFFFF),
    command=st.integers(0, 0xFF),
    payload=st.binary(max_size=protocol.MAX_BODY_BYTES - 6),
)


@given(st.lists(frames, min_size=1, max_size=8), st.data())
@settings(max_examples=200, deadline=None)
def test_valid_frames_round_trip_in_any_chunking(sent: list[Frame], data: st.DataObject) -> None:
    wire = b"".join(protocol.encode_frame(frame) for frame in sent)
    # the bytes arrive split anywhere (a serial line delivers what it has)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(wire)), max_size=6)))
    reader = FrameReader()
    received: list[Frame] = []
    for start, end in zip([0, *cuts], [*cuts, len(wire)], strict=True):
        received += reader.feed(wire[start:end])
    assert received == sent and reader.rejected == 0


@given(st.binary(max_size=2000))
@settings(max_examples=500, deadline=None)
def test_garbage_never_crashes_the_reader_and_a_valid_frame_after_it_is_read(garbage: bytes) -> None:
    reader = FrameReader()
    reader.feed(garbage)  # whatever it makes of the garbage, it raises nothing
    frame = Frame(seq=7, command=protocol.Command.READ, payload=b"\x00\x03")
    # the frame's leading delimiter ends whatever partial candidate the garbage left; the frame is read whole
    assert frame in reader.feed(protocol.encode_frame(frame))


@given(st.integers(0, 10_000), st.integers(0, 7))
@settings(max_examples=200, deadline=None)
def test_a_flipped_bit_is_never_read_as_a_different_valid_frame(position: int, bit: int) -> None:
    frame = Frame(
        seq=0x1234,
        command=protocol.Command.SET,
        payload=protocol.pack_set(3, config_for_beacon("tone", 2500, 4)),
    )
    wire = bytearray(protocol.encode_frame(frame))
    i = position % (len(wire) - 1)  # any byte but the final delimiter
    wire[i] ^= 1 << bit
    reader = FrameReader()
    got = reader.feed(bytes(wire) + protocol.DELIMITER)
    # CRC-16 catches every single-bit error; a flip that makes a zero byte splits the frame in two bad halves
    assert got == [] and reader.rejected >= 1


def test_a_frame_cut_off_mid_way_is_rejected_alone_and_the_next_one_read() -> None:
    first = protocol.encode_frame(Frame(1, protocol.Command.IDENTIFY))
    second = Frame(2, protocol.Command.COMMIT)
    reader = FrameReader()
    # the next frame's leading delimiter ends the fragment: it is one rejected candidate, the frame survives
    assert reader.feed(first[: len(first) // 2] + protocol.encode_frame(second)) == [second]
    assert reader.rejected == 1


def test_an_endless_candidate_is_bounded_and_resynchronised() -> None:
    reader = FrameReader()
    for _ in range(100):  # 100 kB without a delimiter: the reader keeps none of it
        assert reader.feed(b"\x01" * 1000) == []
    assert len(reader._buffer) <= FrameReader.MAX_ENCODED
    frame = Frame(9, protocol.Command.IDENTIFY)
    assert reader.feed(protocol.DELIMITER + protocol.encode_frame(frame)) == [frame]


def test_frames_of_another_version_or_with_a_bad_checksum_are_refused() -> None:
    body = bytes([2, 0, 1, 1])  # version 2
    import binascii

    from cobs import cobs

    with pytest.raises(FrameError, match="version"):
        protocol.decode_body(cobs.encode(body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "big")))
    with pytest.raises(FrameError, match="checksum"):
        protocol.decode_body(cobs.encode(bytes([1, 0, 1, 1, 0, 0])))
    with pytest.raises(ValueError, match="exceeds"):
        protocol.encode_frame(Frame(1, 1, b"x" * protocol.MAX_BODY_BYTES))


@given(
    st.sampled_from([None, "manchester", "manchester_ext", "tone"]),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**32 - 1),
    st.one_of(st.none(), st.integers(0, 0xFFFE)),
    st.integers(0, 0xFFFF),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_payloads_round_trip(
    scheme: str | None, value: int, slot_ns: int, cdma: int | None, channel: int, committed: bool, crc: int
) -> None:
    config = ChannelConfig(scheme, value, slot_ns, cdma)
    assert protocol.unpack_set(protocol.pack_set(channel, config)) == (channel, config)
    readback = ChannelReadback(channel, config, committed, crc)
    assert protocol.unpack_readback(protocol.pack_readback(readback)) == readback


def test_identity_round_trips_and_malformed_payloads_are_frame_errors() -> None:
    identity = Identity(channels=24, model="FPGA-LED-24 ✓", firmware="2.1.0-rc1")
    assert protocol.unpack_identity(protocol.pack_identity(identity)) == identity
    for bad in (
        b"",
        b"\x00",
        b"\x00\x10\x05abc",
        b"\x00\x10\x01\xff\x00",
        protocol.pack_identity(identity) + b"!",
    ):
        with pytest.raises(FrameError):
            protocol.unpack_identity(bad)
    with pytest.raises(FrameError):
        protocol.unpack_readback(b"\x00" * 5)
    with pytest.raises(FrameError, match="scheme code"):
        ChannelConfig.unpack(bytes([9]) + b"\x00" * 10)


def test_the_waveform_crc_names_the_played_pattern() -> None:
    # the map's beacon and the controller's configuration give the same pattern, so the same CRC
    config = config_for_beacon("manchester", 17, None)
    assert config.slot_time_ns == 80_000  # Paper A's 80 µs slot
    assert waveform_crc(config.waveform()) == waveform_crc(config_for_beacon("manchester", 17, 3).waveform())
    assert waveform_crc(config.waveform()) != waveform_crc(
        config_for_beacon("manchester", 18, None).waveform()
    )
    slower = ChannelConfig("manchester", 17, 100_000, None)
    assert waveform_crc(slower.waveform()) != waveform_crc(config.waveform())
    assert waveform_crc(None) == 0 and ChannelConfig(None, 0, 0, 5).waveform() is None
