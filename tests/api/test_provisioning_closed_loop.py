"""Provisioning closed loop (issue 13): the camera sees what the controllers play, not what the map says.

Paper A's room (9 ceiling LEDs, 8-bit Manchester beacons 1–9) is wired to two emulated controllers on
TCP. Every frame is rendered from the waveform each emulated channel *holds*
(``EmulatedController.playing(channel).waveform()``), never from the LED map, and posted to the camera
fix endpoint. So: before provisioning no LED can be identified; after it every LED is; after two LEDs'
beacons are swapped in the map the camera names them wrongly until a second job pushes the change, which
writes only those two channels.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.algorithms import geometry
from app.algorithms.beacons.waveform import BeaconWaveform
from app.config import Settings
from app.main import create_app
from app.provisioning.emulator import EmulatedController, TcpEndpoint
from app.provisioning.protocol import config_for_beacon
from app.simulation.camera import SimLed, SimOptions, simulate_frame
from app.simulation.scenes import paper_a_room
from tests.helpers.camera_api import CAMERA, TOLERANCE_M, compass, png, post_frame, profile_body
from tests.helpers.database import Database, Keys

SCENE = paper_a_room()
CHANNELS_PER_CONTROLLER = 8
#: phone lying flat, screen up, its top edge along venue +y: the image's long side (u) then runs along x
HEADING_DEG = 0.0
#: two stations 0.8 m above the floor (1.85 m below the lamps), halfway between two LED rows: each frame
#: holds two whole rows (6 lamps ≈ 163 px across, ≥ 48 px from the frame's edges), and the two frames
#: together all 9 LEDs
STATIONS_M = ((1.484, 1.078, 0.8), (1.484, 2.078, 0.8))
#: what an unconfigured channel does in these frames: drive its lamp steadily on (it still lights the
#: room; it only carries no beacon), so the lamps are there to detect but nothing is there to decode
#: (the slot time of a constant level is immaterial)
STEADY = BeaconWaveform(np.ones(1, dtype=np.int8), 80e-6)
#: the two LEDs whose beacons are swapped in the map (labels; both seen in the first station's frame)
SWAPPED = ("LED 1", "LED 5")
#: a beacon no LED of the room uses, held by one of the two for a moment during the swap (beacons are
#: unique per venue)
SPARE_BEACON = {"scheme": "manchester", "value": 200}
JOB_TIMEOUT_S = 10.0


@pytest.fixture
def loop_client(database: Database) -> Iterator[TestClient]:
    """The app allowed to open any unprivileged TCP port on this machine (the emulators' free ports)."""
    settings = Settings(
        database_url=database.url, log_json=False, bootstrap_admin_key=None, auth_enabled=True,
        controller_tcp_allow=["127.0.0.1:1024-65535"],
    )  # fmt: skip
    with TestClient(create_app(settings)) as test_client:
        yield test_client


@pytest.fixture
def emulators() -> Iterator[list[tuple[EmulatedController, TcpEndpoint]]]:
    """Two fault-free emulated controllers, each served on its own TCP port; stopped at teardown."""
    started: list[tuple[EmulatedController, TcpEndpoint]] = []
    try:
        for seed in (1301, 1302):
            controller = EmulatedController(CHANNELS_PER_CONTROLLER, seed=seed)
            started.append((controller, TcpEndpoint(controller).start()))
        yield started
    finally:
        for _, endpoint in started:
            endpoint.stop()


def _venue_wired_to(
    client: TestClient, keys: Keys, emulators: list[tuple[EmulatedController, TcpEndpoint]]
) -> tuple[int, int, dict[int, EmulatedController]]:
    """Paper A's room over the API, LED n on controller (n − 1) % 2, channel (n − 1) // 2.

    Returns the venue id, a camera profile id and the emulator behind each registered controller id.
    """
    venue = client.post(
        "/v1/venues",
        json={"name": SCENE.name, "size_x_m": SCENE.size_x_m, "size_y_m": SCENE.size_y_m,
              "size_z_m": SCENE.size_z_m, "y_axis_azimuth_deg": SCENE.y_axis_azimuth_deg},
        headers=keys.admin,
    )  # fmt: skip
    assert venue.status_code == 201, venue.text
    by_controller_id: dict[int, EmulatedController] = {}
    for i, (controller, endpoint) in enumerate(emulators):
        created = client.post(
            "/v1/controllers",
            json={"name": f"ceiling {i}", "address": endpoint.address, "settings": {}},
            headers=keys.admin,
        )
        assert created.status_code == 201, created.text
        by_controller_id[created.json()["id"]] = controller
    controller_ids = list(by_controller_id)
    leds = [
        {"label": led.label, "x_m": led.x_m, "y_m": led.y_m, "z_m": led.z_m, "diameter_m": led.diameter_m,
         "beacon": {"scheme": led.beacon_scheme, "value": led.beacon_value},
         "controller_id": controller_ids[n % 2], "channel": n // 2}
        for n, led in enumerate(SCENE.leds)
    ]  # fmt: skip
    put = client.put(
        f"/v1/venues/{venue.json()['id']}/leds", json={"leds": leds}, headers={**keys.admin, "If-Match": "*"}
    )
    assert put.status_code == 200, put.text
    profile = client.post("/v1/camera-profiles", json=profile_body(), headers=keys.admin)
    assert profile.status_code == 201, profile.text
    return venue.json()["id"], profile.json()["id"], by_controller_id


def _led_map(client: TestClient, keys: Keys, venue_id: int) -> list[dict[str, Any]]:
    response = client.get(f"/v1/venues/{venue_id}/leds", headers=keys.viewer)
    assert response.status_code == 200, response.text
    return response.json()["leds"]


def _lamps_as_played(leds: list[dict[str, Any]], emulators: dict[int, EmulatedController]) -> list[SimLed]:
    """The room's lamps where the map puts them, each blinking what its controller channel plays now.

    Only positions and sizes come from the map (the lamps do not move); the waveform comes from the
    emulator, and the truth's beacon fields say what it plays (manchester 0 for a steady lamp).
    """
    lamps = []
    for led in leds:
        playing = emulators[led["controller_id"]].playing(led["channel"])
        waveform = None if playing is None else playing.waveform()
        lamps.append(
            SimLed(
                led_id=led["id"], position_world_m=np.array([led["x_m"], led["y_m"], led["z_m"]]),
                diameter_m=led["diameter_m"], waveform=STEADY if waveform is None else waveform,
                beacon_scheme=playing.scheme if playing is not None and playing.scheme else "manchester",
                beacon_value=playing.value if playing is not None else 0,
            )
        )  # fmt: skip
    return lamps


def _camera_fix(
    client: TestClient,
    keys: Keys,
    venue_id: int,
    profile_id: int,
    lamps: list[SimLed],
    station: int,
    seed: int,
) -> tuple[dict[str, Any], dict[int, dict[str, Any] | None], np.ndarray]:
    """Render one frame at a station and post it: the fix, what it reports of each whole lamp, the true position.

    A reported LED is matched to the lamp whose true image centre lies within its radius (lamps are
    ≈ 163 px across and ≥ 800 px apart here, so the match is unambiguous); a whole lamp the fix does not
    report maps to None. Keys are the lamps' own LED ids (the LED records whose positions they sit at).
    """
    position_m = np.array(STATIONS_M[station])
    R_world_cam = geometry.R_world_front_camera(HEADING_DEG)
    frame = simulate_frame(
        CAMERA, lamps, R_world_cam, position_m, options=SimOptions(), rng=np.random.default_rng(seed)
    )
    whole = [truth for truth in frame.leds if truth.fully_inside]
    assert len(whole) == 6, [t.led_id for t in whole]  # the station geometry above: two whole rows
    params = {
        "camera_profile_id": profile_id,
        "imu": {"heading_deg": compass(HEADING_DEG), "pitch_deg": 0, "roll_deg": 0},
    }
    response = post_frame(client, keys, venue_id, png(frame.image), params)
    assert response.status_code == 200, response.text
    fix = response.json()
    reported: dict[int, dict[str, Any] | None] = {truth.led_id: None for truth in whole}
    for observed in fix["leds"]:
        pixel = np.array([observed["pixel_u_px"], observed["pixel_v_px"]])
        for truth in whole:
            if np.linalg.norm(pixel - truth.rendered_centre_px) < truth.diameter_px / 2:
                reported[truth.led_id] = observed
    return fix, reported, position_m


def _named(reported: dict[int, dict[str, Any] | None]) -> dict[int, int | None]:
    """Each whole lamp's LED id as the fix named it (None: not reported, or not decoded)."""
    return {
        lamp_id: None if observed is None else observed["led_id"] for lamp_id, observed in reported.items()
    }


def _position(fix: dict[str, Any]) -> np.ndarray:
    return np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])


