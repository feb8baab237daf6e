"""POST /v1/camera-profiles/{id}/calibrate: simulated lamp frames and rendered chessboards in, estimates
compared with the simulator's truth, the profile written (or not) as asked."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.typing import NDArray

from app.algorithms.camera.calibrate import BeaconSpec, estimate_row_time
from app.algorithms.camera.detect import detect_leds
from app.config import Settings
from app.main import create_app
from app.persistence.models import CameraProfile
from app.persistence.session import make_session_factory, session_scope
from app.services import camera_calibration
from app.services.camera_calibration import MAX_LAMP_FRAMES
from app.simulation.camera import CameraModel, SimLed, hd_camera, simulate_frame
from tests.helpers.api import assert_problem
from tests.helpers.database import Database, Keys

CAMERA = hd_camera()  #: 1920×1080, 25 µs rows, 100 µs exposure
TONE = {"scheme": "tone", "value": 2000}
#: the issue's target for the row time (5 frames of one known beacon)
TARGET = 0.005
#: the chessboard photos: a 960×720 pinhole camera (no distortion), a board of 10×7 squares of 3 cm
PHOTO_SIZE = (960, 720)
TRUE_K = np.array([[830.0, 0.0, 490.0], [0.0, 834.0, 352.0], [0.0, 0.0, 1.0]])
SQUARES = (10, 7)
SQUARE_M = 0.03
BOARD = {"columns": SQUARES[0] - 1, "rows": SQUARES[1] - 1, "square_size_m": SQUARE_M}


def lamp_frames(
    camera: CameraModel,
    beacon: BeaconSpec,
    seed: int,
    *,
    n: int = 5,
    distances_m: tuple[float, float] = (0.8, 1.8),
) -> list[NDArray[np.uint8]]:
    """``n`` frames of one lamp on a 2.65 m ceiling, the phone below it at a random distance and offset."""
    rng = np.random.default_rng(seed)
    lamp = SimLed(1, np.array([1.5, 1.5, 2.65]), 0.20, beacon.waveform(), beacon.scheme, beacon.value)
    frames = []
    for _ in range(n):
        position = np.array([*(1.5 + rng.uniform(-0.25, 0.25, 2)), 2.65 - rng.uniform(*distances_m)])
        frames.append(simulate_frame(camera, [lamp], np.eye(3), position, rng=rng).image)
    return frames


def chessboards(n: int, seed: int) -> list[NDArray[np.uint8]]:
    """``n`` photos of the whole board through the pinhole TRUE_K, each tilted, rolled and moved at random.

    The board is warped by its homography K·[r1 r2 t] (docs/physics.md §3.1) at 3× supersampling, area-
    averaged, blurred 0.7 px and given 2 DN of noise.
    """
    rng = np.random.default_rng(seed)
    px = 48  # texture pixels per square; a one-square white margin
    texture = np.full(((SQUARES[1] + 2) * px, (SQUARES[0] + 2) * px), 230, np.uint8)
    for r in range(SQUARES[1]):
        for c in range(SQUARES[0]):
            if (r + c) % 2 == 0:
                texture[(r + 1) * px : (r + 2) * px, (c + 1) * px : (c + 2) * px] = 25
    board_from_texture = np.array([[SQUARE_M / px, 0, -SQUARE_M], [0, SQUARE_M / px, -SQUARE_M], [0, 0, 1]])
    centre = np.array([(SQUARES[0] - 2) * SQUARE_M / 2, (SQUARES[1] - 2) * SQUARE_M / 2, 0.0])
    outline = np.array([[-1, -1, 0], [SQUARES[0] - 1, -1, 0], [-1, SQUARES[1] - 1, 0], [SQUARES[0] - 1, SQUARES[1] - 1, 0]],
                       dtype=float) * SQUARE_M  # fmt: skip
    ss, (width, height) = 3, PHOTO_SIZE
    supersample = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])
    photos: list[NDArray[np.uint8]] = []
    while len(photos) < n:
        rvec = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4)])
        R, _ = cv2.Rodrigues(rvec)
        z = rng.uniform(0.4, 0.6)
        t = np.array([rng.uniform(-0.1, 0.1) * z, rng.uniform(-0.07, 0.07) * z, z]) - R @ centre
        corners, _ = cv2.projectPoints(outline, rvec, t, TRUE_K, np.zeros(5))
        if not (np.all(corners >= 20) and np.all(corners.reshape(-1, 2) <= np.array(PHOTO_SIZE) - 20)):
            continue  # the whole board in view
        H = supersample @ TRUE_K @ np.column_stack([R[:, 0], R[:, 1], t]) @ board_from_texture
        hi = cv2.warpPerspective(
            texture, H, (width * ss, height * ss), flags=cv2.INTER_LINEAR, borderValue=120
        )
        photo = cv2.resize(hi, PHOTO_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)
        photo = cv2.GaussianBlur(photo, (0, 0), 0.7) + rng.normal(0.0, 2.0, photo.shape)
        photos.append(np.clip(np.rint(photo), 0, 255).astype(np.uint8))
    return photos


def png(image: NDArray[np.uint8]) -> bytes:
    ok, buffer = cv2.imencode(".png", image)
    assert ok
    return buffer.tobytes()


def profile(client: TestClient, keys: Keys, **fields: Any) -> dict[str, Any]:
    """A profile with guessed values: 30 µs rows (truth 25), a round focal length."""
    body = {
        "name": "phone", "width_px": 1920, "height_px": 1080, "fx_px": 1500, "fy_px": 1500, "cx_px": 960,
        "cy_px": 540, "row_time_us": 30.0, "exposure_us": 100, "R_device_cam": [[1, 0, 0], [0, -1, 0], [0, 0, -1]],
        **fields,
    }  # fmt: skip
    response = client.post("/v1/camera-profiles", json=body, headers=keys.admin)
    assert response.status_code == 201, response.text
    return response.json()


def calibrate(
    client: TestClient,
    keys: Keys,
    profile_id: int,
    params: dict[str, Any] | str,
    *,
    frames: list[bytes] = (),  # type: ignore[assignment]
    chessboards: list[bytes] = (),  # type: ignore[assignment]
    headers: dict[str, str] | None = None,
) -> Any:
    files = [("frames", (f"f{i}.png", data, "image/png")) for i, data in enumerate(frames)]
    files += [("chessboards", (f"c{i}.png", data, "image/png")) for i, data in enumerate(chessboards)]
    text = params if isinstance(params, str) else json.dumps(params)
    return client.post(
        f"/v1/camera-profiles/{profile_id}/calibrate",
        files=files or None,
        data={"params": text},
        headers={**keys.admin, **(headers or {})},
    )


def tone_frames(seed: int, n: int = 5) -> list[bytes]:
    return [png(f) for f in lamp_frames(CAMERA, BeaconSpec("tone", 2000), seed, n=n)]


def test_row_time_is_reported_then_applied(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys)
    frames = tone_frames(1)
    report = calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames)
    assert report.status_code == 200, report.text
    body = report.json()
    row_time = body["row_time"]
    assert abs(row_time["row_time_us"] / 25.0 - 1) < TARGET
    assert 0 < row_time["row_time_sigma_us"] < TARGET * 25.0
    assert row_time["frames_used"] == 5 and row_time["frames_rejected"] == 0
    assert [f["index"] for f in row_time["frames"]] == [0, 1, 2, 3, 4]
    # the profile states 100 µs, the frames were exposed 100 µs: consistent
    assert row_time["exposure_check"]["consistent"] is True
    assert body["intrinsics"] is None and body["applied"] is False and body["updated_fields"] == []
    assert (
        client.get(f"/v1/camera-profiles/{stored['id']}", headers=keys.viewer).json()["row_time_us"] == 30.0
    )
    etag = report.headers["etag"]

    applied = calibrate(client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=frames)
    assert applied.status_code == 200, applied.text
    result = applied.json()
    assert result["applied"] is True and result["updated_fields"] == ["row_time_us"]
    # the same frames, the same estimate; the profile now holds it and its ETag moved on
    assert result["row_time"]["row_time_us"] == row_time["row_time_us"]
    assert (
        result["profile"]["row_time_us"] == row_time["row_time_us"]
        and result["profile"]["exposure_us"] == 100
    )
    assert applied.headers["etag"] != etag
    reread = client.get(f"/v1/camera-profiles/{stored['id']}", headers=keys.viewer).json()
    assert reread["row_time_us"] == row_time["row_time_us"]


def test_if_match_is_honoured(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys)
    frames = tone_frames(2, n=3)
    first = calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames)
    etag = first.headers["etag"]
    for stale in ('"p1-1"', "W/" + etag):  # another version, or the right one but weak (strong comparison)
        refused = calibrate(client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=frames,
                            headers={"If-Match": stale})  # fmt: skip
        assert_problem(refused, 412, "If-Match")
    assert (
        client.get(f"/v1/camera-profiles/{stored['id']}", headers=keys.viewer).json()["row_time_us"] == 30.0
    )
    assert_problem(
        calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames, headers={"If-Match": "7"}), 422
    )
    ok = calibrate(
        client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=frames, headers={"If-Match": etag}
    )
    assert ok.status_code == 200 and ok.json()["applied"] is True
    # the write changed the profile: the tag it was made against is stale now, the new one is current
    assert_problem(
        calibrate(client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=frames,
                  headers={"If-Match": etag}), 412,
    )  # fmt: skip
    again = calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames,
                      headers={"If-Match": f'"x", {ok.headers["etag"]}'})  # fmt: skip
    assert again.status_code == 200
    star = calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames, headers={"If-Match": "*"})
    assert star.status_code == 200


def test_a_profile_without_exposure_gets_the_estimate(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys, exposure_us=None)
    manchester = {"scheme": "manchester", "value": 6}
    frames = [png(f) for f in lamp_frames(CAMERA, BeaconSpec("manchester", 6), seed=3)]
    response = calibrate(client, keys, stored["id"], {"beacon": manchester, "apply": True}, frames=frames)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["row_time"]["exposure_check"] is None and body["row_time"]["exposure_aliases_us"] == []
    assert set(body["updated_fields"]) == {"row_time_us", "exposure_us"}
    # the simulated sensor exposes 100 µs; the clipped 4-row ramps give it back within 10 %
    assert abs(body["profile"]["exposure_us"] / 100 - 1) < 0.10


def test_a_tones_exposure_is_ambiguous_and_not_stored(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys, exposure_us=None)
    body = calibrate(
        client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=tone_frames(3)
    ).json()
    # a 2 kHz tone (P = 500 µs) exposed 100 µs looks as it would at 400, 600 and 900 µs
    aliases = body["row_time"]["exposure_aliases_us"]
    assert len(aliases) == 3 and abs(aliases[0] / 400 - 1) < 0.05
    assert body["updated_fields"] == ["row_time_us"] and body["profile"]["exposure_us"] is None
    assert any("look the same" in note for note in body["notes"])


def test_frames_at_half_the_profiles_size_are_scaled_to_its_rows(client: TestClient, keys: Keys) -> None:
    # a 960×540 stream of the same sensor: each of its rows spans two sensor rows, 50 µs
    half = dataclasses.replace(
        CAMERA, width_px=960, height_px=540, K=CAMERA.K * [[0.5], [0.5], [1]], row_time_s=50e-6
    )
    frames = [png(f) for f in lamp_frames(half, BeaconSpec("manchester", 3), seed=4, distances_m=(0.5, 1.0))]
    stored = profile(client, keys)
    body = calibrate(
        client, keys, stored["id"], {"beacon": {"scheme": "manchester", "value": 3}}, frames=frames
    ).json()
    assert abs(body["row_time"]["row_time_us"] / 25.0 - 1) < TARGET, body
    assert any("profile's rows" in note for note in body["notes"])


def test_a_column_readout_sensor(client: TestClient, keys: Keys) -> None:
    # the sensor reads columns left to right: its frames are the row-readout frames turned 90° anticlockwise
    rows_frames = lamp_frames(CAMERA, BeaconSpec("tone", 2000), seed=5)
    frames = [png(np.ascontiguousarray(np.rot90(f))) for f in rows_frames]
    stored = profile(
        client, keys, width_px=1080, height_px=1920, cx_px=540, cy_px=960, readout_axis="columns"
    )
    body = calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames).json()
    assert abs(body["row_time"]["row_time_us"] / 25.0 - 1) < TARGET, body
    # the lamp is reported where it is in the uploaded (turned) frame: (u, v) of a row frame of width W
    # is (v, W − 1 − u) once turned anticlockwise
    for frame, report in zip(rows_frames, body["row_time"]["frames"], strict=True):
        lamp = detect_leds(frame)[0]
        expected = (lamp.centre_v_px, CAMERA.width_px - 1 - lamp.centre_u_px)
        assert np.hypot(report["lamp_u_px"] - expected[0], report["lamp_v_px"] - expected[1]) < 2.0


def test_a_row_time_guess_narrows_the_search(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys)
    frames = tone_frames(9, n=2)
    near = calibrate(client, keys, stored["id"], {"beacon": TONE, "row_time_guess_us": 22}, frames=frames)
    assert near.status_code == 200 and abs(near.json()["row_time"]["row_time_us"] / 25.0 - 1) < TARGET
    # 60 µs: only 40–90 µs are searched, where no row time fits the 20-row stripes
    assert_problem(
        calibrate(client, keys, stored["id"], {"beacon": TONE, "row_time_guess_us": 60}, frames=frames),
        422,
        "no usable",
    )


def test_chessboards_give_the_intrinsics(client: TestClient, keys: Keys) -> None:
    width, height = PHOTO_SIZE
    stored = profile(client, keys, width_px=width, height_px=height, fx_px=700, fy_px=700, cx_px=480, cy_px=360,
                     distortion=[])  # fmt: skip
    photos = [png(p) for p in chessboards(12, seed=1)]
    response = calibrate(client, keys, stored["id"], {"chessboard": BOARD, "apply": True}, chessboards=photos)
    assert response.status_code == 200, response.text
    body = response.json()
    intrinsics = body["intrinsics"]
    assert intrinsics["views_used"] == 12 and intrinsics["rms_px"] < 0.1
    # within 1 px of the true lens: 12 tilted views pin f and c to ~0.1 px (0.1 % of f is 0.8 px)
    for field, true in (
        ("fx_px", TRUE_K[0, 0]),
        ("fy_px", TRUE_K[1, 1]),
        ("cx_px", TRUE_K[0, 2]),
        ("cy_px", TRUE_K[1, 2]),
    ):
        assert abs(intrinsics[field] - true) < 1.0, (field, intrinsics[field])
        assert body["profile"][field] == intrinsics[field]
    assert body["row_time"] is None
    assert set(body["updated_fields"]) == {"fx_px", "fy_px", "cx_px", "cy_px", "distortion"}
    assert body["profile"]["distortion"] == intrinsics["distortion"] and len(intrinsics["distortion"]) == 5
    # a distortion-free lens: k1 stays near 0 (a k1 of 0.01 moves the photo's corners by ~0.6 px)
    assert abs(intrinsics["distortion"][0]) < 0.01


def test_photos_nothing_can_be_learnt_from_are_422_with_each_parts_reason(
    client: TestClient, keys: Keys
) -> None:
    stored = profile(client, keys)
    rng = np.random.default_rng(6)
    blank = [png(rng.integers(15, 25, (1080, 1920), dtype=np.uint8)) for _ in range(2)]
    problem = assert_problem(
        calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=blank), 422, "no usable"
    )
    assert problem["frames"] == [{"index": i, "reason": "no lamp found in the frame"} for i in range(2)]
    width, height = PHOTO_SIZE
    small = profile(client, keys, name="small", width_px=width, height_px=height, cx_px=480, cy_px=360, fx_px=800,
                    fy_px=800)  # fmt: skip
    photos = [png(p) for p in chessboards(2, seed=2)] + [png(np.full((height, width), 120, np.uint8))]
    problem = assert_problem(
        calibrate(client, keys, small["id"], {"chessboard": BOARD, "apply": True}, chessboards=photos),
        422,
        "at least 3",
    )
    assert [c["reason"] is None for c in problem["chessboards"]] == [True, True, False]
    assert client.get(f"/v1/camera-profiles/{small['id']}", headers=keys.viewer).json()["fx_px"] == 800


def test_malformed_requests(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys)
    frames = tone_frames(7, n=1)
    pid = stored["id"]
    cases = [
        (calibrate(client, keys, pid, {"beacon": TONE}), 422, "nothing to calibrate"),
        (calibrate(client, keys, pid, {}, frames=frames), 422, "without params.beacon"),
        (calibrate(client, keys, pid, {"beacon": TONE, "chessboard": {"columns": 9, "rows": 6, "square_size_m": 0.03}},
                   frames=frames), 422, "no `chessboards`"),
        (calibrate(client, keys, pid, {"beacon": {**TONE, "slot_time_us": 80}}, frames=frames), 422, None),
        (calibrate(client, keys, pid, {"beacon": {"scheme": "manchester", "value": 256}}, frames=frames), 422, None),
        (calibrate(client, keys, pid, {"beacon": TONE, "colour": True}, frames=frames), 422, None),
        (calibrate(client, keys, pid, "{not json", frames=frames), 422, None),
        (calibrate(client, keys, pid, {"beacon": TONE}, frames=[b"GIF89a" + b"\0" * 100]), 422, "frames[0]"),
        (calibrate(client, keys, pid, {"beacon": TONE}, frames=[frames[0][:200]]), 422, "frames[0]"),
        (calibrate(client, keys, pid, {"beacon": TONE}, frames=[frames[0], png(np.zeros((540, 960), np.uint8))]),
         422, "one size"),
        # a frame of another aspect ratio than the profile's (cropped)
        (calibrate(client, keys, pid, {"beacon": TONE}, frames=[png(np.zeros((1000, 1920), np.uint8))]), 422,
         "aspect ratio"),
        (calibrate(client, keys, 9_999_999, {"beacon": TONE}, frames=frames), 404, None),
        (calibrate(client, keys, pid, {"beacon": TONE}, frames=[png(np.zeros((1080, 1920), np.uint8))] * (MAX_LAMP_FRAMES + 1)), 413,
         f"at most {MAX_LAMP_FRAMES}"),
    ]  # fmt: skip
    for response, status, detail in cases:
        assert_problem(response, status, detail)
    # raw 8-bit grey frames need their size in params
    raw = np.zeros((1080, 1920), np.uint8).tobytes()
    assert_problem(
        calibrate(client, keys, pid, {"beacon": TONE, "width_px": 1920, "height_px": 1080}, frames=[raw]),
        422,
        "no usable",
    )
    assert client.get(f"/v1/camera-profiles/{pid}", headers=keys.viewer).json()["row_time_us"] == 30.0


def test_images_over_the_pixel_limit_are_413(settings: Settings, keys: Keys) -> None:
    with TestClient(create_app(settings.model_copy(update={"max_image_pixels": 1_000_000}))) as small:
        stored = profile(small, keys)
        response = calibrate(small, keys, stored["id"], {"beacon": TONE}, frames=tone_frames(8, n=1))
        assert_problem(response, 413, "the limit is 1000000")


def test_only_admins_calibrate(client: TestClient, keys: Keys) -> None:
    stored = profile(client, keys)
    url = f"/v1/camera-profiles/{stored['id']}/calibrate"
    files = {"frames": ("f.png", b"x", "image/png")}
    assert_problem(client.post(url, files=files, data={"params": "{}"}, headers=keys.device), 403)
    assert_problem(client.post(url, files=files, data={"params": "{}"}), 401)


def test_a_change_while_the_photos_are_processed_is_caught_at_the_write(
    client: TestClient, keys: Keys, database: Database, monkeypatch: pytest.MonkeyPatch
) -> None:
    stored = profile(client, keys)
    frames = tone_frames(10, n=2)
    etag = calibrate(client, keys, stored["id"], {"beacon": TONE}, frames=frames).headers["etag"]
    factory = make_session_factory(database.engine)

    def concurrently(**change: Any) -> None:
        """Another writer changes the profile while this request is estimating (no lock is held then)."""

        def estimate_then_change(*args: Any, **kwargs: Any) -> Any:
            result = estimate_row_time(*args, **kwargs)
            with session_scope(factory) as session:
                row = session.get(CameraProfile, stored["id"])
                assert row is not None
                for key, value in change.items():
                    setattr(row, key, value)
                session.commit()
            return result

        monkeypatch.setattr(camera_calibration, "estimate_row_time", estimate_then_change)

    concurrently(name="renamed meanwhile")
    stale = calibrate(client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=frames,
                      headers={"If-Match": etag})  # fmt: skip
    assert_problem(stale, 412, "nothing was written")
    concurrently(width_px=3840, height_px=2160, cx_px=1920, cy_px=1080)
    moved = calibrate(client, keys, stored["id"], {"beacon": TONE, "apply": True}, frames=frames)
    assert_problem(moved, 409, "while the photos were processed")
    after = client.get(f"/v1/camera-profiles/{stored['id']}", headers=keys.viewer).json()
    assert after["row_time_us"] == 30.0 and after["width_px"] == 3840
