"""The link against the emulator over a real pseudo-terminal pair and over TCP on 127.0.0.1, with each fault.

Each faulty run is seeded; its probabilities are high (20–30 % per frame) so every fault fires several
times in a few dozen requests, and every request must still end with the right answer.
"""

from __future__ import annotations

import random
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from app.provisioning import protocol
from app.provisioning.addresses import AddressPolicy
from app.provisioning.emulator import EmulatedController, Faults, PtyEndpoint, TcpEndpoint
from app.provisioning.link import (
    ControllerConnectionError,
    ControllerLink,
    ControllerProtocolError,
    ControllerRejected,
    ControllerTimeout,
)
from app.provisioning.protocol import ChannelConfig, Status, config_for_beacon

POLICY = AddressPolicy.from_strings(["/dev/pts/*"], ["127.0.0.1:1024-65535"], allow_loop=True)
CHANNELS = 8


@contextmanager
def served(transport: str, controller: EmulatedController) -> Iterator[str]:
    endpoint: TcpEndpoint | PtyEndpoint
    if transport == "tcp":
        endpoint = TcpEndpoint(controller).start()
        address = endpoint.address
    else:
        endpoint = PtyEndpoint(controller).start()
        address = endpoint.device
    try:
        yield address
    finally:
        endpoint.stop()


def _link(address: str, **kw: object) -> ControllerLink:
    options = {"reply_timeout_s": 0.1, "attempts": 8, "backoff_s": 0.005, "rng": random.Random(5)} | kw
    return ControllerLink(address, POLICY, **options)  # type: ignore[arg-type]


def _targets() -> list[ChannelConfig]:
    return [
        config_for_beacon("manchester", 10 + ch, None)
        if ch % 2
        else config_for_beacon("tone", 1500 + 250 * ch, ch)
        for ch in range(CHANNELS)
    ]


def _provision_all(link: ControllerLink, controller: EmulatedController) -> None:
    """Set, verify, commit and confirm every channel, repeating a channel until it reads back right."""
    for _ in range(10):
        pending = [(ch, target) for ch, target in enumerate(_targets()) if controller.persisted(ch) != target]
        if not pending:
            return
        for ch, target in pending:
            link.set_channel(ch, target)
        link.commit()
        for ch, target in pending:
            readback = link.read_channel(ch)
            assert readback.config == target or controller.persisted(ch) != target
    raise AssertionError("channels never converged")


TRANSPORTS = ["tcp", "pty"]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_identify_set_read_commit_on_a_clean_line(transport: str) -> None:
    controller = EmulatedController(CHANNELS, model="FPGA-8", firmware="3.2.1", seed=1)
    with served(transport, controller) as address, _link(address) as link:
        assert link.identify() == protocol.Identity(CHANNELS, "FPGA-8", "3.2.1")
        target = config_for_beacon("manchester_ext", 4242, 7)
        link.set_channel(3, target)
        readback = link.read_channel(3)
        assert readback.config == target and not readback.committed
        assert readback.waveform_crc == protocol.waveform_crc(target.waveform())
        link.commit()
        assert link.read_channel(3).committed
        assert controller.playing(3) == controller.persisted(3) == target
        assert link.stats.retries == 0