def _provision(client: TestClient, keys: Keys, venue_id: int) -> dict[str, Any]:
    """POST a job for the whole venue and poll it until it ends."""
    created = client.post(f"/v1/venues/{venue_id}/provisioning", json={}, headers=keys.admin)
    assert created.status_code == 202, created.text
    location = created.headers["location"]
    assert location == f"/v1/venues/{venue_id}/provisioning/{created.json()['id']}"
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while True:
        job = client.get(location, headers=keys.admin)
        assert job.status_code == 200, job.text
        if job.json()["status"] in ("succeeded", "failed"):
            return job.json()
        assert time.monotonic() < deadline, f"job still {job.json()['status']} after {JOB_TIMEOUT_S} s"
        time.sleep(0.05)


def _patch_beacon(client: TestClient, keys: Keys, venue_id: int, led_id: int, beacon: dict[str, Any]) -> None:
    """Change one LED's beacon under If-Match: the ETag read with the LED (the map version it is in)."""
    url = f"/v1/venues/{venue_id}/leds/{led_id}"
    etag = client.get(url, headers=keys.viewer).headers["etag"]
    patched = client.patch(url, json={"beacon": beacon}, headers={**keys.admin, "If-Match": etag})
    assert patched.status_code == 200, patched.text
    assert patched.headers["etag"] != etag  # the map version moved


