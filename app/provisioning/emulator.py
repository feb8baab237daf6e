"""An LED transmitter-controller emulator that speaks :mod:`app.provisioning.protocol`, with injected faults.

:class:`EmulatedController` is the box: ``channels`` LED channels, each with the configuration it plays
now and the one it has persisted (COMMIT copies the first into the second; a reboot throws away what
was not committed). :class:`TcpEndpoint` serves it on a TCP port (one client at a time, like a serial
bridge) and :class:`PtyEndpoint` on a pseudo-terminal (``/dev/pts/N``), which pyserial opens as a serial
device. ``vlp controller-sim`` runs one from the command line.

Faults (:class:`Faults`, each drawn per frame from a seeded generator): drop a request, drop a reply,
delay a reply, corrupt one byte of a reply, disconnect half-way through a reply, reboot (losing
uncommitted state; the connection drops with it), and acknowledge a SET without applying it (a lying
controller: only read-back catches it).
"""

from __future__ import annotations

import os
import random
import select
import socket
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Self

from app.provisioning import protocol
from app.provisioning.protocol import (
    ChannelConfig,
    ChannelReadback,
    Command,
    Frame,
    FrameError,
    Identity,
    Status,
)

#: how an endpoint puts bytes on its wire
SendFn = Callable[[bytes], object]
#: how many recent replies a controller keeps to answer a repeated request without executing it again
REPLY_CACHE_SIZE = 64


@dataclass
class Faults:
    """Per-frame fault probabilities (0–1) and the delay added to a delayed reply (s)."""

    drop_request: float = 0.0
    drop_reply: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.3
    corrupt_reply: float = 0.0
    disconnect_mid_frame: float = 0.0
    reboot: float = 0.0
    ack_without_apply: float = 0.0

    @classmethod
    def parse(cls, spec: str) -> Faults:
        """From ``"drop_request=0.05,delay_s=0.2"`` (the CLI's ``--faults``)."""
        faults = cls()
        for item in filter(None, (part.strip() for part in spec.split(","))):
            name, _, value = item.partition("=")
            if name not in cls.__dataclass_fields__:
                raise ValueError(f"unknown fault {name!r}; known: {', '.join(cls.__dataclass_fields__)}")
            number = float(value)
            if not (0.0 <= number <= 1.0 or (name == "delay_s" and 0.0 <= number <= 60.0)):
                raise ValueError(f"fault {name} must be a probability in [0, 1], got {value}")
            setattr(faults, name, number)
        return faults


@dataclass
class FaultCounts:
    dropped_requests: int = 0
    dropped_replies: int = 0
    delayed: int = 0
    corrupted: int = 0
    disconnects: int = 0
    reboots: int = 0
    lies: int = 0
    duplicates_answered: int = 0


class Disconnect(Exception):
    """Raised inside an endpoint to drop the current connection (a fault or a reboot)."""


@dataclass
class Channel:
    playing: ChannelConfig | None = None
    persisted: ChannelConfig | None = None