FAULTS = {
    "drop_request": Faults(drop_request=0.3),
    "drop_reply": Faults(drop_reply=0.3),
    "delay": Faults(delay=0.3, delay_s=0.15),  # longer than the 0.1 s reply timeout: the late reply is stale
    "corrupt_reply": Faults(corrupt_reply=0.3),
    "disconnect_mid_frame": Faults(disconnect_mid_frame=0.2),
}


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_every_fault_is_survived_with_the_right_answers(transport: str, fault: str) -> None:
    controller = EmulatedController(CHANNELS, seed=11, faults=FAULTS[fault])
    with served(transport, controller) as address, _link(address) as link:
        _provision_all(link, controller)
        # the truth, read from the controller's state, not from the link
        assert [controller.persisted(ch) for ch in range(CHANNELS)] == _targets()
        assert [controller.playing(ch) for ch in range(CHANNELS)] == _targets()
        fired = {
            "drop_request": controller.counts.dropped_requests,
            "drop_reply": controller.counts.dropped_replies,
            "delay": controller.counts.delayed,
            "corrupt_reply": controller.counts.corrupted,
            "disconnect_mid_frame": controller.counts.disconnects,
        }[fault]
        assert fired >= 2 and link.stats.retries >= 2
    if fault == "corrupt_reply":
        assert link.stats.rejected_frames >= 1
    if fault == "disconnect_mid_frame" and transport == "tcp":
        assert link.stats.reconnects >= 1


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_repeated_request_is_answered_from_the_cache_not_executed_twice(transport: str) -> None:
    controller = EmulatedController(CHANNELS, seed=3, faults=Faults(drop_reply=0.5))
    with served(transport, controller) as address, _link(address, attempts=12) as link:
        for ch in range(CHANNELS):
            link.set_channel(ch, _targets()[ch])
    assert controller.counts.duplicates_answered >= 2
    assert controller.requests_seen == CHANNELS + controller.counts.duplicates_answered


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_reboot_loses_exactly_the_uncommitted_state(transport: str) -> None:
    controller = EmulatedController(CHANNELS, seed=4)
    with served(transport, controller) as address, _link(address) as link:
        first, second = config_for_beacon("manchester", 1, None), config_for_beacon("manchester", 2, None)
        link.set_channel(0, first)
        link.commit()
        link.set_channel(0, second)
        link.set_channel(1, second)
        controller.reboot()
        assert link.read_channel(0).config == first and link.read_channel(0).committed
        assert link.read_channel(1).config == ChannelConfig(None, 0, 0, None)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_reboot_faults_are_survived_and_a_tcp_link_reconnects(transport: str) -> None:
    controller = EmulatedController(CHANNELS, seed=8, faults=Faults(reboot=0.15))
    with served(transport, controller) as address, _link(address, attempts=10) as link:
        _provision_all(link, controller)
        assert controller.counts.reboots >= 1
        assert [controller.persisted(ch) for ch in range(CHANNELS)] == _targets()
    if transport == "tcp":  # a reboot drops the TCP connection; a serial line just goes quiet
        assert link.stats.reconnects >= 1


def test_a_lying_controller_is_caught_by_read_back() -> None:
    controller = EmulatedController(CHANNELS, seed=9, faults=Faults(ack_without_apply=1.0))
    with served("tcp", controller) as address, _link(address) as link:
        target = config_for_beacon("tone", 3000, None)
        link.set_channel(2, target)  # acknowledged …
        assert link.read_channel(2).config != target  # … but not applied: only read-back tells
        assert controller.counts.lies == 1


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_refusals_carry_the_controller_status(transport: str) -> None:
    controller = EmulatedController(CHANNELS, seed=2)
    with served(transport, controller) as address, _link(address) as link:
        with pytest.raises(ControllerRejected, match="no such channel") as refused:
            link.set_channel(CHANNELS, config_for_beacon("tone", 3000, None))
        assert refused.value.status == Status.NO_SUCH_CHANNEL
        with pytest.raises(ControllerRejected, match="unsupported beacon"):
            link.set_channel(0, ChannelConfig("tone", 5, 0, None))  # 5 Hz: below any tone the decoders read


def test_connection_refused_is_a_connection_error() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # bound but not listening: connecting is refused
        with pytest.raises(ControllerConnectionError, match="cannot open"):
            _link(f"socket://127.0.0.1:{port}", attempts=2).identify()


def test_a_silent_controller_is_a_timeout() -> None:
    controller = EmulatedController(CHANNELS, seed=2, faults=Faults(drop_request=1.0))
    with (
        served("tcp", controller) as address,
        pytest.raises(ControllerTimeout, match="did not answer IDENTIFY"),
    ):
        _link(address, attempts=3).identify()


