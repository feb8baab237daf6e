"""Camera calibration round trips: simulate → estimate → compare with the simulator's ground truth.

Row time: frames of one known lamp from :func:`app.simulation.camera.simulate_frame` (noise, bloom and
saturation on by default), the 1080p camera (25 µs rows) and Paper A's (15 µs rows), a tone and a
Manchester id. Intrinsics: chessboards rendered through a known K and Brown–Conrady distortion.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from app.algorithms.camera.calibrate import (
    BeaconSpec,
    calibrate_intrinsics,
    estimate_row_time,
)
from app.simulation.camera import (
    CameraModel,
    SimLed,
    SimOptions,
    hd_camera,
    paper_a_front_camera,
    simulate_frame,
)

CEILING_M = 2.65
LAMP_XY = np.array([1.5, 1.5])
#: the target of issue 10: the row time within 0.5 % from 5 frames of one known beacon
TARGET = 0.005


def lamp_frames(
    camera: CameraModel,
    beacon: BeaconSpec,
    seed: int,
    *,
    n: int = 5,
    options: SimOptions | None = None,
    distances_m: tuple[float, float] = (0.8, 1.8),
) -> list[NDArray[np.uint8]]:
    """``n`` frames of one lamp seen from below, the phone at a random distance and offset each time."""
    rng = np.random.default_rng(seed)
    lamp = SimLed(1, np.array([*LAMP_XY, CEILING_M]), 0.20, beacon.waveform(), beacon.scheme, beacon.value)
    frames = []
    for _ in range(n):
        position = np.array([*(LAMP_XY + rng.uniform(-0.25, 0.25, 2)), CEILING_M - rng.uniform(*distances_m)])
        frames.append(simulate_frame(camera, [lamp], np.eye(3), position, options=options, rng=rng).image)
    return frames


def relative_error(estimate: float | None, truth: float) -> float:
    assert estimate is not None
    return (estimate - truth) / truth


# --- row time -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("camera", [hd_camera(), paper_a_front_camera()], ids=["1080p", "paper_a"])
@pytest.mark.parametrize(
    "beacon", [BeaconSpec("tone", 2000), BeaconSpec("manchester", 5)], ids=["tone", "manchester"]
)
@pytest.mark.parametrize("seed", [1, 2])
def test_row_time_within_half_a_percent_from_five_frames(
    camera: CameraModel, beacon: BeaconSpec, seed: int
) -> None:
    # JPEG at quality 90 on top of the default sensor (noise, bloom, clipped stripes), as a phone saves them
    frames = lamp_frames(camera, beacon, seed, options=SimOptions(jpeg_quality=90))
    estimate = estimate_row_time(frames, beacon, exposure_s=camera.exposure_s)
    assert estimate.success and estimate.frames_used == 5, [f.reason for f in estimate.frames]
    error = relative_error(estimate.row_time_s, camera.row_time_s)
    assert abs(error) < TARGET
    # the stated σ is honest: the error lies within 5 σ, plus a 0.01 % floor for what the sensor adds
    # beyond the model (bloom spill, JPEG); and the σ itself claims the target
    assert estimate.row_time_sigma_s is not None
    assert abs(error) * camera.row_time_s < 5 * estimate.row_time_sigma_s + 1e-4 * camera.row_time_s
    assert estimate.row_time_sigma_s < TARGET * camera.row_time_s
    for frame in estimate.frames:
        assert frame.fit is not None and not frame.fit.reversed
        # each frame on its own is within the target too (the mean is not hiding a bad frame)
        assert abs(relative_error(frame.fit.row_time_s, camera.row_time_s)) < TARGET
    # a tone's stripe period is 1/(f·t_row) rows (docs/physics.md §1.1)
    if beacon.scheme == "tone":
        period = estimate.frames[0].fit.stripe_period_rows if estimate.frames[0].fit else None
        assert period == pytest.approx(1 / (beacon.value * camera.row_time_s), rel=TARGET)
    # the linear sensor's exposure comes back: within 10 % (a clipped ramp of 4–7 rows), and consistent
    assert abs(relative_error(estimate.exposure_s, camera.exposure_s)) < 0.10
    assert estimate.exposure_check is not None and estimate.exposure_check.consistent


@pytest.mark.parametrize(
    "beacon", [BeaconSpec("tone", 3000), BeaconSpec("manchester_ext", 40000)], ids=["tone", "ext"]
)
def test_a_tone_curve_the_model_lacks_still_gives_the_row_time(beacon: BeaconSpec) -> None:
    camera = hd_camera()
    frames = lamp_frames(camera, beacon, seed=7)
    # a display gamma of 2.2 applied by the "ISP": the model's linear envelope no longer fits exactly
    curved = [np.rint(255 * (f / 255.0) ** (1 / 2.2)).astype(np.uint8) for f in frames]
    estimate = estimate_row_time(curved, beacon)
    assert estimate.success and estimate.frames_used == 5
    assert abs(relative_error(estimate.row_time_s, camera.row_time_s)) < TARGET
    # no exposure was stated: nothing to check, but the estimate is reported with its σ
    assert estimate.exposure_check is None and estimate.exposure_sigma_s is not None


def test_a_wrongly_stated_exposure_is_flagged() -> None:
    camera = hd_camera()  # exposes 100 µs
    beacon = BeaconSpec("manchester", 9)
    frames = lamp_frames(camera, beacon, seed=3)
    wrong = estimate_row_time(frames, beacon, exposure_s=30e-6)
    right = estimate_row_time(frames, beacon, exposure_s=100e-6)
    assert wrong.exposure_check is not None and not wrong.exposure_check.consistent
    assert "not at the stated exposure" in wrong.exposure_check.detail
    assert right.exposure_check is not None and right.exposure_check.consistent
    # the stated exposure is only a starting value: the row time does not depend on it
    for estimate in (wrong, right):
        assert abs(relative_error(estimate.row_time_s, camera.row_time_s)) < TARGET


def test_an_exposure_near_a_tones_period_is_seen_folded() -> None:
    # 4 kHz (P = 250 µs) exposed 200 µs: a box of width T and one of P − T shape the stripes alike
    # (a window and its complement in the period), so the stripes show 50 µs
    camera = dataclasses.replace(hd_camera(), exposure_s=200e-6)
    beacon = BeaconSpec("tone", 4000)
    estimate = estimate_row_time(lamp_frames(camera, beacon, seed=11), beacon, exposure_s=200e-6)
    assert estimate.success and abs(relative_error(estimate.row_time_s, camera.row_time_s)) < TARGET
    # the low contrast left (|sinc(0.8)| = 0.23, docs/physics.md §1.3) blurs the ramps: within 30 %
    assert abs(relative_error(estimate.exposure_s, 50e-6)) < 0.3
    assert estimate.exposure_check is not None and estimate.exposure_check.consistent
    assert "show as 50 µs" in estimate.exposure_check.detail
    assert estimate.exposure_s is not None
    assert estimate.exposure_aliases_s[0] == pytest.approx(250e-6 - estimate.exposure_s)


def test_upside_down_frames_of_an_id_read_backwards() -> None:
    camera = hd_camera()
    beacon = BeaconSpec("manchester", 77)
    frames = [np.ascontiguousarray(np.flipud(f)) for f in lamp_frames(camera, beacon, seed=4)]
    estimate = estimate_row_time(frames, beacon)
    assert estimate.success and estimate.frames_used == 5
    assert all(f.fit is not None and f.fit.reversed for f in estimate.frames)
    assert abs(relative_error(estimate.row_time_s, camera.row_time_s)) < TARGET


def test_a_non_default_slot_time() -> None:
    camera = hd_camera()
    beacon = BeaconSpec("manchester", 12, slot_time_s=120e-6)
    frames = lamp_frames(camera, beacon, seed=5)
    estimate = estimate_row_time(frames, beacon)
    assert estimate.success and abs(relative_error(estimate.row_time_s, camera.row_time_s)) < TARGET
    # the stripes only measure slot time / row time: the same frames read as 80 µs slots give a row time
    # 80/120 as long — the beacon's timing must be known, it is the clock the row time is measured with
    misread = estimate_row_time(frames, BeaconSpec("manchester", 12))
    assert misread.success
    assert abs(relative_error(misread.row_time_s, camera.row_time_s * 80 / 120)) < TARGET


def test_frames_of_another_beacon_or_of_nothing_are_not_used() -> None:
    camera = hd_camera()
    frames = lamp_frames(camera, BeaconSpec("manchester", 5), seed=6, n=3)
    # id 4 differs from id 5 in two bits: the pattern does not fit
    other = estimate_row_time(frames, BeaconSpec("manchester", 4))
    assert not other.success and other.frames_used == 0
    assert all(f.reason and "explains only" in f.reason for f in other.frames)
    rng = np.random.default_rng(6)
    empty = [rng.integers(15, 25, (1080, 1920), dtype=np.uint8) for _ in range(2)]
    nothing = estimate_row_time(empty, BeaconSpec("manchester", 5))
    assert not nothing.success and [f.reason for f in nothing.frames] == ["no lamp found in the frame"] * 2
    none = estimate_row_time([], BeaconSpec("manchester", 5))
    assert not none.success and none.reason == "no frames given"


def test_a_frame_of_another_tone_is_set_aside_as_an_outlier() -> None:
    camera = hd_camera()
    frames = lamp_frames(camera, BeaconSpec("tone", 2000), seed=8, n=4)
    # a 3000 Hz lamp fits "2000 Hz" perfectly at 1.5 × the row time: only the other frames can tell
    frames += lamp_frames(camera, BeaconSpec("tone", 3000), seed=9, n=1)
    estimate = estimate_row_time(frames, BeaconSpec("tone", 2000))
    assert estimate.success and estimate.frames_used == 4
    odd = estimate.frames[4]
    assert not odd.used and odd.reason and "median" in odd.reason
    assert odd.fit is not None and odd.fit.row_time_s == pytest.approx(1.5 * camera.row_time_s, rel=TARGET)
    assert abs(relative_error(estimate.row_time_s, camera.row_time_s)) < TARGET


def test_two_tone_lamps_in_one_frame_are_ambiguous() -> None:
    camera = hd_camera()
    rng = np.random.default_rng(10)
    lamps = [
        SimLed(i, np.array([x, 1.5, CEILING_M]), 0.2, BeaconSpec("tone", f).waveform(), "tone", f)
        for i, (x, f) in enumerate(((1.5, 2000), (1.9, 3000)))
    ]
    frame = simulate_frame(camera, lamps, np.eye(3), np.array([1.6, 1.5, 1.45]), rng=rng).image
    estimate = estimate_row_time([frame], BeaconSpec("tone", 2000))
    assert not estimate.success
    assert "photograph the known lamp alone" in (estimate.frames[0].reason or "")


def test_malformed_input_raises() -> None:
    beacon = BeaconSpec("tone", 2000)
    with pytest.raises(ValueError, match="the first"):
        estimate_row_time([np.zeros((100, 200), np.uint8), np.zeros((200, 100), np.uint8)], beacon)
    with pytest.raises(ValueError, match="2-D uint8"):
        estimate_row_time([np.zeros((100, 200))], beacon)  # type: ignore[list-item]  # float, deliberately
    with pytest.raises(ValueError, match="slot time"):
        estimate_row_time([], BeaconSpec("tone", 2000, slot_time_s=80e-6))
    with pytest.raises(ValueError, match="within"):
        estimate_row_time([], BeaconSpec("manchester", 300))


# --- intrinsics -----------------------------------------------------------------------------------------

BOARD_SQUARES = (10, 7)  #: squares across and down; OpenCV's pattern is the inner corners (9, 6)
SQUARE_M = 0.03
PHOTO_SIZE = (960, 720)
TRUE_K = np.array([[830.0, 0.0, 490.0], [0.0, 834.0, 352.0], [0.0, 0.0, 1.0]])
TRUE_DISTORTION = np.array([-0.12, 0.06, 0.0008, -0.0005, -0.01])


def board_texture(px_per_square: int = 48) -> NDArray[np.uint8]:
    """The printed board: dark and light squares with a one-square white margin."""
    across, down = BOARD_SQUARES
    texture = np.full(((down + 2) * px_per_square, (across + 2) * px_per_square), 230, np.uint8)
    for r in range(down):
        for c in range(across):
            if (r + c) % 2 == 0:
                y, x = (r + 1) * px_per_square, (c + 1) * px_per_square
                texture[y : y + px_per_square, x : x + px_per_square] = 25
    return texture


def distortion_maps(K: NDArray[np.float64], distortion: NDArray[np.float64], size: tuple[int, int]):
    """For every pixel of the distorted photo, where it lies in the ideal (pinhole) image."""
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    ideal = cv2.undistortPoints(pixels, K, distortion, None, K, criteria=criteria).reshape(height, width, 2)
    return ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32)


def render_chessboards(
    n: int,
    seed: int,
    *,
    K: NDArray[np.float64] = TRUE_K,
    distortion: NDArray[np.float64] = TRUE_DISTORTION,
    size: tuple[int, int] = PHOTO_SIZE,
) -> list[NDArray[np.uint8]]:
    """``n`` photos of the whole board, each at a random tilt (±0.6 rad), roll, distance and offset.

    The pinhole image is the board warped by its homography K·[r1 r2 t] at 3× supersampling and area-
    averaged; lens distortion is applied by remapping it through :func:`distortion_maps`; then a 0.7 px
    Gaussian blur and 2 DN of noise.
    """
    rng = np.random.default_rng(seed)
    maps = distortion_maps(K, distortion, size)
    texture = board_texture()
    px = texture.shape[1] / (BOARD_SQUARES[0] + 2)
    # texture pixel → board metres, the first inner corner at the origin
    board_from_texture = np.array([[SQUARE_M / px, 0, -SQUARE_M], [0, SQUARE_M / px, -SQUARE_M], [0, 0, 1]])
    centre = np.array([(BOARD_SQUARES[0] - 2) * SQUARE_M / 2, (BOARD_SQUARES[1] - 2) * SQUARE_M / 2, 0.0])
    ss = 3
    supersample = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])
    width, height = size
    outline = np.array([[-1, -1, 0], [BOARD_SQUARES[0] - 1, -1, 0], [-1, BOARD_SQUARES[1] - 1, 0],
                        [BOARD_SQUARES[0] - 1, BOARD_SQUARES[1] - 1, 0]], dtype=float) * SQUARE_M  # fmt: skip
    photos: list[NDArray[np.uint8]] = []
    while len(photos) < n:
        rvec = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4)])
        R, _ = cv2.Rodrigues(rvec)
        z = rng.uniform(0.4, 0.6)
        target = np.array([rng.uniform(-0.1, 0.1) * z, rng.uniform(-0.07, 0.07) * z, z])
        t = target - R @ centre
        corners, _ = cv2.projectPoints(outline, rvec, t, K, distortion)
        if not (np.all(corners >= 20) and np.all(corners.reshape(-1, 2) <= np.array(size) - 20)):
            continue  # the whole board in view, as a user is told to photograph it
        # a plane Z = 0 images through the homography K·[r1 r2 t] (docs/physics.md §3.1)
        H = supersample @ K @ np.column_stack([R[:, 0], R[:, 1], t]) @ board_from_texture
        hi = cv2.warpPerspective(
            texture, H, (width * ss, height * ss), flags=cv2.INTER_LINEAR, borderValue=120
        )
        ideal = cv2.resize(hi, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        photo = cv2.remap(
            ideal, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=120
        )
        photo = cv2.GaussianBlur(photo, (0, 0), 0.7) + rng.normal(0.0, 2.0, photo.shape)
        photos.append(np.clip(np.rint(photo), 0, 255).astype(np.uint8))
    return photos


def pattern() -> tuple[int, int]:
    return BOARD_SQUARES[0] - 1, BOARD_SQUARES[1] - 1


@pytest.mark.parametrize("seed", [1, 2])
def test_intrinsics_from_chessboards_match_the_true_lens(seed: int) -> None:
    photos = render_chessboards(12, seed)
    estimate = calibrate_intrinsics(photos, pattern(), SQUARE_M)
    assert estimate.success and estimate.views_used == 12
    assert (estimate.width_px, estimate.height_px) == PHOTO_SIZE
    # corners are found to a few hundredths of a pixel on these sharp, mildly noisy photos
    assert estimate.rms_px is not None and estimate.rms_px < 0.1
    fitted = (estimate.fx_px, estimate.fy_px, estimate.cx_px, estimate.cy_px)
    sigmas = (estimate.fx_sigma_px, estimate.fy_sigma_px, estimate.cx_sigma_px, estimate.cy_sigma_px)
    truth = (TRUE_K[0, 0], TRUE_K[1, 1], TRUE_K[0, 2], TRUE_K[1, 2])
    for value, sigma, true in zip(fitted, sigmas, truth, strict=True):
        assert value is not None and sigma is not None and sigma > 0
        # 12 tilted views pin f and c to ~0.1 px; 1 px is 0.12 % of f. The rendering (texture resampling,
        # blur) biases corners slightly, so the σ is checked loosely: within 5 σ
        assert abs(value - true) < 1.0
        assert abs(value - true) < 5 * sigma + 0.05
    # the distortion is compared by what it does, not by its (correlated) coefficients: over the middle 60 %
    # of the photo, which every board covered, a pixel undistorted with the estimate (K and distortion)
    # lands within half a pixel of where the true lens puts it; the corners rest on an extrapolated k3
    K = np.array([[fitted[0], 0, fitted[2]], [0, fitted[1], fitted[3]], [0, 0, 1]], dtype=float)
    width, height = PHOTO_SIZE
    u, v = np.meshgrid(np.linspace(0.2 * width, 0.8 * width, 15), np.linspace(0.2 * height, 0.8 * height, 11))
    points = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    truly = cv2.undistortPoints(points, TRUE_K, TRUE_DISTORTION, None, TRUE_K)
    estimated = cv2.undistortPoints(points, K, np.array(estimate.distortion), None, TRUE_K)
    assert float(np.abs(truly - estimated).max()) < 0.5
    assert len(estimate.distortion) == len(estimate.distortion_sigma) == 5


def test_fix_k3_keeps_it_zero() -> None:
    estimate = calibrate_intrinsics(render_chessboards(8, 3), pattern(), SQUARE_M, fix_k3=True)
    assert estimate.success and estimate.distortion[4] == 0.0
    assert estimate.fx_px is not None and abs(estimate.fx_px - TRUE_K[0, 0]) < 0.005 * TRUE_K[0, 0]


def test_fewer_than_three_usable_views_are_refused_with_reasons() -> None:
    photos = render_chessboards(2, 4)
    blank = np.full(PHOTO_SIZE[::-1], 120, np.uint8)
    estimate = calibrate_intrinsics([*photos, blank], pattern(), SQUARE_M)
    assert not estimate.success and estimate.fx_px is None
    assert estimate.reason == "the board was found in 2 photo(s); at least 3 are needed"
    assert [v.used for v in estimate.views] == [True, True, False]
    assert "inner corners" in (estimate.views[2].reason or "")
    # the wrong pattern (squares instead of inner corners) finds no board at all
    wrong = calibrate_intrinsics(photos, BOARD_SQUARES, SQUARE_M)
    assert not wrong.success and not any(v.used for v in wrong.views)


def test_intrinsics_input_is_checked() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        calibrate_intrinsics([], (1, 5), SQUARE_M)
    with pytest.raises(ValueError, match="square_size_m"):
        calibrate_intrinsics([], pattern(), 0.0)
    with pytest.raises(ValueError, match="the first"):
        calibrate_intrinsics(
            [np.zeros((10, 20), np.uint8), np.zeros((20, 10), np.uint8)], pattern(), SQUARE_M
        )
