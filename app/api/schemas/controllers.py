"""Transmitter-controller schemas (one type per field, shared by create and update)."""

from __future__ import annotations

import re
from datetime import datetime
from typing import Annotated, Any

from pydantic import AfterValidator, Field

from app.api.schemas.common import InputModel, ReadModel, RecordName, UpdateModel

# The forms app.provisioning.addresses opens (the server's allowlist then decides which devices and hosts).
_ADDRESS_PATTERN = re.compile(r"^(/dev/[\w./-]+|COM\d+|(socket|rfc2217)://[\w.\-\[\]:]+:\d{1,5}|loop://)$")


def _check_address(address: str) -> str:
    port = re.match(r"^(socket|rfc2217)://[^/?]*:(\d{1,5})", address)
    if (
        ".." in address
        or (port and not 1 <= int(port.group(2)) <= 65535)
        or not _ADDRESS_PATTERN.match(address)
    ):
        raise ValueError(
            "address must be a serial device (/dev/ttyUSB0, COM3) or a URL: socket://host:port, "
            "rfc2217://host:port or loop://"
        )
    return address


#: a controller's address: a serial device or a URL that ``serial.serial_for_url`` opens
Address = Annotated[
    str,
    Field(max_length=500, examples=["/dev/ttyUSB0", "socket://10.0.0.7:4001"]),
    AfterValidator(_check_address),
]
#: one transport setting's value: what pyserial's port settings are (a number, a word, a flag or null)
SettingValue = str | int | float | bool | None
#: most settings a controller may carry (pyserial has about a dozen)
MAX_SETTINGS = 64
TransportSettings = Annotated[
    dict[str, SettingValue],
    Field(
        max_length=MAX_SETTINGS,
        description="Transport settings, e.g. {'baudrate': 115200, 'timeout_s': 1}: names to numbers, "
        "words, flags or null (no nested objects or lists).",
    ),
]


class ControllerCreate(InputModel):
    name: RecordName
    address: Address
    settings: TransportSettings = Field(default_factory=dict)


class ControllerUpdate(UpdateModel):
    name: RecordName | None = None
    address: Address | None = None
    settings: TransportSettings | None = None


class ControllerRead(ReadModel):
    id: int
    name: str
    address: str
    settings: dict[str, Any]
    led_count: int
    created_at: datetime
    updated_at: datetime