def test_nonsense_replies_are_protocol_errors_and_garbage_is_skipped() -> None:
    """A fake controller that sends garbage, then a well-framed reply whose payload is malformed."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def fake() -> None:
        conn, _ = server.accept()
        with conn:
            reader = protocol.FrameReader()
            while True:
                data = conn.recv(4096)
                if not data:
                    return
                for request in reader.feed(data):
                    conn.sendall(bytes(range(1, 200)) + b"\x00\xff\xfe\x00")  # garbage between delimiters
                    bad = protocol.reply_to(request, Status.OK, b"\x01")  # an identity must be ≥ 4 bytes
                    conn.sendall(protocol.encode_frame(bad))

    thread = threading.Thread(target=fake, daemon=True)
    thread.start()
    try:
        link = _link(f"socket://127.0.0.1:{port}")
        with pytest.raises(ControllerProtocolError, match="malformed reply"):
            link.identify()
        assert link.stats.rejected_frames >= 1
        link.close()
    finally:
        server.close()


def test_loop_echo_is_never_taken_for_a_reply() -> None:
    # pyserial's loop:// hands our own request back: a request frame, not a reply, so the link times out
    with pytest.raises(ControllerTimeout):
        _link("loop://", attempts=2, reply_timeout_s=0.05).identify()


def test_the_link_refuses_an_address_before_opening_anything() -> None:
    with pytest.raises(ValueError, match="allowlist"):
        ControllerLink("socket://127.0.0.1:22", AddressPolicy.from_strings([], ["127.0.0.1:4001"], False))


def _fake_controller(answer: object) -> tuple[socket.socket, str]:
    """A TCP controller whose replies ``answer(request)`` writes (bytes) for each request frame."""
    server = socket.create_server(("127.0.0.1", 0))

    def serve() -> None:
        conn, _ = server.accept()
        with conn:
            reader = protocol.FrameReader()
            while data := conn.recv(4096):
                for request in reader.feed(data):
                    conn.sendall(answer(request))  # type: ignore[operator]

    threading.Thread(target=serve, daemon=True).start()
    return server, f"socket://127.0.0.1:{server.getsockname()[1]}"


def test_stale_duplicated_and_reordered_replies_are_never_taken_for_the_answer() -> None:
    identity = protocol.pack_identity(protocol.Identity(4, "FAKE", "1"))

    def answer(request: protocol.Frame) -> bytes:
        stale = protocol.Frame(
            (request.seq - 1) & 0xFFFF, request.command | protocol.REPLY_BIT, b"\x00" + identity
        )
        wrong_command = protocol.Frame(request.seq, protocol.Command.READ | protocol.REPLY_BIT, b"\x00")
        right = protocol.reply_to(
            request, Status.OK, identity if request.command == protocol.Command.IDENTIFY else b""
        )
        # a late reply to the previous request, a reply to another command, then the answer, twice
        return b"".join(protocol.encode_frame(f) for f in (stale, wrong_command, right, right))

    server, address = _fake_controller(answer)
    try:
        with _link(address) as link:
            assert link.identify().model == "FAKE"
            link.commit()  # the duplicate of the IDENTIFY reply arrives first: ignored, not taken for COMMIT's
            assert link.stats.retries == 0
    finally:
        server.close()


def test_a_controllers_settings_cannot_make_a_job_endless() -> None:
    link = ControllerLink("loop://", POLICY, settings={"attempts": 10**9, "reply_timeout_s": 1e9})
    assert link.attempts == 20 and link.reply_timeout_s == 30.0
    link = ControllerLink("loop://", POLICY, settings={"attempts": "many", "reply_timeout_s": float("nan")})
    assert link.attempts == 5 and link.reply_timeout_s == 0.25
