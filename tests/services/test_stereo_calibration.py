"""`vlp calibrate stereo` and :func:`store_stereo_calibration`: a calibration (from an OpenCV file, or from
chessboard image pairs) is stored as two camera profiles and a rig, all or nothing, and the API serves it."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from typer.testing import CliRunner

from app.algorithms.stereo.calibration import load_opencv_stereo_calibration
from app.algorithms.stereo.rig import R_IMU_RIG_UPWARD
from app.cli import app
from app.errors import Conflict, InvalidInput
from app.persistence.models import CameraProfile, StereoRig
from app.persistence.session import make_session_factory, session_scope
from app.services.stereo_calibration import store_stereo_calibration
from tests.helpers.database import Database, Keys
from tests.helpers.stereo_chessboards import render_stereo_pairs, true_rig

runner = CliRunner()


def plain(output: str) -> str:
    """CLI output with rich's error box and its line wrapping taken out."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", output).split())


def write_calibration_yaml(path: Path, *, T_scale: float, **extra: np.ndarray) -> None:
    """What a user's script writes after cv2.stereoCalibrate with the board's squares given in mm."""
    truth = true_rig()
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 800)
    storage.write("image_height", 600)
    for name, value in (
        ("K1", truth.left.K), ("D1", truth.left.distortion.reshape(1, -1)),
        ("K2", truth.right.K), ("D2", truth.right.distortion.reshape(1, -1)),
        ("R", truth.R_right_left), ("T", truth.t_right_left_m.reshape(3, 1) * T_scale), *extra.items(),
    ):  # fmt: skip
        storage.write(name, value)
    storage.release()


def profile(client: TestClient, keys: Keys, profile_id: int) -> dict:
    response = client.get(f"/v1/camera-profiles/{profile_id}", headers=keys.viewer)
    assert response.status_code == 200, response.text
    return response.json()


def profile_count(client: TestClient, keys: Keys) -> int:
    return len(client.get("/v1/camera-profiles", headers=keys.viewer).json()["items"])


def test_a_file_with_T_in_millimetres_is_stored_and_served(
    database: Database, client: TestClient, keys: Keys, tmp_path: Path
) -> None:
    truth = true_rig()
    path = tmp_path / "calib.yaml"
    write_calibration_yaml(path, T_scale=1000.0)
    assert path.read_text().startswith("%YAML")
    args = ["calibrate", "stereo", "--from-file", str(path), "--name", "ceiling rig", "--row-time-us", "18.5",
            "--translation-unit", "mm", "--database-url", database.url]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "baseline 150.0 mm" in result.output and "IMU rotation: upward (the default" in result.output
    rig_id = int(result.output.split("stored stereo rig ")[1].split()[0])

    rig = client.get(f"/v1/stereo-rigs/{rig_id}", headers=keys.viewer)
    assert rig.status_code == 200, rig.text
    body = rig.json()
    assert body["name"] == "ceiling rig"
    # stored in metres, with OpenCV's sign (p_right = R p_left + T): the mm of the file divided by 1000
    np.testing.assert_allclose(body["t_right_left_m"], truth.t_right_left_m, atol=1e-12)
    np.testing.assert_allclose(body["R_right_left"], truth.R_right_left, atol=1e-12)
    np.testing.assert_allclose(body["R_imu_rig"], R_IMU_RIG_UPWARD)
    assert body["max_sync_skew_ms"] == 5.0
    left, right = (
        profile(client, keys, body["left_camera_id"]),
        profile(client, keys, body["right_camera_id"]),
    )
    assert (left["name"], right["name"]) == ("ceiling rig (left)", "ceiling rig (right)")
    for stored, camera in ((left, truth.left), (right, truth.right)):
        assert (stored["width_px"], stored["height_px"]) == (800, 600)
        assert (stored["fx_px"], stored["fy_px"], stored["cx_px"], stored["cy_px"]) == (
            camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px,
        )  # fmt: skip
        np.testing.assert_allclose(stored["distortion"], camera.distortion)
        assert stored["row_time_us"] == 18.5 and stored["readout_axis"] == "rows"
    # each camera's R_device_cam takes its frame into the IMU's
    np.testing.assert_allclose(left["R_device_cam"], R_IMU_RIG_UPWARD)
    np.testing.assert_allclose(right["R_device_cam"], R_IMU_RIG_UPWARD @ truth.R_right_left.T, atol=1e-12)

    # the same name again: refused, and nothing more is stored
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "already exists" in again.output
    assert profile_count(client, keys) == 2


