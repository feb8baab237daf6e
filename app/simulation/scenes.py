"""The three papers' rooms as plain data: used by the demo, the simulators and the benchmarks.

Coordinates are in our venue frame (right-handed, metres, z up, floor z = 0).

* **Paper A** (Liu et al., JEIT 2022) gives its room with the origin at the north-west corner, x east
  and y *south* — with z up that frame is left-handed. We keep its numbers unchanged (so its worked
  navigation example reads the same) in our right-handed frame and say the venue's +y axis points
  south (``y_axis_azimuth_deg = 180``); then +x points *west*. Our room is the paper's mirror image:
  no distance, position error or route length changes, only compass words do (a leg the paper calls
  "east" is "west" here).
  The LED grid lines x = 0.465, 1.484 and y = 1.578 are the paper's (§6.4); the third column and the
  outer rows follow from its "neighbours about equally spaced" (spacing 1.019 m in x, 1.0 m in y).
* **Paper B** (Sun et al., OPE 2020): a corridor, ceiling 3.1 m, Ø 7 cm downlights in pairs 0.6 m apart,
  pair centres 2.5 m apart along the corridor. The corridor's length and width are ours.
* **Paper C** (Wang et al., AOS 2018, Table 1): a 3 × 3 × 4 m room, 5 W LEDs with θ½ = 60° (m = 1) at the
  four ceiling corners. The lampshade diameter is not given; 10 cm is ours.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.algorithms.beacons.waveform import waveform_for_beacon
from app.algorithms.venue import MapLed, VenueSnapshot
from app.simulation.camera import SimLed


@dataclass(frozen=True)
class SceneLed:
    label: str
    x_m: float
    y_m: float
    z_m: float
    diameter_m: float
    beacon_scheme: str
    beacon_value: int
    tx_power_w: float | None = None
    half_power_angle_deg: float | None = None
    cdma_code_index: int | None = None


@dataclass(frozen=True)
class Scene:
    name: str
    description: str
    size_x_m: float
    size_y_m: float
    size_z_m: float
    y_axis_azimuth_deg: float
    leds: tuple[SceneLed, ...] = field(default_factory=tuple)
    #: the photodiode model error ε the venue states (VenueSnapshot.pd_model_error_rel; service default 10 %)
    pd_model_error_rel: float = 0.1


PAPER_A_GRID_X_M = (0.465, 1.484, 2.503)
PAPER_A_GRID_Y_M = (0.578, 1.578, 2.578)
PAPER_A_CEILING_M = 2.65
PAPER_A_LAMPSHADE_M = 0.20


def paper_a_room() -> Scene:
    """Paper A's 3.2 × 3.0 × 2.65 m room, 9 LEDs Ø 20 cm, numbered 1–9 row by row from the NW corner."""
    leds = []
    number = 1
    for y in PAPER_A_GRID_Y_M:
        for x in PAPER_A_GRID_X_M:
            leds.append(
                SceneLed(
                    label=f"LED {number}",
                    x_m=x,
                    y_m=y,
                    z_m=PAPER_A_CEILING_M,
                    diameter_m=PAPER_A_LAMPSHADE_M,
                    beacon_scheme="manchester",
                    beacon_value=number,
                )
            )
            number += 1
    return Scene(
        name="Paper A room",
        description=(
            "Liu et al. 2022 camera VLP testbed: 3x3 LED grid, CXA1512 lamps, 20 cm lampshades, 8-bit "
            "Manchester beacons. Paper A's coordinates kept: +y points south, so +x points west (a mirror image)."
        ),
        size_x_m=3.2,
        size_y_m=3.0,
        size_z_m=PAPER_A_CEILING_M,
        y_axis_azimuth_deg=180.0,
        leds=tuple(leds),
    )


PAPER_B_CEILING_M = 3.1
PAPER_B_PAIR_SPACING_M = 0.6
PAPER_B_GROUP_SPACING_M = 2.5


def paper_b_corridor() -> Scene:
    """Paper B's corridor: 4 pairs of Ø 7 cm downlights, 0.6 m apart, pair centres every 2.5 m."""
    leds = []
    number = 1
    for group in range(4):
        centre_x = 1.5 + group * PAPER_B_GROUP_SPACING_M
        for side in (-0.5, 0.5):
            leds.append(
                SceneLed(
                    label=f"D{number}",
                    x_m=round(centre_x + side * PAPER_B_PAIR_SPACING_M, 6),
                    y_m=1.25,
                    z_m=PAPER_B_CEILING_M,
                    diameter_m=0.07,
                    beacon_scheme="manchester",
                    beacon_value=number,
                )
            )
            number += 1
    return Scene(
        name="Paper B corridor",
        description="Sun et al. 2020 binocular VLP corridor: Ø 7 cm downlights in pairs 0.6 m apart at 3.1 m.",
        size_x_m=12.0,
        size_y_m=2.5,
        size_z_m=PAPER_B_CEILING_M,
        y_axis_azimuth_deg=0.0,
        leds=tuple(leds),
    )


