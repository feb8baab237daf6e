"""A request/reply link to one controller over any transport pyserial opens (serial, TCP, loopback).

Blocking by design (pyserial is): call it from a worker thread, never from the event loop. One request is
outstanding at a time. A request is retried with exponential backoff until a matching reply arrives;
the three ways that can fail are distinct exceptions:

* :class:`ControllerConnectionError`: the address cannot be opened, or the connection drops and cannot
  be reopened;
* :class:`ControllerTimeout`: no valid matching reply after every attempt;
* :class:`ControllerProtocolError`: a reply came but makes no sense (malformed payload), or the
  controller refused the command (:class:`ControllerRejected`, with its status code).
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, Self

import serial

from app.provisioning import protocol
from app.provisioning.addresses import AddressPolicy
from app.provisioning.protocol import (
    ChannelConfig,
    ChannelReadback,
    Command,
    Frame,
    FrameError,
    Identity,
    Status,
)


class ControllerError(Exception):
    """Base of the link's errors; ``str(error)`` is a sentence for a job record or an API answer."""


class ControllerConnectionError(ControllerError):
    pass


class ControllerTimeout(ControllerError):
    pass


class ControllerProtocolError(ControllerError):
    pass


class ControllerRejected(ControllerProtocolError):
    def __init__(self, message: str, status: Status | int) -> None:
        super().__init__(message)
        self.status = status


class Port(Protocol):
    """The part of a pyserial port the link uses."""

    timeout: float | None

    def write(self, data: bytes) -> int | None: ...
    def read(self, size: int = 1) -> bytes: ...
    def close(self) -> None: ...

    @property
    def in_waiting(self) -> int: ...


PortOpener = Callable[[str, dict[str, Any]], Port]

#: bounds on what a controller's ``settings`` may ask for (``reply_timeout_s``, ``attempts``)
MAX_REPLY_TIMEOUT_S = 30.0
MAX_ATTEMPTS = 20


def _bounded(value: Any, default: float, low: float, high: float) -> float:
    """``value`` as a number clamped to [low, high]; ``default`` when absent or not a finite number."""
    try:
        number = float(value) if value is not None else float(default)
    except (TypeError, ValueError):
        number = float(default)
    if not math.isfinite(number):
        number = float(default)
    return min(max(number, low), high)


def open_with_pyserial(address: str, settings: dict[str, Any]) -> Port:
    """Open ``address`` with :func:`serial.serial_for_url` (baud rate etc. from ``settings``)."""
    port: Port = serial.serial_for_url(
        address, baudrate=int(settings.get("baudrate", 115200)), timeout=0.05, write_timeout=1.0
    )
    return port


@dataclass
class LinkStats:
    requests: int = 0
    retries: int = 0
    reconnects: int = 0
    rejected_frames: int = 0