def test_chessboard_image_pairs_are_calibrated_and_stored(
    database: Database, client: TestClient, keys: Keys, tmp_path: Path
) -> None:
    truth = true_rig()
    pairs = render_stereo_pairs(10, 11)
    for i, (left, right) in enumerate(zip(pairs.left, pairs.right, strict=True)):
        cv2.imwrite(str(tmp_path / f"left_{i:02d}.png"), left)
        cv2.imwrite(str(tmp_path / f"right_{i:02d}.png"), right)
    cv2.imwrite(str(tmp_path / "left_10.png"), np.full((600, 800), 120, np.uint8))  # a pair without the board
    cv2.imwrite(str(tmp_path / "right_10.png"), pairs.right[0])
    output = tmp_path / "out.json"
    result = runner.invoke(
        app,
        ["calibrate", "stereo", "--left", str(tmp_path / "left_*.png"),
         "--right", str(tmp_path / "right_*.png"),
         "--pattern", "9x6", "--square-mm", "25", "--name", "bench rig", "--row-time-us", "20",
         "--imu-rotation", "identity", "--output", str(output), "--database-url", database.url],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "11 image pairs" in result.output
    assert "pair 1: left_00.png + right_00.png: used (RMS" in result.output
    assert (
        "pair 11: left_10.png + right_10.png: not used: no chessboard of 9×6 inner corners found in the left"
        in (result.output)
    )
    assert "stereo: 10 pairs used" in result.output and "IMU rotation: identity" in result.output
    rig_id = int(result.output.split("stored stereo rig ")[1].split()[0])
    body = client.get(f"/v1/stereo-rigs/{rig_id}", headers=keys.viewer).json()
    # what is stored is what the calibration found; 10 pairs find T to ~1 mm (the algorithm tests hold it to
    # 1 mm from 16 pairs), so 2 mm here only checks that the metres, the sign and the pairing survive
    np.testing.assert_allclose(body["t_right_left_m"], truth.t_right_left_m, atol=2e-3)
    np.testing.assert_allclose(body["R_imu_rig"], np.eye(3))
    # the --output file is an OpenCV file of the same calibration
    written = load_opencv_stereo_calibration(output.read_text())
    np.testing.assert_allclose(written.t_right_left_m, body["t_right_left_m"], atol=1e-12)
    np.testing.assert_allclose(written.K1[0, 0], profile(client, keys, body["left_camera_id"])["fx_px"])


def test_opencv_s_stereo_calib_sample_files_with_the_image_size_given(
    database: Database, client: TestClient, keys: Keys, tmp_path: Path
) -> None:
    """The sample writes intrinsics.yml (M1 D1 M2 D2) and extrinsics.yml (R T R1 R2 P1 P2 Q), no size."""
    truth = true_rig()
    for name, values in (
        ("intrinsics.yml", {"M1": truth.left.K, "D1": truth.left.distortion, "M2": truth.right.K,
                            "D2": truth.right.distortion}),
        ("extrinsics.yml", {"R": truth.R_right_left, "T": truth.t_right_left_m * 1000, "Q": np.eye(4)}),
    ):  # fmt: skip
        storage = cv2.FileStorage(str(tmp_path / name), cv2.FILE_STORAGE_WRITE)
        for key, value in values.items():
            storage.write(key, value)
        storage.release()
    base = ["calibrate", "stereo", "--from-file", str(tmp_path / "intrinsics.yml"), "--from-file",
            str(tmp_path / "extrinsics.yml"), "--translation-unit", "mm", "--row-time-us", "20",
            "--database-url", database.url]  # fmt: skip
    no_size = runner.invoke(app, [*base, "--name", "sample"])
    assert no_size.exit_code == 2 and "gives no image size" in no_size.output
    result = runner.invoke(app, [*base, "--name", "sample", "--image-size", "800x600"])
    assert result.exit_code == 0, result.output
    rig_id = int(result.output.split("stored stereo rig ")[1].split()[0])
    body = client.get(f"/v1/stereo-rigs/{rig_id}", headers=keys.viewer).json()
    np.testing.assert_allclose(body["t_right_left_m"], truth.t_right_left_m, atol=1e-12)
    assert profile(client, keys, body["right_camera_id"])["width_px"] == 800
    twice = runner.invoke(app, [*base, "--from-file", str(tmp_path / "extrinsics.yml"), "--name", "s2"])
    assert twice.exit_code == 2 and "is given in more than one of the files" in twice.output


def test_the_cli_refuses_bad_input_with_clear_messages(database: Database, tmp_path: Path) -> None:
    url = ["--database-url", database.url]
    base = ["calibrate", "stereo", "--name", "r", "--row-time-us", "20", *url]
    neither = runner.invoke(app, base)
    assert neither.exit_code == 2 and "give --left, --right and --square-mm" in plain(neither.output)
    path = tmp_path / "calib.yaml"
    write_calibration_yaml(path, T_scale=1.0)
    both = runner.invoke(app, [*base, "--from-file", str(path), "--left", "x*.png"])
    assert both.exit_code == 2 and "not both" in plain(both.output)
    # T written in mm but read as metres: the baseline of 150 m gives the unit away
    write_calibration_yaml(path, T_scale=1000.0)
    in_mm = runner.invoke(app, [*base, "--from-file", str(path)])
    assert in_mm.exit_code == 2 and "is T in millimetres" in in_mm.output
    broken = tmp_path / "broken.yaml"
    broken.write_text("%YAML:1.0\nK1: [1, 2\n")
    unreadable = runner.invoke(app, [*base, "--from-file", str(broken)])
    assert (
        unreadable.exit_code == 2
        and "broken.yaml: not a YAML file cv2.FileStorage can read" in unreadable.output
    )
    none = runner.invoke(
        app, [*base, "--left", str(tmp_path / "nothing*.png"), "--right", "y", "--square-mm", "25"]
    )
    assert none.exit_code == 2 and "no files match" in plain(none.output)
    bad_rotation = runner.invoke(app, [*base, "--from-file", str(path), "--imu-rotation", "sideways"])
    assert bad_rotation.exit_code == 2 and "upward or identity" in plain(bad_rotation.output)


def test_the_file_s_imu_rotation_is_used_and_a_taken_profile_name_stores_nothing(
    database: Database, tmp_path: Path
) -> None:
    R_imu_rig, _ = cv2.Rodrigues(np.array([0.1, 0.2, 1.2]))
    T_imu_cam = np.eye(4)
    T_imu_cam[:3, :3] = R_imu_rig
    path = tmp_path / "calib.yaml"
    write_calibration_yaml(path, T_scale=1.0, T_imu_cam=T_imu_cam)
    calibration = load_opencv_stereo_calibration(path.read_text())
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        rig = store_stereo_calibration(session, calibration, name="A", row_time_us=15.0, exposure_us=100.0)
        np.testing.assert_allclose(rig.R_imu_rig, R_imu_rig, atol=1e-12)
        assert rig.left_camera.exposure_us == 100.0 and rig.right_camera.name == "A (right)"
    with session_scope(factory) as session:
        # the rig's name is free, its right profile's is not: neither profile nor rig is stored
        with pytest.raises(Conflict, match="camera profile named 'A \\(right\\)' already exists"):
            store_stereo_calibration(session, calibration, name="B", right_name="A (right)", row_time_us=15.0)
        with pytest.raises(InvalidInput, match="row_time_us = 0.01 µs is outside 0.1–1000 µs"):
            store_stereo_calibration(session, calibration, name="B", row_time_us=0.01)
        with pytest.raises(InvalidInput, match="readout_axis"):
            store_stereo_calibration(
                session,
                calibration,
                name="B",
                row_time_us=15,
                readout_axis="diagonal",  # type: ignore[arg-type]
            )
        with pytest.raises(InvalidInput, match="must contain a visible character"):
            store_stereo_calibration(session, calibration, name=" \u200b ", row_time_us=15)
        with pytest.raises(InvalidInput, match="line break"):
            store_stereo_calibration(session, calibration, name="B\n", row_time_us=15)
        with pytest.raises(InvalidInput, match="max_sync_skew_ms"):
            store_stereo_calibration(session, calibration, name="B", row_time_us=15, max_sync_skew_ms=-1)
        with pytest.raises(InvalidInput, match="R_imu_rig is not a rotation"):
            store_stereo_calibration(
                session, calibration, name="B", row_time_us=15, R_imu_rig=np.ones((3, 3))
            )
    with session_scope(factory) as session:
        assert session.scalar(select(func.count()).select_from(CameraProfile)) == 2
        assert session.scalar(select(func.count()).select_from(StereoRig)) == 1
        # a different name for the right profile: stored
        rig = store_stereo_calibration(
            session, calibration, name="B", right_name="B right", row_time_us=15, max_sync_skew_ms=2.5
        )
        assert rig.right_camera.name == "B right" and rig.max_sync_skew_ms == 2.5
