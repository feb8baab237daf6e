"""Which controller addresses this server may open: serial device patterns and TCP host:port ranges.

A controller's address is stored by an admin and opened by the server, so it is checked against the
server's own configuration every time before :func:`serial.serial_for_url` sees it. Only three forms are
ever opened:

* a serial device path (``/dev/ttyUSB0``, ``/dev/serial/by-id/…``, ``COM3``) that matches one of the
  configured glob patterns, with no ``..`` and, on POSIX, whose resolved path is still under ``/dev``
  (a symlink out of ``/dev`` is refused);
* ``socket://host:port`` or ``rfc2217://host:port`` (no path, no query: pyserial's ``?logging=`` options
  stay unreachable) whose host and port match one of the configured TCP rules. A rule is
  ``host:port`` or ``host:low-high``; ``host`` is an IP address, a CIDR network or an exact hostname. A
  hostname address is only allowed by a rule naming that same hostname (no DNS lookup decides it);
* ``loop://`` (pyserial's in-memory loopback), only where the configuration allows it.

Every other pyserial URL handler (``spy://`` can write log files, ``hwgrep://`` picks any port, ``alt://``
chooses a backend) is refused, whatever the patterns say.
"""

from __future__ import annotations

import fnmatch
import ipaddress
import os
import re
from dataclasses import dataclass

_TCP_URL = re.compile(
    r"^(?P<scheme>socket|rfc2217)://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>\d{1,5})$"
)
_RULE = re.compile(
    r"^(?P<host>\[[0-9A-Fa-f:.]+\](?:/\d{1,3})?|[A-Za-z0-9.\-/]+):(?P<low>\d{1,5})(?:-(?P<high>\d{1,5}))?$"
)
_WINDOWS_PORT = re.compile(r"^COM\d{1,3}$")


class AddressNotAllowed(ValueError):
    """The address is not one this server's configuration lets it open (the message says why)."""


@dataclass(frozen=True)
class TcpRule:
    """One ``host:port`` or ``host:low-high`` rule."""

    network: ipaddress.IPv4Network | ipaddress.IPv6Network | None
    hostname: str | None
    low_port: int
    high_port: int

    @classmethod
    def parse(cls, rule: str) -> TcpRule:
        match = _RULE.match(rule.strip())
        if match is None:
            raise ValueError(f"TCP rule {rule!r} is not host:port or host:low-high")
        low = int(match["low"])
        high = int(match["high"] or low)
        if not 1 <= low <= high <= 65535:
            raise ValueError(f"TCP rule {rule!r}: ports must satisfy 1 ≤ low ≤ high ≤ 65535")
        host = match["host"].replace("[", "").replace("]", "")
        try:
            return cls(ipaddress.ip_network(host, strict=False), None, low, high)
        except ValueError:
            if "/" in host:
                raise ValueError(f"TCP rule {rule!r}: {host!r} is not a network") from None
            return cls(None, host.lower(), low, high)

    def allows(self, host: str, port: int) -> bool:
        if not self.low_port <= port <= self.high_port:
            return False
        if self.hostname is not None:
            return host.lower() == self.hostname
        try:
            return ipaddress.ip_address(host) in self.network  # type: ignore[operator]
        except ValueError:
            return False  # a hostname never matches a network rule


@dataclass(frozen=True)
class AddressPolicy:
    """The server's controller-address allowlist (from ``VLP_CONTROLLER_*`` settings)."""

    serial_patterns: tuple[str, ...] = ()
    tcp_rules: tuple[TcpRule, ...] = ()
    allow_loop: bool = False

    @classmethod
    def from_strings(
        cls,
        serial_patterns: list[str] | tuple[str, ...],
        tcp_rules: list[str] | tuple[str, ...],
        allow_loop: bool,
    ) -> AddressPolicy:
        return cls(tuple(serial_patterns), tuple(TcpRule.parse(rule) for rule in tcp_rules), allow_loop)

    def check(self, address: str) -> str:
        """Return ``address`` if this policy allows opening it; raise :class:`AddressNotAllowed` if not."""
        if address == "loop://":
            if self.allow_loop:
                return address
            raise AddressNotAllowed("loop:// is disabled on this server (VLP_CONTROLLER_ALLOW_LOOP)")
        if "://" in address:
            match = _TCP_URL.match(address)
            if match is None:
                scheme = address.split("://", 1)[0]
                if scheme in ("socket", "rfc2217"):
                    raise AddressNotAllowed(
                        f"{address!r}: a TCP controller address is {scheme}://host:port, with no path or query"
                    )
                raise AddressNotAllowed(
                    f"{address!r}: only serial devices, socket://host:port, rfc2217://host:port and loop:// "
                    f"are opened; {scheme}:// is not"
                )
            host = match["host"].strip("[]")
            port = int(match["port"])
            if any(rule.allows(host, port) for rule in self.tcp_rules):
                return address
            raise AddressNotAllowed(
                f"{host}:{port} is not in this server's controller TCP allowlist (VLP_CONTROLLER_TCP_ALLOW)"
            )
        return self._check_device(address)

    def _check_device(self, path: str) -> str:
        if ".." in path or "\x00" in path:
            raise AddressNotAllowed(f"{path!r}: a serial device path may not contain '..' or NUL")
        if not (path.startswith("/dev/") or _WINDOWS_PORT.match(path)):
            raise AddressNotAllowed(f"{path!r} is neither a device under /dev/ nor a COM port")
        if not any(fnmatch.fnmatchcase(path, pattern) for pattern in self.serial_patterns):
            raise AddressNotAllowed(
                f"{path!r} matches none of this server's serial device patterns (VLP_CONTROLLER_SERIAL_PATTERNS)"
            )
        if path.startswith("/dev/") and not os.path.realpath(path).startswith("/dev/"):
            raise AddressNotAllowed(f"{path!r} resolves outside /dev/")
        return path
