"""The controller wire protocol: framed, sequenced, checksummed commands to an LED transmitter controller.

One frame on the wire is ``0x00 COBS(body) 0x00``. COBS (consistent overhead byte stuffing) leaves no zero
byte inside an encoded body, so the zero delimiters resynchronise a reader after garbage, a partial frame or
a dropped byte: everything between two zeros is one candidate frame, checked and discarded if bad (empty
candidates, between back-to-back zeros, are skipped). The leading zero ends a fragment a cut-off sender left
on the line, so that fragment is rejected alone and the frame after it is read whole.

``body`` (all integers big-endian)::

    version u8 (= 1) | seq u16 | command u8 | payload … | crc u16

``crc`` is CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF) over every byte before it. A reply
carries the request's ``seq`` and the request's command with bit 7 set; its payload starts with a status
byte (:class:`Status`). The payloads (:class:`Command`):

=============  =======================================================  ==================================
command        request payload                                          reply payload after the status
=============  =======================================================  ==================================
IDENTIFY 0x01  —                                                        channels u16, model, firmware
                                                                        (each u8 length + UTF-8)
SET 0x02       channel u16, :data:`ChannelConfig` (11 bytes)            channel u16
READ 0x03      channel u16                                              channel u16, config, flags u8,
                                                                        waveform_crc u32
COMMIT 0x04    —                                                        —
=============  =======================================================  ==================================

A :class:`ChannelConfig` is ``scheme u8 | value u32 | slot_time_ns u32 | cdma_code u16`` (scheme 0: no
camera beacon; cdma_code 0xFFFF: none). READ's ``flags`` bit 0 says the channel's playing configuration
equals its persisted one (COMMIT persists every channel); ``waveform_crc`` is the CRC-32 of the slot pattern
the channel plays (:func:`waveform_crc`), so a verifier checks the controller's own encoder, not only the
numbers it stores.

Duplicates and reordering: a client sends one request at a time and accepts only the reply whose seq and
command match it (a late reply to an earlier attempt is dropped); a controller answers a repeated request
(same seq, command and payload) with its cached reply without executing it again. Every command is
idempotent anyway (SET stores a value, COMMIT persists the current state).
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass, field

from cobs import cobs

from app.algorithms.beacons.waveform import BeaconWaveform, waveform_for_beacon

PROTOCOL_VERSION = 1
#: the frame delimiter (COBS leaves no zero byte inside an encoded body)
DELIMITER = b"\x00"
#: longest body (version … crc) either side accepts; a longer candidate is garbage
MAX_BODY_BYTES = 256
#: a reply's command is the request's with this bit set
REPLY_BIT = 0x80
#: cdma_code value meaning "no CDMA code"
NO_CDMA_CODE = 0xFFFF

_HEADER = struct.Struct(">BHB")  # version, seq, command
_CRC = struct.Struct(">H")
_CHANNEL = struct.Struct(">H")
_CONFIG = struct.Struct(">BIIH")  # scheme, value, slot_time_ns, cdma_code
_READ_TAIL = struct.Struct(">BI")  # flags, waveform_crc


class Command(enum.IntEnum):
    IDENTIFY = 0x01
    SET = 0x02
    READ = 0x03
    COMMIT = 0x04


class Status(enum.IntEnum):
    """A reply's first payload byte."""

    OK = 0
    UNKNOWN_COMMAND = 1
    BAD_REQUEST = 2
    NO_SUCH_CHANNEL = 3
    UNSUPPORTED_BEACON = 4
    BUSY = 5
    STORAGE_ERROR = 6


#: scheme names (those of :mod:`app.algorithms.beacons.waveform`) and their codes on the wire
SCHEME_CODES: dict[str | None, int] = {None: 0, "manchester": 1, "manchester_ext": 2, "tone": 3}
SCHEME_NAMES: dict[int, str | None] = {code: name for name, code in SCHEME_CODES.items()}


class FrameError(ValueError):
    """A candidate frame that is not a valid frame of this protocol (the reader skips it)."""


@dataclass(frozen=True)
class Frame:
    """One decoded frame: a request (bit 7 of ``command`` clear) or a reply (set)."""

    seq: int
    command: int
    payload: bytes = b""

    @property
    def is_reply(self) -> bool:
        return bool(self.command & REPLY_BIT)