def test_camera_fixes_follow_what_the_controllers_were_provisioned_with(
    loop_client: TestClient, keys: Keys, emulators: list[tuple[EmulatedController, TcpEndpoint]]
) -> None:
    client = loop_client
    venue_id, profile_id, by_controller = _venue_wired_to(client, keys, emulators)
    leds = _led_map(client, keys, venue_id)
    led_id = {led["label"]: led["id"] for led in leds}

    # 1. nothing provisioned: every channel plays nothing; the camera sees all six whole lamps (steady)
    # and names none of them, so the frames below show what the controllers hold, not the map
    assert all(by_controller[led["controller_id"]].playing(led["channel"]) is None for led in leds)
    lamps = _lamps_as_played(leds, by_controller)
    fix, reported, _ = _camera_fix(client, keys, venue_id, profile_id, lamps, 0, 41)
    assert fix["position"] is None and fix["no_fix_reason"], fix
    assert all(observed is not None for observed in reported.values()), reported  # each whole lamp detected
    assert all(observed["led_id"] is None and not observed["used"] for observed in fix["leds"]), fix["leds"]

    # 2. provision the whole venue: every LED done, written (none held before), and committed
    job = _provision(client, keys, venue_id)
    assert job["status"] == "succeeded", job
    assert [item["status"] for item in job["items"]] == ["done"] * len(SCENE.leds), job["items"]
    assert not any(item["already_held"] for item in job["items"]), job["items"]
    for led in leds:
        controller = by_controller[led["controller_id"]]
        target = config_for_beacon(led["beacon"]["scheme"], led["beacon"]["value"], None)
        assert controller.playing(led["channel"]) == target == controller.persisted(led["channel"])

    # 3. frames of what the controllers now play: every whole lamp named as its own LED and used, the fix
    # on the truth. TOLERANCE_M (1.5 cm, tests/helpers/camera_api.py): pose fixes on these 1080p frames are
    # sub-centimetre, plus a margin for detector bias; a mis-named lamp would be off by ≥ 1 m
    lamps = _lamps_as_played(leds, by_controller)
    seen: set[int] = set()
    for station, seed in ((0, 42), (1, 43)):
        fix, reported, truth_m = _camera_fix(client, keys, venue_id, profile_id, lamps, station, seed)
        assert _named(reported) == {lamp_id: lamp_id for lamp_id in reported}, _named(reported)
        assert all(observed is not None and observed["used"] for observed in reported.values()), fix["leds"]
        assert np.linalg.norm(_position(fix) - truth_m) < TOLERANCE_M, (fix["position"], truth_m)
        seen |= set(reported)
    assert seen == set(led_id.values())  # the two frames together saw, and named, all 9 LEDs

    # 4. swap the beacons of two LEDs in the map (through a spare beacon: beacons are unique per venue)
    first, second = (led_id[label] for label in SWAPPED)
    beacon_of = {led["id"]: led["beacon"] for led in leds}
    _patch_beacon(client, keys, venue_id, first, SPARE_BEACON)
    _patch_beacon(client, keys, venue_id, second, beacon_of[first])
    _patch_beacon(client, keys, venue_id, first, beacon_of[second])
    remapped = _led_map(client, keys, venue_id)
    swapped_map = {**beacon_of, first: beacon_of[second], second: beacon_of[first]}
    assert {led["id"]: led["beacon"] for led in remapped} == swapped_map

    # the controllers still play the old beacons, so under the new map the camera names each swapped lamp
    # as the other LED; the pose solver sees those two disagree with the other lamps' geometry and rejects
    # them, and fixes from the four lamps that still agree
    fix, reported, truth_m = _camera_fix(
        client, keys, venue_id, profile_id, _lamps_as_played(remapped, by_controller), 0, 44
    )
    named = _named(reported)
    assert named[first] == second and named[second] == first, named
    for lamp_id in (first, second):
        observed = reported[lamp_id]
        assert observed is not None and not observed["used"], observed
        assert "disagrees with the other LEDs' geometry" in observed["rejected_reason"], observed
    for lamp_id in set(reported) - {first, second}:
        observed = reported[lamp_id]
        assert observed is not None and observed["led_id"] == lamp_id and observed["used"], observed
    assert np.linalg.norm(_position(fix) - truth_m) < TOLERANCE_M, (fix["position"], truth_m)

    # 5. re-provision: only the two re-mapped channels are written, the seven others are already held
    job = _provision(client, keys, venue_id)
    assert job["status"] == "succeeded", job
    assert all(item["status"] == "done" for item in job["items"]), job["items"]
    written = {item["led_id"] for item in job["items"] if not item["already_held"]}
    assert written == {first, second}, job["items"]
    assert all(item["attempts"] == 0 for item in job["items"] if item["already_held"]), job["items"]

    # frames of what the controllers play now: every lamp named right under the new map, used, on the truth
    lamps = _lamps_as_played(remapped, by_controller)
    for station, seed in ((0, 45), (1, 46)):
        fix, reported, truth_m = _camera_fix(client, keys, venue_id, profile_id, lamps, station, seed)
        assert _named(reported) == {lamp_id: lamp_id for lamp_id in reported}, _named(reported)
        assert all(observed is not None and observed["used"] for observed in reported.values()), fix["leds"]
        assert np.linalg.norm(_position(fix) - truth_m) < TOLERANCE_M, (fix["position"], truth_m)
