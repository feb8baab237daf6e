"""Request of a stereo fix: the JSON part that travels next to the left and right frames."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from app.api.schemas.camera_fixes import ImuReadingIn
from app.api.schemas.common import MAX_DB_ID, InputModel

#: most beacons a client may say its photodiode heard in one request
MAX_HEARD_BEACONS = 64


class HeardBeacon(InputModel):
    scheme: Literal["manchester", "manchester_ext", "tone"]
    value: int = Field(ge=0, le=2**31 - 1)


class StereoFixRequest(InputModel):
    """A stereo fix: the rig, the IMU (tilt required; heading optional with two or more lamps)."""

    stereo_rig_id: int = Field(ge=1, le=MAX_DB_ID)
    imu: ImuReadingIn = Field(
        description="The IMU: compass heading (clockwise from magnetic north) and tilt."
    )
    heard_beacons: list[HeardBeacon] | None = Field(
        None,
        max_length=MAX_HEARD_BEACONS,
        description="Beacons the client's photodiode received (Paper B's LED-ID): each triangulated lamp whose "
        "stripes do not decode may be any of them.",
    )
    method: Literal["ours", "paper_b"] = Field(
        "ours",
        description="ours: position and heading by weighted least squares over every lamp, the compass as a prior; "
        "paper_b: Paper B eq. 2 (one lamp) and §2.6 (two lamps, C = 50° heading check).",
    )
    centre: Literal["plain", "weighted"] = Field(
        "plain",
        description="Lamp centre: the outline fitted through lit rows, or Paper B's circularity-weighted one.",
    )
    pixel_sigma_px: float | None = Field(
        None, gt=0, le=50, description="1-σ of a lamp centre (px); default 0.5."
    )
    left_timestamp_s: float | None = Field(
        None, ge=0, le=1e12, description="Capture time of the left frame (s)."
    )
    right_timestamp_s: float | None = Field(
        None, ge=0, le=1e12, description="Capture time of the right frame (s)."
    )
    device_id: str | None = Field(None, min_length=1, max_length=200)

    @model_validator(mode="after")
    def _both_timestamps(self) -> StereoFixRequest:
        if (self.left_timestamp_s is None) != (self.right_timestamp_s is None):
            raise ValueError("give both left_timestamp_s and right_timestamp_s, or neither")
        return self
