"""Transmitter-controller schemas."""

from __future__ import annotations

import re
from datetime import datetime
from typing import Any

from pydantic import Field, field_validator

from app.api.schemas.common import InputModel, ReadModel, UpdateModel

# What pyserial's serial_for_url opens, plus our simulator scheme.
_ADDRESS_PATTERN = re.compile(
    r"^(/dev/[\w./-]+|COM\d+|(socket|rfc2217)://[\w.\-\[\]:]+:\d{1,5}([/?].*)?|loop://.*|spy://.+|vlpsim://.*)$"
)


def _check_address(address: str) -> str:
    port = re.match(r"^(socket|rfc2217)://[^/?]*:(\d{1,5})", address)
    if (
        ".." in address
        or (port and not 1 <= int(port.group(2)) <= 65535)
        or not _ADDRESS_PATTERN.match(address)
    ):
        raise ValueError(
            "address must be a serial device (/dev/ttyUSB0, COM3) or a URL: socket://host:port, "
            "rfc2217://host:port, loop://, spy://…, vlpsim://"
        )
    return address


class ControllerCreate(InputModel):
    name: str = Field(min_length=1, max_length=200)
    address: str = Field(max_length=500, examples=["/dev/ttyUSB0", "socket://10.0.0.7:4001"])
    settings: dict[str, Any] = Field(
        default_factory=dict, description="Transport settings, e.g. {'baudrate': 115200, 'timeout_s': 1}."
    )

    @field_validator("address")
    @classmethod
    def _address_ok(cls, value: str) -> str:
        return _check_address(value)


class ControllerUpdate(UpdateModel):
    name: str | None = Field(None, min_length=1, max_length=200)
    address: str | None = Field(None, max_length=500)
    settings: dict[str, Any] | None = None

    @field_validator("address")
    @classmethod
    def _address_ok(cls, value: str | None) -> str | None:
        return None if value is None else _check_address(value)


class ControllerRead(ReadModel):
    id: int
    name: str
    address: str
    settings: dict[str, Any]
    led_count: int
    created_at: datetime
    updated_at: datetime
