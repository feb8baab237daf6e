"""POST /v1/venues/{id}/fixes/camera: simulated frames in, fixes compared with the simulator's truth."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
from fastapi.testclient import TestClient

from app.algorithms import geometry
from tests.helpers.api import assert_problem
from tests.helpers.camera_api import CAMERA, TOLERANCE_M, compass, png, post_frame, profile_body, simulate
from tests.helpers.database import Keys


def test_png_frame_gives_a_fix_at_the_true_position(client: TestClient, keys: Keys, room: dict) -> None:
    image, truth = simulate(11, (1.2, 1.3, 1.1), heading_deg=30.0)
    params = {
        "camera_profile_id": room["profile"]["id"],
        "imu": {"heading_deg": compass(31.0), "pitch_deg": 0, "roll_deg": 0},
    }
    response = post_frame(client, keys, room["venue"]["id"], png(image), params)
    assert response.status_code == 200, response.text
    fix = response.json()
    assert fix["no_fix_reason"] is None and fix["method"] == "pose" and fix["decoder"] == "robust"
    position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
    assert np.linalg.norm(position - truth) < TOLERANCE_M, (position, truth)
    # heading comes from the LED geometry (≥ 2 LEDs), not the 1°-off compass: within 1°
    assert abs(geometry.angle_diff_deg(fix["heading_deg"], 30.0)) < 1.0
    used = [l for l in fix["leds"] if l["used"]]
    assert len(used) >= 2 and all(l["led_id"] == room["leds"][l["beacon"]["value"]]["id"] for l in used)
    assert fix["uncertainty"]["accuracy_m"] > 0 and set(fix["timings_ms"]) >= {
        "detect_ms",
        "solve_ms",
        "total_ms",
    }


def test_jpeg_and_raw_frames(client: TestClient, keys: Keys, room: dict) -> None:
    image, truth = simulate(12, (2.0, 1.6, 1.3), heading_deg=200.0)
    base = {
        "camera_profile_id": room["profile"]["id"],
        "imu": {"heading_deg": compass(200.0), "gravity": [0, 0, 9.81]},
    }
    jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    for data, extra in (
        (jpeg, {}),
        (image.tobytes(), {"width_px": image.shape[1], "height_px": image.shape[0]}),
    ):
        fix = post_frame(client, keys, room["venue"]["id"], data, {**base, **extra}).json()
        position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
        assert np.linalg.norm(position - truth) < TOLERANCE_M, fix


def test_paper_solvers_and_decoders_are_selectable(client: TestClient, keys: Keys, room: dict) -> None:
    image, truth = simulate(13, (1.0, 1.0, 1.2), heading_deg=90.0)
    for decoder in ("robust", "fwr", "classic"):
        for solver in ("pose", "dual", "dual_legacy", "single"):
            params = {"camera_profile_id": room["profile"]["id"], "decoder": decoder, "solver": solver,
                      "imu": {"heading_deg": compass(90.0), "pitch_deg": 0, "roll_deg": 0}}  # fmt: skip
            response = post_frame(client, keys, room["venue"]["id"], png(image), params)
            assert response.status_code == 200, response.text
            fix = response.json()
            # `method` names what ran: Paper A's dual methods fall back to the single-LED one on one LED
            used = sum(led["used"] for led in fix["leds"])
            ran = "single" if solver in ("dual", "dual_legacy") and fix["position"] and used == 1 else solver
            assert fix["method"] == ran and fix["decoder"] == decoder
            if fix["position"] is not None:  # the paper methods are less accurate, but not wildly off
                position = np.array([fix["position"][k] for k in ("x_m", "y_m")])
                assert np.linalg.norm(position - truth[:2]) < 0.25, (decoder, solver, fix["position"])
            else:
                assert fix["no_fix_reason"]


def test_mirrored_front_camera_frames(client: TestClient, keys: Keys, room: dict) -> None:
    image, truth = simulate(14, (1.5, 2.0, 1.4), heading_deg=300.0)
    mirrored = cv2.flip(image, 1)
    profile = client.post(
        "/v1/camera-profiles", json=profile_body(name="mirrored", mirrored=True), headers=keys.admin
    ).json()
    params = {
        "camera_profile_id": profile["id"],
        "imu": {"heading_deg": compass(300.0), "pitch_deg": 0, "roll_deg": 0},
    }
    fix = post_frame(client, keys, room["venue"]["id"], png(mirrored), params).json()
    position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
    assert np.linalg.norm(position - truth) < TOLERANCE_M
    # reported pixels are those of the uploaded (mirrored) frame: bright there
    for led in fix["leds"]:
        assert mirrored[round(led["pixel_v_px"]), round(led["pixel_u_px"])] > 0


def test_column_readout_sensor(client: TestClient, keys: Keys, room: dict) -> None:
    """A sensor mounted sideways: the uploaded frame is the row-readout frame turned 90° anticlockwise."""
    image, truth = simulate(15, (1.7, 1.1, 1.2), heading_deg=45.0)
    uploaded = cv2.rotate(image, cv2.ROTATE_90_COUNTERCLOCKWISE)  # (u, v) → (v, W − 1 − u)
    W = CAMERA.width_px
    K = CAMERA.K
    body = profile_body(
        name="sideways", width_px=CAMERA.height_px, height_px=CAMERA.width_px, fx_px=float(K[1, 1]),
        fy_px=float(K[0, 0]), cx_px=float(K[1, 2]), cy_px=float((W - 1) - K[0, 2]), readout_axis="columns",
        R_device_cam=(geometry.R_DEVICE_FRONT_CAMERA @ geometry.rot_z(math.pi / 2)).round(12).tolist(),
    )  # fmt: skip
    profile = client.post("/v1/camera-profiles", json=body, headers=keys.admin)
    assert profile.status_code == 201, profile.text
    params = {
        "camera_profile_id": profile.json()["id"],
        "imu": {"heading_deg": compass(45.0), "pitch_deg": 0, "roll_deg": 0},
    }
    fix = post_frame(client, keys, room["venue"]["id"], png(uploaded), params).json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
    assert np.linalg.norm(position - truth) < TOLERANCE_M
    assert abs(geometry.angle_diff_deg(fix["heading_deg"], 45.0)) < 1.0


def test_inline_camera_and_tilted_phone(client: TestClient, keys: Keys, room: dict) -> None:
    image, truth = simulate(16, (1.4, 1.5, 1.0), heading_deg=120.0, pitch_deg=6.0, roll_deg=-4.0)
    inline = {k: v for k, v in profile_body().items() if k != "name"}
    params = {"camera": inline, "imu": {"heading_deg": compass(120.0), "pitch_deg": 6.0, "roll_deg": -4.0}}
    fix = post_frame(client, keys, room["venue"]["id"], png(image), params).json()
    position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
    assert np.linalg.norm(position - truth) < TOLERANCE_M


def test_frame_without_leds_is_a_200_no_fix(client: TestClient, keys: Keys, room: dict) -> None:
    dark = np.full((CAMERA.height_px, CAMERA.width_px), 20, np.uint8)
    response = post_frame(
        client, keys, room["venue"]["id"], png(dark), {"camera_profile_id": room["profile"]["id"]}
    )
    assert response.status_code == 200
    fix = response.json()
    assert fix["position"] is None and "no LED" in fix["no_fix_reason"] and fix["leds"] == []


def test_bad_frames_and_params_are_clear_4xx(client: TestClient, keys: Keys, room: dict) -> None:
    venue_id, profile_id = room["venue"]["id"], room["profile"]["id"]
    ok = {"camera_profile_id": profile_id}
    assert_problem(
        post_frame(client, keys, venue_id, b"not an image at all", ok), 422, "neither JPEG nor PNG"
    )
    image, _ = simulate(17, (1.0, 1.0, 1.2), heading_deg=0.0)
    broken_png = png(image)[:2000]
    assert_problem(post_frame(client, keys, venue_id, broken_png, ok), 422, "could not be decoded")
    # a PNG header claiming 100 000 × 100 000 pixels is refused before decoding
    huge = (
        b"\x89PNG\r\n\x1a\n"
        + b"\x00\x00\x00\rIHDR"
        + (100_000).to_bytes(4, "big") * 2
        + b"\x08\x00\x00\x00\x00"
    )
    assert_problem(post_frame(client, keys, venue_id, huge, ok), 413, "pixels")
    assert_problem(
        post_frame(client, keys, venue_id, b"\x00" * 100, {**ok, "width_px": 10, "height_px": 20}),
        422,
        "bytes",
    )
    assert_problem(post_frame(client, keys, venue_id, png(image[:500, :500]), ok), 422, "aspect ratio")
    nan_params = f'{{"camera_profile_id": {profile_id}, "imu": {{"heading_deg": NaN, "pitch_deg": 0}}}}'
    response = client.post(
        f"/v1/venues/{venue_id}/fixes/camera",
        files={"frame": ("f.png", png(image), "image/png")}, data={"params": nan_params}, headers=keys.device,
    )  # fmt: skip
    assert_problem(response, 422)
    assert_problem(
        post_frame(client, keys, venue_id, png(image), {"camera_profile_id": 999}), 404, "camera profile 999"
    )
    assert_problem(post_frame(client, keys, 999, png(image), ok), 404, "venue 999")
    assert_problem(post_frame(client, keys, venue_id, png(image), {}), 422, "camera_profile_id")
    assert_problem(post_frame(client, keys, venue_id, png(image), {**ok, "solver": "magic"}), 422)
    assert_problem(post_frame(client, keys, venue_id, png(image), ok, headers=keys.viewer), 403)
    no_frame = client.post(
        f"/v1/venues/{venue_id}/fixes/camera", data={"params": json.dumps(ok)}, headers=keys.device
    )
    assert_problem(no_frame, 422)


def test_a_50_megapixel_phone_jpeg_passes(client: TestClient, keys: Keys, room: dict) -> None:
    """A full-size phone photo (8660 × 5773 ≈ 50 MP, a few MB of JPEG) is accepted and processed."""
    rng = np.random.default_rng(31)
    width, height = 8660, 5773
    photo = np.clip(rng.normal(40, 12, size=(height // 8, width // 8)), 0, 255).astype(np.uint8)
    photo = cv2.resize(photo, (width, height), interpolation=cv2.INTER_LINEAR)  # textured ceiling, no LED
    data = cv2.imencode(".jpg", photo, [cv2.IMWRITE_JPEG_QUALITY, 92])[1].tobytes()
    assert len(data) > 1_000_000
    inline = {"width_px": width, "height_px": height, "fx_px": 6000.0, "fy_px": 6000.0, "cx_px": width / 2,
              "cy_px": height / 2, "row_time_us": 5.0, "exposure_us": 100.0}  # fmt: skip
    response = post_frame(
        client, keys, room["venue"]["id"], data, {"camera": inline}, filename="IMG_0001.jpg"
    )
    assert response.status_code == 200, response.text
    assert response.json()["position"] is None and response.json()["no_fix_reason"]


def test_camera_frames_on_a_device_stream(client: TestClient, keys: Keys, room: dict) -> None:
    """A JSON header then the frame as one binary message: the same fix as over REST, tracked and in order."""
    image, truth = simulate(11, (1.2, 1.3, 1.1), heading_deg=30.0)
    params = {
        "camera_profile_id": room["profile"]["id"],
        "imu": {"heading_deg": compass(31.0), "pitch_deg": 0, "roll_deg": 0},
    }
    venue_id = room["venue"]["id"]
    with client.websocket_connect(
        f"/v1/venues/{venue_id}/stream?device_id=phone-1", headers=keys.device
    ) as ws:
        ws.send_json({"type": "camera", "params": params})
        ws.send_bytes(png(image))
        reply = ws.receive_json()
        assert reply["type"] == "fix" and reply["seq"] == 1 and reply["location"]["provider_id"] == "phone-1"
        position = np.array([reply["fix"]["position"][k] for k in ("x_m", "y_m", "z_m")])
        assert np.linalg.norm(position - truth) < TOLERANCE_M
        # a bad header still consumes its frame: the stream stays in step
        ws.send_json({"type": "camera", "params": {**params, "decoder": "magic"}})
        ws.send_bytes(png(image))
        bad = ws.receive_json()
        assert bad["type"] == "error" and bad["status"] == 422
        ws.send_json({"type": "camera", "params": params})
        ws.send_bytes(b"not an image")
        assert ws.receive_json()["status"] == 422
        ws.send_bytes(png(image))  # a frame without a header
        assert "binary message must follow" in ws.receive_json()["detail"]
        ws.send_json({"type": "camera", "params": params})
        ws.send_bytes(png(image))
        assert ws.receive_json()["type"] == "fix"
