"""The controller-address allowlist: what the server may open, and everything it must refuse."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app.provisioning.addresses import AddressNotAllowed, AddressPolicy, TcpRule

POLICY = AddressPolicy.from_strings(
    ["/dev/ttyUSB*", "/dev/serial/by-id/*", "COM*"],
    ["127.0.0.1:4001-4099", "10.0.4.0/24:4001", "ctrl-7.lan:5000", "[::1]:4001"],
    allow_loop=False,
)


@pytest.mark.parametrize(
    "address",
    [
        "/dev/ttyUSB0",
        "COM3",
        "socket://127.0.0.1:4001",
        "socket://127.0.0.1:4099",
        "rfc2217://10.0.4.200:4001",
        "socket://ctrl-7.lan:5000",
        "socket://CTRL-7.lan:5000",
        "socket://[::1]:4001",
    ],
)
def test_allowed_addresses(address: str) -> None:
    assert POLICY.check(address) == address


@pytest.mark.parametrize(
    ("address", "why"),
    [
        ("/etc/passwd", "neither a device"),
        ("/dev/sda", "matches none"),
        ("/dev/ttyUSB0/../../etc/shadow", r"'\.\.'"),
        ("/dev/ttyUSB0\x00", "NUL"),
        ("socket://127.0.0.1:6379", "not in this server's controller TCP allowlist"),  # Redis on this machine
        ("socket://127.0.0.1:5432", "allowlist"),  # PostgreSQL
        ("socket://10.0.5.1:4001", "allowlist"),
        ("socket://10.0.4.1:4002", "allowlist"),
        ("socket://ctrl-8.lan:5000", "allowlist"),
        ("socket://localhost:4001", "allowlist"),  # a hostname never matches an IP rule (no DNS decides)
        ("socket://127.0.0.1:4001?logging=debug", "no path or query"),
        ("socket://127.0.0.1:4001/x", "no path or query"),
        ("spy:///dev/ttyUSB0?file=/tmp/x.log", "spy:// is not"),
        ("hwgrep://.*", "hwgrep:// is not"),
        ("alt:///dev/ttyUSB0?class=PosixPollSerial", "alt:// is not"),
        ("loop://", "loop:// is disabled"),
        ("loop://?logging=debug", "loop:// is not"),
    ],
)
def test_refused_addresses(address: str, why: str) -> None:
    with pytest.raises(AddressNotAllowed, match=why):
        POLICY.check(address)


def test_a_symlink_out_of_dev_is_refused(tmp_path: Path) -> None:
    # a pattern cannot be fooled by a link whose target is an ordinary file
    if not os.access("/dev", os.W_OK):
        policy = AddressPolicy.from_strings([str(tmp_path / "*")], [], False)
        with pytest.raises(AddressNotAllowed, match="neither a device"):
            policy.check(str(tmp_path / "ttyUSB0"))
        return
    link = Path("/dev/ttyVLPTEST-link")
    link.symlink_to(tmp_path / "secret")
    try:
        with pytest.raises(AddressNotAllowed, match="resolves outside /dev/"):
            AddressPolicy.from_strings(["/dev/ttyVLPTEST*"], [], False).check(str(link))
    finally:
        link.unlink()


def test_loop_is_allowed_only_when_configured() -> None:
    assert AddressPolicy(allow_loop=True).check("loop://") == "loop://"


@pytest.mark.parametrize(
    "rule", ["127.0.0.1", "127.0.0.1:0", "127.0.0.1:5-4", "10.0.0.0/33:1", "a b:1", "h:70000"]
)
def test_bad_rules_are_refused(rule: str) -> None:
    with pytest.raises(ValueError):
        TcpRule.parse(rule)