class ControllerLink:
    """Framed request/reply over one controller address (see the module docstring for the failure modes).

    Parameters
    ----------
    address : str
        Checked against ``policy`` before anything is opened.
    reply_timeout_s : float
        How long one attempt waits for its reply (s).
    attempts : int
        Tries per request (the first plus retries).
    backoff_s : float
        Pause before retry k is ``backoff_s · 2^(k−1)`` (s), jittered ±50 %.
    """

    def __init__(
        self,
        address: str,
        policy: AddressPolicy,
        *,
        settings: dict[str, Any] | None = None,
        reply_timeout_s: float = 0.25,
        attempts: int = 5,
        backoff_s: float = 0.02,
        opener: PortOpener = open_with_pyserial,
        rng: random.Random | None = None,
    ) -> None:
        self.address = policy.check(address)
        self.settings = dict(settings or {})
        # a controller's own settings may tune these, within bounds (a job must end)
        self.reply_timeout_s = _bounded(
            self.settings.get("reply_timeout_s"), reply_timeout_s, 0.01, MAX_REPLY_TIMEOUT_S
        )
        self.attempts = int(_bounded(self.settings.get("attempts"), attempts, 1, MAX_ATTEMPTS))
        self.backoff_s = backoff_s
        self._opener = opener
        self._rng = rng or random.Random()
        self._port: Port | None = None
        self._reader = protocol.FrameReader()
        self._seq = self._rng.randrange(0x10000)
        self.stats = LinkStats()

    # --- connection -----------------------------------------------------------------------------

    def open(self) -> None:
        if self._port is not None:
            return
        try:
            self._port = self._opener(self.address, self.settings)
        except (serial.SerialException, OSError, ValueError) as error:
            raise ControllerConnectionError(f"cannot open {self.address}: {error}") from None
        self._reader.reset()

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass
            self._port = None

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- requests -------------------------------------------------------------------------------

    def request(self, command: Command, payload: bytes = b"") -> bytes:
        """Send one command and return its reply's payload after an OK status.

        Raises
        ------
        ControllerConnectionError, ControllerTimeout, ControllerProtocolError, ControllerRejected
        """
        self._seq = (self._seq + 1) & 0xFFFF
        frame = Frame(self._seq, int(command), payload)
        wire = protocol.encode_frame(frame)
        self.stats.requests += 1
        last_connection_error: ControllerConnectionError | None = None
        for attempt in range(self.attempts):
            if attempt:
                self.stats.retries += 1
                time.sleep(self.backoff_s * 2 ** (attempt - 1) * self._rng.uniform(0.5, 1.5))
            try:
                self.open()
                reply = self._exchange(frame, wire)
            except ControllerConnectionError as error:
                last_connection_error = error
                self.close()
                self.stats.reconnects += 1
                continue
            if reply is None:
                continue
            status, rest = protocol.split_status(reply)
            if status != Status.OK:
                name = status.name if isinstance(status, Status) else f"status {status}"
                raise ControllerRejected(
                    f"{self.address} refused {command.name}: {name.lower().replace('_', ' ')}", status
                )
            return rest
        if last_connection_error is not None:
            raise ControllerConnectionError(
                f"{last_connection_error} (after {self.attempts} attempts)"
            ) from None
        raise ControllerTimeout(
            f"{self.address} did not answer {command.name} within {self.reply_timeout_s:g} s "
            f"({self.attempts} attempts)"
        )

    def _exchange(self, frame: Frame, wire: bytes) -> Frame | None:
        """Write one attempt and wait for the reply matching it; None on timeout."""
        port = self._port
        assert port is not None
        try:
            port.write(wire)
            deadline = time.monotonic() + self.reply_timeout_s
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                # wait for one byte, then take everything already there in one read (a byte-wise loop
                # costs a system call and a GIL hand-over per byte when many links share a process)
                port.timeout = min(remaining, 0.05)
                data = port.read(1)
                if not data:
                    continue
                port.timeout = 0
                data += port.read(4096)
                before = self._reader.rejected
                replies = self._reader.feed(data)
                self.stats.rejected_frames += self._reader.rejected - before
                for reply in replies:
                    # a late reply to an earlier attempt or request, or our own echo (loop://): not ours
                    if reply.seq == frame.seq and reply.command == frame.command | protocol.REPLY_BIT:
                        return reply
        except (serial.SerialException, OSError) as error:
            raise ControllerConnectionError(f"connection to {self.address} lost: {error}") from None

    # --- commands -------------------------------------------------------------------------------

    def identify(self) -> Identity:
        return self._parse(protocol.unpack_identity, self.request(Command.IDENTIFY))

    def set_channel(self, channel: int, config: ChannelConfig) -> None:
        echoed = self._parse(
            protocol.unpack_channel, self.request(Command.SET, protocol.pack_set(channel, config))
        )
        if echoed != channel:
            raise ControllerProtocolError(
                f"{self.address} acknowledged channel {echoed} for a set of {channel}"
            )

    def read_channel(self, channel: int) -> ChannelReadback:
        readback = self._parse(
            protocol.unpack_readback, self.request(Command.READ, protocol.pack_channel(channel))
        )
        if readback.channel != channel:
            raise ControllerProtocolError(f"{self.address} answered channel {readback.channel} for {channel}")
        return readback

    def commit(self) -> None:
        self.request(Command.COMMIT)

    def _parse(self, parse: Callable[[bytes], Any], payload: bytes) -> Any:
        try:
            return parse(payload)
        except FrameError as error:
            raise ControllerProtocolError(f"{self.address} sent a malformed reply: {error}") from None
