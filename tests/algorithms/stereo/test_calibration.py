"""Stereo calibration round trips: render chessboard pairs through a known rig → calibrate → compare; OpenCV
files written with ``cv2.FileStorage`` → read back; malformed files → clear errors.

The rig (tests/helpers/stereo_chessboards.py): two 800×600 cameras with different lenses (f ≈ 720 px,
Brown–Conrady distortion), 150 mm apart, the right one turned ~1.8°. Boards of 9×6 inner corners, 25 mm
squares, 0.45–0.8 m away, tilted up to ±0.5 rad.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.algorithms.camera.intrinsics import CameraIntrinsics
from app.algorithms.stereo.calibration import (
    StereoCalibration,
    calibrate_stereo_from_pairs,
    load_opencv_stereo_calibration,
    write_opencv_stereo_calibration,
)
from app.algorithms.stereo.rig import R_IMU_RIG_UPWARD, StereoRigModel
from tests.helpers.stereo_chessboards import PATTERN, SQUARE_M, render_stereo_pairs, true_rig


def angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R_a.T @ R_b) - 1) / 2, -1, 1))))


# ------------------------------------------------------------------------------------------------
# From chessboard pairs
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_rig_is_recovered_from_chessboard_pairs(seed: int) -> None:
    truth = true_rig()
    pairs = render_stereo_pairs(16, seed)
    result = calibrate_stereo_from_pairs(pairs.left, pairs.right, PATTERN, SQUARE_M)
    assert result.success, result.reason
    assert result.pairs_used == 16 and result.left_views == result.right_views == 16
    # the renderer's blur and 2 DN of noise leave ~0.03 px on the corners; a model error would show as more
    assert result.rms_px is not None and result.rms_px < 0.1
    calibration = result.calibration
    assert calibration is not None
    # Tolerances: the board's square size sets the scale, so |T| comes out within ~0.05 mm; the direction
    # of T and R lean on the principal points, which 16 views fix to ~±0.5 px (±0.04° at f = 720 px), so
    # T within ~0.6 mm and R within ~0.07° in these runs. 1 mm of a 150 mm baseline scales every
    # triangulated depth by 0.7 % (2 cm at a 3 m ceiling) and 0.1° moves a lamp 3 m away by 5 mm: a
    # calibration at these bounds costs less than the lamp detection does.
    assert abs(calibration.baseline_m - truth.baseline_m) < 1e-3
    assert np.linalg.norm(calibration.t_right_left_m - truth.t_right_left_m) < 1e-3
    assert angle_deg(calibration.R_right_left, truth.R_right_left) < 0.1
    # OpenCV's sign: p_right = R p_left + T, so a right camera on the +x side has T along −x
    assert calibration.t_right_left_m[0] < 0
    assert np.allclose(calibration.right_centre_rig_m, truth.right_centre_rig_m, atol=1e-3)
    for estimated, true in ((calibration.left, truth.left), (calibration.right, truth.right)):
        # focal lengths to 0.2 % and principal points to 2 px: Zhang's method from 16 tilted views
        assert abs(estimated.fx_px / true.fx_px - 1) < 2e-3 and abs(estimated.fy_px / true.fy_px - 1) < 2e-3
        assert abs(estimated.cx_px - true.cx_px) < 2 and abs(estimated.cy_px - true.cy_px) < 2
        assert (estimated.width_px, estimated.height_px) == (800, 600)


def test_a_mismatched_pair_is_set_aside_with_its_reason() -> None:
    truth = true_rig()
    pairs = render_stereo_pairs(14, 4)
    right = list(pairs.right)
    right[3], right[9] = right[9], right[3]  # two pairs whose images were not taken together
    result = calibrate_stereo_from_pairs(pairs.left, right, PATTERN, SQUARE_M)
    assert result.success, result.reason
    unused = {pair.index: pair.reason for pair in result.pairs if not pair.used}
    assert set(unused) == {3, 9}
    assert all(reason is not None and "where the other pairs put it" in reason for reason in unused.values())
    assert result.pairs_used == 12
    # each camera's intrinsics still use all 14 images (each image is a good view of its own board)
    assert result.left_views == result.right_views == 14
    assert result.calibration is not None
    # 12 pairs: the same bounds as above (see there)
    assert np.linalg.norm(result.calibration.t_right_left_m - truth.t_right_left_m) < 1e-3
    assert angle_deg(result.calibration.R_right_left, truth.R_right_left) < 0.1


def test_a_symmetric_board_whose_corners_run_the_other_way_in_one_image_is_repaired() -> None:
    """A board of 8×6 inner corners (9×7 squares) looks the same turned 180°, so OpenCV orders its corners
    from the image alone: rolled ~90° it starts at a different corner in each camera of a rig rolled 8°."""
    base = true_rig()
    R_right_left, _ = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(8.0)]))
    rig = StereoRigModel(
        base.left, base.right, R_right_left, -(R_right_left @ np.array([0.15, 0.0, 0.0])), R_IMU_RIG_UPWARD
    )
    pattern = (8, 6)
    normal = render_stereo_pairs(12, 7, rig=rig, pattern=pattern)
    near_the_switch = render_stereo_pairs(4, 8, rig=rig, pattern=pattern, roll_rad=(1.466, 1.536))  # 84–88°
    result = calibrate_stereo_from_pairs(
        normal.left + near_the_switch.left, normal.right + near_the_switch.right, pattern, SQUARE_M
    )
    assert result.success, result.reason
    assert result.pairs_used == 16
    repaired = [pair.index for pair in result.pairs if pair.reason and "reversed" in pair.reason]
    assert repaired and all(index >= 12 for index in repaired)
    assert result.calibration is not None
    assert np.linalg.norm(result.calibration.t_right_left_m - rig.t_right_left_m) < 1e-3
    assert angle_deg(result.calibration.R_right_left, rig.R_right_left) < 0.1


def test_pairs_without_a_board_are_not_used_and_too_few_are_refused() -> None:
    pairs = render_stereo_pairs(4, 5)
    blank = np.full((600, 800), 120, np.uint8)
    left = [pairs.left[0], blank, pairs.left[1], blank, pairs.left[2], pairs.left[3]]
    right = [pairs.right[0], pairs.right[1], blank, blank, pairs.right[2], pairs.right[3]]
    result = calibrate_stereo_from_pairs(left, right, PATTERN, SQUARE_M)
    reasons = {pair.index: pair.reason for pair in result.pairs if not pair.used}
    assert reasons[1] is not None and "in the left image" in reasons[1]
    assert reasons[2] is not None and "in the right image" in reasons[2]
    assert reasons[3] is not None and "in either image" in reasons[3]
    assert result.success and result.pairs_used == 3 and result.left_views == result.right_views == 4

    too_few = calibrate_stereo_from_pairs(
        pairs.left[:2] + [blank], pairs.right[:2] + [blank], PATTERN, SQUARE_M
    )
    assert not too_few.success and too_few.calibration is None
    assert too_few.reason is not None and "at least 3" in too_few.reason

    # (a board not found is slow to search: one pair is enough)
    wrong_pattern = calibrate_stereo_from_pairs(pairs.left[:1], pairs.right[:1], (10, 7), SQUARE_M)
    assert not wrong_pattern.success and all(not pair.used for pair in wrong_pattern.pairs)
    assert "count corners, not squares" in (wrong_pattern.pairs[0].reason or "")


def test_malformed_pairs_raise() -> None:
    grey = np.zeros((60, 80), np.uint8)
    with pytest.raises(ValueError, match="fewer right images"):
        calibrate_stereo_from_pairs([grey, grey], [grey], PATTERN, SQUARE_M)
    with pytest.raises(ValueError, match="2-D uint8"):
        calibrate_stereo_from_pairs([grey.astype(float)], [grey], PATTERN, SQUARE_M)
    with pytest.raises(ValueError, match="the first left image"):
        calibrate_stereo_from_pairs([grey, np.zeros((61, 80), np.uint8)], [grey, grey], PATTERN, SQUARE_M)
    with pytest.raises(ValueError, match="pattern_size"):
        calibrate_stereo_from_pairs([grey], [grey], (1, 6), SQUARE_M)
    with pytest.raises(ValueError, match="square_size_m"):
        calibrate_stereo_from_pairs([grey], [grey], PATTERN, -0.025)
    assert not calibrate_stereo_from_pairs([], [], PATTERN, SQUARE_M).success


# ------------------------------------------------------------------------------------------------
# OpenCV files
# ------------------------------------------------------------------------------------------------


def opencv_file(fmt: str, names: tuple[str, str, str, str], *, T_scale: float = 1.0, **extra: object) -> str:
    """A stereoCalibrate result as cv2.FileStorage writes it (K1 D1 K2 D2 under ``names``, R, T, E, F …)."""
    truth = true_rig()
    storage = cv2.FileStorage(f".{fmt}", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    storage.write("imageSize", np.array([800, 600], dtype=np.int32))
    storage.write(names[0], truth.left.K)
    storage.write(names[1], truth.left.distortion.reshape(1, -1))
    storage.write(names[2], truth.right.K)
    storage.write(names[3], truth.right.distortion.reshape(1, -1))
    storage.write("R", truth.R_right_left)
    storage.write("T", truth.t_right_left_m.reshape(3, 1) * T_scale)
    storage.write("E", np.eye(3))
    storage.write("rms", 0.21)
    for key, value in extra.items():
        storage.write(key, value)
    return storage.releaseAndGetString()


def assert_is_true_rig(calibration: StereoCalibration) -> None:
    truth = true_rig()
    for got, want in ((calibration.left, truth.left), (calibration.right, truth.right)):
        np.testing.assert_allclose(got.K, want.K, rtol=1e-12)
        np.testing.assert_allclose(got.distortion, want.distortion, rtol=1e-12)
        assert (got.width_px, got.height_px) == (800, 600)
    np.testing.assert_allclose(calibration.R_right_left, truth.R_right_left, atol=1e-12)
    np.testing.assert_allclose(calibration.t_right_left_m, truth.t_right_left_m, atol=1e-12)


NAMINGS = [
    ("K1", "D1", "K2", "D2"),
    ("M1", "D1", "M2", "D2"),  # OpenCV's stereo_calib sample
    ("cameraMatrix1", "distCoeffs1", "cameraMatrix2", "distCoeffs2"),  # stereoCalibrate's argument names
    ("cameraMatrixL", "distCoeffsL", "cameraMatrixR", "distCoeffsR"),
    ("left_K", "left_D", "right_K", "right_D"),
]


@pytest.mark.parametrize("fmt", ["yaml", "json"])
@pytest.mark.parametrize("names", NAMINGS, ids=lambda names: names[0])
def test_a_file_written_by_cv2_filestorage_reads_back(fmt: str, names: tuple[str, str, str, str]) -> None:
    text = opencv_file(fmt, names)
    assert text.startswith("%YAML" if fmt == "yaml" else "{")
    calibration = load_opencv_stereo_calibration(text, fmt=fmt)  # type: ignore[arg-type]
    assert_is_true_rig(calibration)
    assert calibration.R_imu_rig is None
    assert_is_true_rig(load_opencv_stereo_calibration(text))  # the format guessed from the text


@pytest.mark.parametrize("fmt", ["yaml", "json"])
def test_T_in_millimetres(fmt: str) -> None:
    text = opencv_file(fmt, NAMINGS[0], T_scale=1000.0)
    assert_is_true_rig(load_opencv_stereo_calibration(text, translation_unit="mm"))
    with pytest.raises(ValueError, match=r"longer than 5 m: is T in millimetres \(translation_unit='mm'\)"):
        load_opencv_stereo_calibration(text)
    with pytest.raises(ValueError, match="shorter than 1 mm"):
        load_opencv_stereo_calibration(opencv_file(fmt, NAMINGS[0]), translation_unit="mm")


def test_an_opencv_4_yaml_file_with_float32_matrices_and_a_size_sequence() -> None:
    """What OpenCV 3/4 wrote (``%YAML:1.0``, ``imageSize: [w, h]`` from a cv::Size), with R and T in
    float32 printed to 8 digits: R is then orthonormal only to ~1e-7 and is snapped to a rotation."""
    truth = true_rig()

    def matrix(name: str, array: np.ndarray, dt: str = "d") -> str:
        rows, cols = array.reshape(array.shape[0], -1).shape
        data = ", ".join(f"{v:.8g}" for v in array.reshape(-1))
        return (
            f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: {dt}\n   data: [ {data} ]\n"
        )

    text = (
        "%YAML:1.0\n---\nimageSize: [ 800, 600 ]\n"
        + matrix("M1", truth.left.K)
        + matrix("D1", truth.left.distortion.reshape(1, 5))
        + matrix("M2", truth.right.K)
        + matrix("D2", truth.right.distortion.reshape(1, 5))
        + matrix("R", truth.R_right_left.astype(np.float32), "f")
        + matrix("T", truth.t_right_left_m.reshape(3, 1).astype(np.float32) * 1000, "f")
    )
    calibration = load_opencv_stereo_calibration(text, translation_unit="mm")
    np.testing.assert_allclose(calibration.R_right_left, truth.R_right_left, atol=1e-6)
    np.testing.assert_allclose(calibration.R_right_left.T @ calibration.R_right_left, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(calibration.t_right_left_m, truth.t_right_left_m, atol=1e-7)
    np.testing.assert_allclose(calibration.K1, truth.left.K)


def test_a_plain_json_dict_of_lists_with_sections_and_an_imu_rotation() -> None:
    truth = true_rig()
    import json

    text = json.dumps(
        {
            "left": {
                "K": truth.left.K.tolist(),
                "D": truth.left.distortion.tolist(),
                "width": 800,
                "height": 600,
            },
            "right": {
                "camera_matrix": truth.right.K.tolist(),
                "distortion_coefficients": truth.right.distortion.tolist(),
                "image_size": [800, 600],
            },
            "R": truth.R_right_left.tolist(),
            "T": truth.t_right_left_m.tolist(),
            "R_imu_rig": R_IMU_RIG_UPWARD.tolist(),
        }
    )
    calibration = load_opencv_stereo_calibration(text)
    assert_is_true_rig(calibration)
    assert calibration.R_imu_rig is not None
    np.testing.assert_allclose(calibration.R_imu_rig, R_IMU_RIG_UPWARD)


@pytest.mark.parametrize(
    ("key", "transform", "transposed"),
    [
        ("T_imu_cam", "4x4", False),  # p_imu = T_imu_cam · p_cam
        ("T_cam_imu", "4x4", True),  # Kalibr's direction: p_cam = T_cam_imu · p_imu
        ("body_T_cam0", "4x4", False),  # VINS-Fusion's config files
        ("R_rig_imu", "3x3", True),
    ],
)
def test_imu_rotations_of_other_tools(key: str, transform: str, transposed: bool) -> None:
    R_imu_rig, _ = cv2.Rodrigues(np.array([0.02, -0.01, 1.5]))
    R = R_imu_rig.T if transposed else R_imu_rig
    value = np.eye(4) if transform == "4x4" else R
    if transform == "4x4":
        value[:3, :3] = R
        value[:3, 3] = [0.01, -0.02, 0.05]
    calibration = load_opencv_stereo_calibration(opencv_file("yaml", NAMINGS[0], **{key: value}))
    assert calibration.R_imu_rig is not None
    np.testing.assert_allclose(calibration.R_imu_rig, R_imu_rig, atol=1e-12)
    model = calibration.to_rig_model()
    np.testing.assert_allclose(model.R_imu_rig, R_imu_rig, atol=1e-12)
    with pytest.raises(ValueError, match="all give the IMU rotation"):
        load_opencv_stereo_calibration(
            opencv_file("yaml", NAMINGS[0], **{key: value, "R_imu_rig": np.eye(3)})
        )


def test_to_rig_model_mounts_both_cameras_on_the_imu() -> None:
    truth = true_rig()
    calibration = load_opencv_stereo_calibration(opencv_file("json", NAMINGS[0]))
    with pytest.raises(ValueError, match="no IMU rotation"):
        calibration.to_rig_model()
    model = calibration.to_rig_model(R_IMU_RIG_UPWARD)
    np.testing.assert_allclose(model.R_imu_rig, R_IMU_RIG_UPWARD)
    # each camera's R_device_cam takes its own frame into the IMU's: p_imu = R_imu_rig · p_left and
    # p_left = R_right_leftᵀ · (p_right − T)
    np.testing.assert_allclose(model.left.R_device_cam, R_IMU_RIG_UPWARD)
    np.testing.assert_allclose(model.right.R_device_cam, R_IMU_RIG_UPWARD @ truth.R_right_left.T, atol=1e-12)
    # the model projects a lamp as the true rig does
    lamp_rig_m = np.array([[0.3, -0.2, 2.5]])
    for got, want in zip(model.project(lamp_rig_m), truth.project(lamp_rig_m), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    with pytest.raises(ValueError, match="R_imu_rig is not a rotation"):
        calibration.to_rig_model(2 * np.eye(3))


@pytest.mark.parametrize("fmt", ["yaml", "json"])
def test_our_writer_round_trips(fmt: str) -> None:
    calibration = load_opencv_stereo_calibration(opencv_file("yaml", NAMINGS[0]))
    with_imu = StereoCalibration(
        calibration.left, calibration.right, calibration.R, calibration.T_m, R_imu_rig=R_IMU_RIG_UPWARD
    )
    text = write_opencv_stereo_calibration(with_imu, fmt=fmt)  # type: ignore[arg-type]
    back = load_opencv_stereo_calibration(text)
    assert_is_true_rig(back)
    assert back.R_imu_rig is not None
    np.testing.assert_allclose(back.R_imu_rig, R_IMU_RIG_UPWARD)


def test_a_file_without_an_image_size_takes_it_from_the_caller() -> None:
    """OpenCV's stereo_calib sample writes intrinsics.yml (M1 D1 M2 D2) and extrinsics.yml (R T …) only."""
    text = opencv_file("yaml", NAMINGS[1]).replace("imageSize:", "unrelated:")
    with pytest.raises(ValueError, match="no image size"):
        load_opencv_stereo_calibration(text)
    assert_is_true_rig(load_opencv_stereo_calibration(text, image_size_px=(800, 600)))
    with pytest.raises(ValueError, match="the file gives a 800×600 px left image, the given size is 640×480"):
        load_opencv_stereo_calibration(opencv_file("yaml", NAMINGS[0]), image_size_px=(640, 480))


