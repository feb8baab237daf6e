"""Camera-fix request options and response fields: rotation, decoder/scheme checks, stated accuracy,
notes, what ran, the venue's map accuracy. Simulated frames in, fixes compared with the truth."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from tests.helpers.api import assert_problem, led
from tests.helpers.camera_api import TOLERANCE_M, compass, png, post_frame, simulate
from tests.helpers.database import Keys


def _position(fix: dict[str, Any]) -> np.ndarray:
    return np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])


def test_a_portrait_upload_of_a_landscape_profile_is_turned_back(
    client: TestClient, keys: Keys, room: dict
) -> None:
    image, truth = simulate(21, (1.3, 1.4, 1.2), heading_deg=60.0)
    params = {"camera_profile_id": room["profile"]["id"], "imu": {"heading_deg": compass(60.0), "pitch_deg": 0,
                                                                  "roll_deg": 0}}  # fmt: skip
    venue_id = room["venue"]["id"]
    landscape = post_frame(client, keys, venue_id, png(image), params).json()
    # a rear camera held upright delivers the sensor image turned 90° clockwise: the default
    portrait = post_frame(client, keys, venue_id, png(np.rot90(image, -1)), params).json()
    # any other turn must be stated
    turned = post_frame(
        client, keys, venue_id, png(np.rot90(image, 1)), {**params, "rotation_deg": 270}
    ).json()
    upside_down = post_frame(
        client, keys, venue_id, png(np.rot90(image, 2)), {**params, "rotation_deg": 180}
    ).json()
    for fix in (landscape, portrait, turned, upside_down):
        assert fix["position"] is not None, fix["no_fix_reason"]
        # the same pixels after the turn back: the same fix as the landscape frame (to round-off)
        assert np.linalg.norm(_position(fix) - truth) < TOLERANCE_M
        assert np.linalg.norm(_position(fix) - _position(landscape)) < 1e-6
    # lamp pixels are reported in the uploaded frame's coordinates: a 90° clockwise turn maps (u, v) of
    # the sensor image to (H − 1 − v, u)
    height = image.shape[0]
    for a, b in zip(landscape["leds"], portrait["leds"], strict=True):
        assert abs(b["pixel_u_px"] - (height - 1 - a["pixel_v_px"])) < 1e-6
        assert abs(b["pixel_v_px"] - a["pixel_u_px"]) < 1e-6


def test_a_wrong_rotation_or_a_cropped_frame_is_422(client: TestClient, keys: Keys, room: dict) -> None:
    image, _ = simulate(22, (1.3, 1.4, 1.2), heading_deg=60.0)
    params = {"camera_profile_id": room["profile"]["id"]}
    venue_id = room["venue"]["id"]
    # a landscape frame said to be turned by 90°: after the turn back it is portrait, not the profile's shape
    assert_problem(
        post_frame(client, keys, venue_id, png(image), {**params, "rotation_deg": 90}), 422, "aspect"
    )
    assert_problem(post_frame(client, keys, venue_id, png(image[:, :1000]), params), 422, "aspect")
    assert_problem(post_frame(client, keys, venue_id, png(image), {**params, "rotation_deg": 45}), 422)


def test_a_decoder_that_cannot_read_the_venue_is_422_naming_what_it_reads(
    client: TestClient, keys: Keys, room: dict
) -> None:
    venue = client.post(
        "/v1/venues",
        json={"name": "tone hall", "size_x_m": 4, "size_y_m": 4, "size_z_m": 3},
        headers=keys.admin,
    ).json()
    tone_led = {**led(2.0, 2.0, 0), "z_m": 3.0, "beacon": {"scheme": "tone", "value": 3000}}
    assert client.post(f"/v1/venues/{venue['id']}/leds", json=tone_led, headers=keys.admin).status_code == 201
    image, _ = simulate(23, (1.3, 1.4, 1.2), heading_deg=60.0)
    for decoder in ("fwr", "classic"):
        response = post_frame(client, keys, venue["id"], png(image),
                              {"camera_profile_id": room["profile"]["id"], "decoder": decoder})  # fmt: skip
        problem = assert_problem(response, 422, "reads only manchester")
        assert "tone" in problem["detail"]
    # and Luxapose's tone decoder on the Manchester room
    response = post_frame(client, keys, room["venue"]["id"], png(image),
                          {"camera_profile_id": room["profile"]["id"], "decoder": "fft"})  # fmt: skip
    assert_problem(response, 422, "reads only tone")


def test_stated_accuracy_is_used_by_pose_and_refused_by_the_paper_solvers(
    client: TestClient, keys: Keys, room: dict
) -> None:
    image, truth = simulate(24, (1.1, 1.2, 1.0), heading_deg=120.0)
    base = {"camera_profile_id": room["profile"]["id"],
            "imu": {"heading_deg": compass(120.0), "pitch_deg": 0, "roll_deg": 0}}  # fmt: skip
    venue_id = room["venue"]["id"]
    sharp = post_frame(client, keys, venue_id, png(image), {**base, "pixel_sigma_px": 0.5}).json()
    vague = post_frame(client, keys, venue_id, png(image), {
        **base, "pixel_sigma_px": 5.0, "imu": {**base["imu"], "heading_sigma_deg": 20, "tilt_sigma_deg": 5},
    }).json()  # fmt: skip
    for fix in (sharp, vague):
        assert fix["position"] is not None, fix["no_fix_reason"]
        assert np.linalg.norm(_position(fix) - truth) < 0.05
    # stating noisier sensors widens the reported uncertainty
    assert vague["uncertainty"]["accuracy_m"] > sharp["uncertainty"]["accuracy_m"]
    assert sharp["uncertainty"]["heading_sigma_deg"] is not None
    refused = post_frame(
        client, keys, venue_id, png(image), {**base, "solver": "dual", "pixel_sigma_px": 1.0}
    )
    assert_problem(refused, 422, "pose solver only")


def test_method_names_what_ran_and_notes_survive_a_success(
    client: TestClient, keys: Keys, room: dict
) -> None:
    venue_id = room["venue"]["id"]
    # right under LED 5 at 0.5 m only that lamp is in view: Paper A's dual method falls back to single
    image, truth = simulate(25, (1.484, 1.578, 2.15), heading_deg=10.0)
    params = {"camera_profile_id": room["profile"]["id"], "solver": "dual",
              "imu": {"heading_deg": compass(10.0), "pitch_deg": 0, "roll_deg": 0}}  # fmt: skip
    fix = post_frame(client, keys, venue_id, png(image), params).json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    assert sum(led["used"] for led in fix["leds"]) == 1 and fix["method"] == "single"
    # ≥ 2 LEDs and a compass 120° off: the pose solver drops the heading prior and says so in the notes
    image, truth = simulate(26, (1.2, 1.3, 1.1), heading_deg=30.0)
    params = {"camera_profile_id": room["profile"]["id"],
              "imu": {"heading_deg": compass(150.0), "pitch_deg": 0, "roll_deg": 0}}  # fmt: skip
    fix = post_frame(client, keys, venue_id, png(image), params).json()
    assert fix["position"] is not None and np.linalg.norm(_position(fix) - truth) < TOLERANCE_M
    assert any("heading prior dropped" in note for note in fix["notes"]), fix["notes"]
    # the ≥ 2-LED fix measures how large the lamps image against their lampshade: on the plain simulator's
    # flat lamps the detector reads the blurred edge within ~1 px of the rim (≤ 2 % at these sizes)
    (size_note,) = [note for note in fix["notes"] if note.startswith("apparent lamp size")]
    ratio = float(size_note.split("= ")[1].split()[0])
    assert 0.98 < ratio < 1.03, size_note


def test_venue_map_accuracy_is_stored_validated_and_widens_the_uncertainty(
    client: TestClient, keys: Keys, room: dict
) -> None:
    venue_id = room["venue"]["id"]
    venue = client.get(f"/v1/venues/{venue_id}", headers=keys.viewer).json()
    assert (venue["map_sigma_m"], venue["lamp_size_sigma_rel"], venue["lamp_size_bias"]) == (0.01, 0.1, 0.0)
    assert_problem(client.patch(f"/v1/venues/{venue_id}", json={"map_sigma_m": -1}, headers=keys.admin), 422)
    assert_problem(client.patch(f"/v1/venues/{venue_id}", json={"map_sigma_m": 5}, headers=keys.admin), 422)
    image, truth = simulate(27, (1.2, 1.3, 1.1), heading_deg=30.0)
    params = {"camera_profile_id": room["profile"]["id"],
              "imu": {"heading_deg": compass(30.0), "pitch_deg": 0, "roll_deg": 0}}  # fmt: skip
    surveyed = post_frame(client, keys, venue_id, png(image), params).json()
    changed = client.patch(f"/v1/venues/{venue_id}", json={"map_sigma_m": 0.1}, headers=keys.admin)
    assert changed.status_code == 200 and changed.json()["map_sigma_m"] == 0.1
    rough = post_frame(client, keys, venue_id, png(image), params).json()
    # a 10 cm map widens the 95 % radius well beyond the 1 cm map's
    assert rough["uncertainty"]["accuracy_m"] > 2 * surveyed["uncertainty"]["accuracy_m"]
    assert np.linalg.norm(_position(rough) - truth) < 0.05