@dataclass(frozen=True)
class ChannelConfig:
    """What one LED channel plays: its camera beacon (or none) and its CDMA code (or none).

    ``value`` is the Manchester id, extended id, or the tone frequency in Hz, as in the LED map;
    ``slot_time_ns`` is the beacon's slot time in nanoseconds (0 without a beacon).
    """

    scheme: str | None
    value: int
    slot_time_ns: int
    cdma_code: int | None = None

    def pack(self) -> bytes:
        if self.scheme not in SCHEME_CODES:
            raise ValueError(f"unknown beacon scheme {self.scheme!r}")
        cdma = NO_CDMA_CODE if self.cdma_code is None else self.cdma_code
        return _CONFIG.pack(SCHEME_CODES[self.scheme], self.value, self.slot_time_ns, cdma)

    @classmethod
    def unpack(cls, data: bytes) -> ChannelConfig:
        if len(data) != _CONFIG.size:
            raise FrameError(f"a channel configuration is {_CONFIG.size} bytes, got {len(data)}")
        code, value, slot_ns, cdma = _CONFIG.unpack(data)
        if code not in SCHEME_NAMES:
            raise FrameError(f"unknown scheme code {code}")
        return cls(SCHEME_NAMES[code], value, slot_ns, None if cdma == NO_CDMA_CODE else cdma)

    def waveform(self) -> BeaconWaveform | None:
        """The slot pattern this configuration plays (None without a camera beacon).

        Raises ValueError for a value or slot time the scheme cannot play.
        """
        if self.scheme is None:
            return None
        if self.scheme == "tone":
            return waveform_for_beacon("tone", self.value)
        return waveform_for_beacon(self.scheme, self.value, slot_time_s=self.slot_time_ns * 1e-9)


def config_for_beacon(scheme: str | None, value: int | None, cdma_code: int | None) -> ChannelConfig:
    """The channel configuration that plays an LED map's beacon (its scheme's default slot time)."""
    if scheme is None or value is None:
        return ChannelConfig(None, 0, 0, cdma_code)
    slot_time_s = waveform_for_beacon(scheme, value).slot_time_s
    return ChannelConfig(scheme, value, round(slot_time_s * 1e9), cdma_code)


def waveform_crc(waveform: BeaconWaveform | None) -> int:
    """CRC-32 of a waveform: slot time in whole nanoseconds (u32) followed by one byte per slot; 0 for none."""
    if waveform is None:
        return 0
    data = struct.pack(">I", round(waveform.slot_time_s * 1e9)) + waveform.slots.tobytes()
    return binascii.crc32(data)


@dataclass(frozen=True)
class Identity:
    channels: int
    model: str
    firmware: str


@dataclass(frozen=True)
class ChannelReadback:
    channel: int
    config: ChannelConfig
    committed: bool
    waveform_crc: int


# --- encoding ---------------------------------------------------------------------------------------


def encode_frame(frame: Frame) -> bytes:
    """``0x00 COBS(version | seq | command | payload | crc16) 0x00``."""
    if not 0 <= frame.seq <= 0xFFFF or not 0 <= frame.command <= 0xFF:
        raise ValueError("seq is a u16 and command a u8")
    body = _HEADER.pack(PROTOCOL_VERSION, frame.seq, frame.command) + frame.payload
    body += _CRC.pack(binascii.crc_hqx(body, 0xFFFF))
    if len(body) > MAX_BODY_BYTES:
        raise ValueError(f"frame body of {len(body)} bytes exceeds {MAX_BODY_BYTES}")
    # a leading delimiter too: it ends any partial frame left on the line (a sender cut off mid-frame), so
    # the reader rejects that fragment alone instead of losing this frame with it
    return DELIMITER + bytes(cobs.encode(body)) + DELIMITER


def decode_body(encoded: bytes) -> Frame:
    """Decode one candidate frame (the bytes between two delimiters). Raises :class:`FrameError`."""
    try:
        body = bytes(cobs.decode(encoded))
    except cobs.DecodeError as error:
        raise FrameError(f"not a COBS frame: {error}") from None
    if len(body) < _HEADER.size + _CRC.size:
        raise FrameError(f"frame of {len(body)} bytes is shorter than a header and a checksum")
    if len(body) > MAX_BODY_BYTES:
        raise FrameError(f"frame of {len(body)} bytes exceeds {MAX_BODY_BYTES}")
    (crc,) = _CRC.unpack(body[-_CRC.size :])
    if binascii.crc_hqx(body[: -_CRC.size], 0xFFFF) != crc:
        raise FrameError("checksum mismatch")
    version, seq, command = _HEADER.unpack(body[: _HEADER.size])
    if version != PROTOCOL_VERSION:
        raise FrameError(f"protocol version {version}, expected {PROTOCOL_VERSION}")
    return Frame(seq, command, body[_HEADER.size : -_CRC.size])