class EmulatedController:
    """The controller's state machine; thread-safe (an endpoint thread and a test may both touch it)."""

    def __init__(
        self,
        channels: int = 16,
        *,
        model: str = "VLP-EMU",
        firmware: str = "1.0.0",
        faults: Faults | None = None,
        seed: int | None = None,
    ) -> None:
        self.identity = Identity(channels, model, firmware)
        self.faults = faults or Faults()
        self.counts = FaultCounts()
        self.requests_seen = 0
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._channels = [Channel() for _ in range(channels)]
        self._replies: dict[tuple[int, int, bytes], Frame] = {}

    # --- what tests and the closed loop look at -------------------------------------------------

    def playing(self, channel: int) -> ChannelConfig | None:
        """The configuration channel ``channel`` plays now (what a camera would see)."""
        with self._lock:
            return self._channels[channel].playing

    def persisted(self, channel: int) -> ChannelConfig | None:
        with self._lock:
            return self._channels[channel].persisted

    def reboot(self) -> None:
        """Power-cycle: every channel goes back to its persisted configuration; cached replies are lost."""
        with self._lock:
            for ch in self._channels:
                ch.playing = ch.persisted
            self._replies.clear()
            self.counts.reboots += 1

    def draw(self, probability: float) -> bool:
        with self._lock:
            return probability > 0 and self._rng.random() < probability

    # --- protocol -------------------------------------------------------------------------------

    def handle(self, request: Frame) -> Frame | None:
        """Execute one request frame and return its reply (None for a reply frame sent to us)."""
        if request.is_reply:
            return None
        key = (request.seq, request.command, request.payload)
        with self._lock:
            self.requests_seen += 1
            cached = self._replies.get(key)
            if cached is not None:
                self.counts.duplicates_answered += 1
                return cached
            reply = self._execute(request)
            self._replies[key] = reply
            while len(self._replies) > REPLY_CACHE_SIZE:
                self._replies.pop(next(iter(self._replies)))
            return reply

    def _execute(self, request: Frame) -> Frame:
        try:
            command = Command(request.command)
        except ValueError:
            return protocol.reply_to(request, Status.UNKNOWN_COMMAND)
        try:
            if command is Command.IDENTIFY:
                return protocol.reply_to(request, Status.OK, protocol.pack_identity(self.identity))
            if command is Command.COMMIT:
                for ch in self._channels:
                    ch.persisted = ch.playing
                return protocol.reply_to(request, Status.OK)
            if command is Command.SET:
                channel, config = protocol.unpack_set(request.payload)
                if channel >= len(self._channels):
                    return protocol.reply_to(request, Status.NO_SUCH_CHANNEL)
                try:
                    config.waveform()
                except ValueError:
                    return protocol.reply_to(request, Status.UNSUPPORTED_BEACON)
                if self.faults.ack_without_apply > 0 and self._rng.random() < self.faults.ack_without_apply:
                    self.counts.lies += 1
                else:
                    self._channels[channel].playing = config
                return protocol.reply_to(request, Status.OK, protocol.pack_channel(channel))
            channel = protocol.unpack_channel(request.payload)
            if channel >= len(self._channels):
                return protocol.reply_to(request, Status.NO_SUCH_CHANNEL)
            state = self._channels[channel]
            config = state.playing or ChannelConfig(None, 0, 0, None)
            readback = ChannelReadback(
                channel, config, state.playing == state.persisted, protocol.waveform_crc(config.waveform())
            )
            return protocol.reply_to(request, Status.OK, protocol.pack_readback(readback))
        except FrameError:
            return protocol.reply_to(request, Status.BAD_REQUEST)

    def serve_bytes(self, data: bytes, reader: protocol.FrameReader, send: SendFn) -> None:
        """Feed received bytes, apply the faults, and send the replies through ``send``.

        Raises :class:`Disconnect` when a fault or a reboot ends the connection.
        """
        for request in reader.feed(data):
            if self.draw(self.faults.drop_request):
                self.counts.dropped_requests += 1
                continue
            if self.draw(self.faults.reboot):
                self.reboot()
                raise Disconnect("reboot")
            reply = self.handle(request)
            if reply is None:
                continue
            if self.draw(self.faults.drop_reply):
                self.counts.dropped_replies += 1
                continue
            wire = protocol.encode_frame(reply)
            if self.draw(self.faults.delay):
                self.counts.delayed += 1
                time.sleep(self.faults.delay_s)
            if self.draw(self.faults.corrupt_reply):
                self.counts.corrupted += 1
                i = self._rng.randrange(len(wire) - 1)  # any byte but the delimiter
                wire = wire[:i] + bytes([wire[i] ^ (1 << self._rng.randrange(8)) or 1]) + wire[i + 1 :]
            if self.draw(self.faults.disconnect_mid_frame):
                self.counts.disconnects += 1
                send(wire[: len(wire) // 2])
                raise Disconnect("disconnect mid-frame")
            send(wire)


@dataclass
class TcpEndpoint:
    """Serve a controller on ``host:port`` (port 0: any free port; see :attr:`address`)."""

    controller: EmulatedController
    host: str = "127.0.0.1"
    port: int = 0
    _sock: socket.socket | None = None
    _thread: threading.Thread | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    @property
    def address(self) -> str:
        assert self._sock is not None
        host, port = self._sock.getsockname()[:2]
        return f"socket://{host}:{port}"

    def start(self) -> Self:
        self._sock = socket.create_server((self.host, self.port), reuse_port=False)
        self._sock.settimeout(0.1)
        self._thread = threading.Thread(target=self._serve, name=f"controller-sim {self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn.settimeout(0.1)
                reader = protocol.FrameReader()
                while not self._stop.is_set():
                    try:
                        data = conn.recv(4096)
                    except TimeoutError:
                        continue
                    except OSError:
                        break
                    if not data:
                        break
                    try:
                        self.controller.serve_bytes(data, reader, conn.sendall)
                    except (Disconnect, OSError):
                        break


@dataclass
class PtyEndpoint:
    """Serve a controller on a pseudo-terminal; :attr:`device` is the path a serial client opens."""

    controller: EmulatedController
    device: str = ""
    _master: int = -1
    _slave: int = -1
    _thread: threading.Thread | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> Self:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass as they are
        self.device = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._serve, name=f"controller-sim {self.device}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self._master, view)
            view = view[written:]

    def _serve(self) -> None:
        reader = protocol.FrameReader()
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.1)
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            try:
                self.controller.serve_bytes(data, reader, self._send)
            except Disconnect:
                # a serial line cannot hang up: the partial frame stays on the wire, the next one resyncs
                reader.reset()