# --- malformed files --------------------------------------------------------------------------------------


def yaml_with(replace: tuple[str, str] | None = None, **extra: object) -> str:
    text = opencv_file("yaml", NAMINGS[0], **extra)
    if replace is not None:
        assert replace[0] in text
        text = text.replace(*replace, 1)
    return text


def replaced(name: str, value: np.ndarray) -> str:
    """The YAML file of :func:`opencv_file` with matrix ``name`` replaced by ``value``."""
    storage = cv2.FileStorage(".yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    storage.write(name, value)
    node = storage.releaseAndGetString().split("---\n", 1)[1].rstrip("\n").split("\n")
    lines = opencv_file("yaml", NAMINGS[0]).split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith(f"{name}:"))
    end = next(i for i in range(start + 1, len(lines)) if not lines[i].startswith(" "))
    return "\n".join(lines[:start] + node + lines[end:])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the calibration file is empty"),
        ("  \n", "the calibration file is empty"),
        (
            "%YAML:1.0\nK1: [1, 2\n",
            "not a YAML file cv2.FileStorage can read: .*Missing , between the elements",
        ),
        ('{"K1": [1, NaN]}', "not a JSON file cv2.FileStorage can read"),
        ('{"K1": [1, 2}', "not a JSON file cv2.FileStorage can read"),
        ("[1, 2]", "mapping of names to values at the top"),
        (yaml_with(("K2:", "Kx:")), "no right camera matrix: expected K2 .*cameraMatrixR, right_K"),
        (yaml_with(("D1:", "Dx:")), "no left distortion coefficients: expected D1"),
        (yaml_with(("R:", "Rx:")), r"no rotation between the cameras: expected R"),
        (yaml_with(("T:", "Tx:")), r"no translation between the cameras: expected T"),
        (yaml_with(M1=np.eye(3)), "K1, M1 all give K1: keep one"),
        (yaml_with(("rows: 3\n   cols: 3", "rows: 2\n   cols: 3")), "K1 is not a valid OpenCV matrix"),
        (
            yaml_with(("imageSize:", "unused:"), image_width=800),
            "image_width is given without the other image side",
        ),
        (yaml_with(("imageSize:", "unused:"), image_width=800, image_height=0.5), "positive whole pixels"),
    ],
    ids=lambda value: value[:30] if isinstance(value, str) else None,
)
def test_malformed_files_give_clear_errors(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_opencv_stereo_calibration(text)


def test_malformed_values_give_clear_errors() -> None:
    truth = true_rig()
    cases = [
        ("K1", np.ones((3, 4)), "K1 must be a 3×3 camera matrix, got shape"),
        ("K1", np.array([[700.0, 0, 400], [0, 700, 300], [0.1, 0, 1]]), r"K1 must be a camera matrix \[\[fx"),
        ("K1", np.array([[-700.0, 0, 400], [0, 700, 300], [0, 0, 1]]), "positive focal lengths"),
        ("K2", np.array([[7.0, 0, 400], [0, 7, 300], [0, 0, 1]]), "right camera's fx = 7 px is outside"),
        (
            "K1",
            np.array([[700.0, 0, 900], [0, 700, 300], [0, 0, 1]]),
            "principal point .* outside its 800×600",
        ),
        ("D2", np.full((1, 5), 2e4), "right camera's distortion coefficients must lie within"),
        ("D1", np.zeros((2, 5)), "D1 must be a row or a column"),
        ("D1", np.zeros((1, 3)), "D1 must hold 4, 5, 8, 12 or 14 coefficients"),
        ("T", np.array([[np.nan], [0.0], [0.0]]), "T holds a non-finite value"),
        ("T", np.zeros((3, 1)), "shorter than 1 mm"),
        ("T", np.zeros((4, 1)), "T must hold 3 numbers"),
        ("R", 1.01 * truth.R_right_left, "R is not a rotation matrix: RᵀR differs from I by 0.02"),
        ("R", np.diag([1.0, 1.0, -1.0]), "R is a reflection"),
        ("R", np.ones((2, 2)), "R must be a 3×3 rotation matrix"),
    ]
    for name, value, message in cases:
        with pytest.raises(ValueError, match=message):
            load_opencv_stereo_calibration(replaced(name, value))


def test_a_rotation_vector_is_accepted_for_R() -> None:
    truth = true_rig()
    rvec, _ = cv2.Rodrigues(truth.R_right_left)
    calibration = load_opencv_stereo_calibration(replaced("R", rvec))
    np.testing.assert_allclose(calibration.R_right_left, truth.R_right_left, atol=1e-12)


def test_stereo_calibration_checks_its_cameras() -> None:
    camera = CameraIntrinsics.from_pinhole(
        700, 700, 400, 300, width_px=800, height_px=600, R_device_cam=np.eye(3)
    )
    with pytest.raises(ValueError, match="left camera must be a CameraIntrinsics"):
        StereoCalibration("K", camera, np.eye(3), [-0.1, 0, 0])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="T must be 3 finite numbers"):
        StereoCalibration(camera, camera, np.eye(3), [-0.1, 0])