@dataclass
class FrameReader:
    """Incremental reader: feed it bytes as they arrive, get whole valid frames back.

    Garbage, corrupted and truncated frames are counted in ``rejected`` and skipped; a candidate that grows
    past the longest valid encoding is dropped up to the next delimiter (bounded memory).
    """

    rejected: int = 0
    last_error: str | None = None
    _buffer: bytearray = field(default_factory=bytearray)
    _overflow: bool = False

    #: longest COBS encoding of a MAX_BODY_BYTES body (one overhead byte per 254, plus one)
    MAX_ENCODED = MAX_BODY_BYTES + MAX_BODY_BYTES // 254 + 2

    def feed(self, data: bytes) -> list[Frame]:
        frames: list[Frame] = []
        for chunk_end, chunk in _split_keep(data):
            if self._overflow:
                if chunk_end:
                    self._overflow = False
                continue
            self._buffer += chunk
            if len(self._buffer) > self.MAX_ENCODED:
                self._reject("candidate frame too long")
                self._buffer.clear()
                self._overflow = not chunk_end
                continue
            if not chunk_end:
                continue
            candidate = bytes(self._buffer)
            self._buffer.clear()
            if not candidate:
                continue  # back-to-back delimiters: a line idle or a resync
            try:
                frames.append(decode_body(candidate))
            except FrameError as error:
                self._reject(str(error))
        return frames

    def reset(self) -> None:
        """Forget a partial frame (after a reconnect)."""
        self._buffer.clear()
        self._overflow = False

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.last_error = reason


def _split_keep(data: bytes) -> list[tuple[bool, bytes]]:
    """Split at delimiters: (ends_with_delimiter, chunk) pairs; the last chunk may be unterminated."""
    parts = data.split(DELIMITER)
    return [(i < len(parts) - 1, part) for i, part in enumerate(parts) if part or i < len(parts) - 1]


# --- payloads ---------------------------------------------------------------------------------------


def _short_text(text: str) -> bytes:
    raw = text.encode("utf-8")[:255]
    return bytes([len(raw)]) + raw


def _read_text(payload: bytes, offset: int) -> tuple[str, int]:
    if offset >= len(payload):
        raise FrameError("text field missing")
    n = payload[offset]
    raw = payload[offset + 1 : offset + 1 + n]
    if len(raw) != n:
        raise FrameError("text field truncated")
    try:
        return raw.decode("utf-8"), offset + 1 + n
    except UnicodeDecodeError:
        raise FrameError("text field is not UTF-8") from None


def pack_identity(identity: Identity) -> bytes:
    return _CHANNEL.pack(identity.channels) + _short_text(identity.model) + _short_text(identity.firmware)


def unpack_identity(payload: bytes) -> Identity:
    if len(payload) < _CHANNEL.size:
        raise FrameError("identify reply too short")
    (channels,) = _CHANNEL.unpack(payload[: _CHANNEL.size])
    model, offset = _read_text(payload, _CHANNEL.size)
    firmware, offset = _read_text(payload, offset)
    if offset != len(payload):
        raise FrameError("identify reply has trailing bytes")
    return Identity(channels, model, firmware)


def pack_channel(channel: int) -> bytes:
    return _CHANNEL.pack(channel)


def unpack_channel(payload: bytes) -> int:
    if len(payload) != _CHANNEL.size:
        raise FrameError(f"expected a channel number (2 bytes), got {len(payload)} bytes")
    return int(_CHANNEL.unpack(payload)[0])


def pack_set(channel: int, config: ChannelConfig) -> bytes:
    return _CHANNEL.pack(channel) + config.pack()


def unpack_set(payload: bytes) -> tuple[int, ChannelConfig]:
    if len(payload) != _CHANNEL.size + _CONFIG.size:
        raise FrameError("set request must be a channel and a configuration")
    return unpack_channel(payload[: _CHANNEL.size]), ChannelConfig.unpack(payload[_CHANNEL.size :])


def pack_readback(readback: ChannelReadback) -> bytes:
    tail = _READ_TAIL.pack(1 if readback.committed else 0, readback.waveform_crc)
    return _CHANNEL.pack(readback.channel) + readback.config.pack() + tail


def unpack_readback(payload: bytes) -> ChannelReadback:
    if len(payload) != _CHANNEL.size + _CONFIG.size + _READ_TAIL.size:
        raise FrameError("read reply must be a channel, a configuration, flags and a CRC")
    channel = unpack_channel(payload[: _CHANNEL.size])
    config = ChannelConfig.unpack(payload[_CHANNEL.size : _CHANNEL.size + _CONFIG.size])
    flags, crc = _READ_TAIL.unpack(payload[_CHANNEL.size + _CONFIG.size :])
    return ChannelReadback(channel, config, bool(flags & 1), crc)


def reply_to(request: Frame, status: Status, payload: bytes = b"") -> Frame:
    return Frame(request.seq, request.command | REPLY_BIT, bytes([status]) + payload)


def split_status(reply: Frame) -> tuple[Status | int, bytes]:
    """A reply's status (a :class:`Status`, or the raw byte if unknown) and the rest of its payload."""
    if not reply.payload:
        raise FrameError("reply without a status byte")
    code = reply.payload[0]
    try:
        return Status(code), reply.payload[1:]
    except ValueError:
        return code, reply.payload[1:]