def paper_c_room() -> Scene:
    """Paper C's Table 1 room: 3 × 3 × 4 m, 5 W Lambertian (m = 1) LEDs at the ceiling corners."""
    corners = ((0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0))
    leds = tuple(
        SceneLed(
            label=f"LED {i + 1}",
            x_m=x,
            y_m=y,
            z_m=4.0,
            diameter_m=0.10,
            beacon_scheme="manchester",
            beacon_value=i + 1,
            tx_power_w=5.0,
            half_power_angle_deg=60.0,
            cdma_code_index=i,
        )
        for i, (x, y) in enumerate(corners)
    )
    return Scene(
        name="Paper C room",
        description="Wang et al. 2018 photodiode RSS room (Table 1): four 5 W LEDs at the ceiling corners, CDMA.",
        size_x_m=3.0,
        size_y_m=3.0,
        size_z_m=4.0,
        y_axis_azimuth_deg=0.0,
        leds=leds,
        # Paper C's room is a simulation of the exact Lambertian model (noise only): no model error to state
        pd_model_error_rel=0.0,
    )


TONE_RIG_CEILING_M = 2.8
TONE_RIG_LAMPSHADE_M = 0.15
TONE_RIG_FREQUENCIES_HZ = (2000, 2500, 3000, 3500, 4000)


def tone_rig() -> Scene:
    """A frequency-tone rig like the public ones real phone photos come from: five Ø 15 cm lamps at 2–4 kHz.

    Ours (no paper): a 4 × 3 × 2.8 m room; the lamps sit on a quincunx, two pairs 1 m apart along y and
    one lamp between them, so a phone whose rows run along y sees lamps one above the other along its
    readout direction.
    """
    positions = ((1.4, 1.0), (2.6, 1.0), (2.0, 1.5), (1.4, 2.0), (2.6, 2.0))
    leds = tuple(
        SceneLed(
            label=f"tone {f} Hz",
            x_m=x,
            y_m=y,
            z_m=TONE_RIG_CEILING_M,
            diameter_m=TONE_RIG_LAMPSHADE_M,
            beacon_scheme="tone",
            beacon_value=f,
        )
        for (x, y), f in zip(positions, TONE_RIG_FREQUENCIES_HZ, strict=True)
    )
    return Scene(
        name="Tone rig",
        description="Five lamps playing 2.0–4.0 kHz square waves (Luxapose-style frequency ids), 0.5 kHz apart.",
        size_x_m=4.0, size_y_m=3.0, size_z_m=TONE_RIG_CEILING_M, y_axis_azimuth_deg=0.0, leds=leds,
    )  # fmt: skip


def tone_hall() -> Scene:
    """Nine Ø 20 cm lamps on a 1.2 m grid playing 1–9 kHz tones (1 kHz apart), ceiling 3.0 m (ours)."""
    leds = tuple(
        SceneLed(
            label=f"tone {1000 * (3 * j + i + 1)} Hz",
            x_m=0.8 + 1.2 * i,
            y_m=0.8 + 1.2 * j,
            z_m=3.0,
            diameter_m=0.20,
            beacon_scheme="tone",
            beacon_value=1000 * (3 * j + i + 1),
        )
        for j in range(3)
        for i in range(3)
    )
    return Scene(
        name="Tone hall",
        description="A 4 × 4 × 3 m hall with nine lamps at 1–9 kHz: the whole tone band phones can read.",
        size_x_m=4.0, size_y_m=4.0, size_z_m=3.0, y_axis_azimuth_deg=30.0, leds=leds,
    )  # fmt: skip


def demo_scenes() -> tuple[Scene, ...]:
    return (paper_a_room(), paper_b_corridor(), paper_c_room())


def scene_snapshot(scene: Scene, *, venue_id: int = 1, map_version: int = 1) -> VenueSnapshot:
    """The scene as the pipelines see a stored venue: LED ids 1..N in scene order."""
    leds = tuple(
        MapLed(
            id=led_id,
            beacon_scheme=led.beacon_scheme,
            beacon_value=led.beacon_value,
            x_m=led.x_m,
            y_m=led.y_m,
            z_m=led.z_m,
            diameter_m=led.diameter_m,
            tx_power_w=led.tx_power_w,
            half_power_angle_deg=led.half_power_angle_deg,
            cdma_code_index=led.cdma_code_index,
        )
        for led_id, led in enumerate(scene.leds, start=1)
    )
    return VenueSnapshot(
        id=venue_id, map_version=map_version, size_x_m=scene.size_x_m, size_y_m=scene.size_y_m,
        size_z_m=scene.size_z_m, y_axis_azimuth_deg=scene.y_axis_azimuth_deg, leds=leds,
        pd_model_error_rel=scene.pd_model_error_rel,
    )  # fmt: skip


def scene_leds(scene: Scene) -> tuple[list[SimLed], list[MapLed]]:
    """The scene's LEDs for the camera simulator and as the pipelines' LED map (ids 1..N in scene order)."""
    mapped = list(scene_snapshot(scene).leds)
    # the simulator's lamps from the scene itself (every scene LED has a beacon and a diameter), ids as mapped
    sim = [
        SimLed(
            led_id=mapped_led.id,
            position_world_m=np.array([led.x_m, led.y_m, led.z_m]),
            diameter_m=led.diameter_m,
            waveform=waveform_for_beacon(led.beacon_scheme, led.beacon_value),
            beacon_scheme=led.beacon_scheme,
            beacon_value=led.beacon_value,
        )
        for led, mapped_led in zip(scene.leds, mapped, strict=True)
    ]
    return sim, mapped
