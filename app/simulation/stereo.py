"""Stereo-pair simulator: one :func:`~app.simulation.camera.simulate_frame` per camera of a calibrated rig.

Model (Paper B's binocular receiver, docs/physics.md §4), on top of the single-frame model of
:mod:`app.simulation.camera`:

1. **Rig pose** — :class:`StereoPose` is the baseline midpoint in the venue and the IMU attitude
   (heading, pitch, roll in the device convention of :func:`app.algorithms.geometry.R_world_device_from_attitude`),
   so ``R_world_rig = R_world_imu · R_imu_rig`` (:mod:`app.algorithms.stereo.rig`). Each camera's pose
   follows from the rig geometry: ``R_world_left = R_world_rig``, ``R_world_right = R_world_rig · R_right_leftᵀ``,
   centres ``c = c_mid + R_world_rig · (C_rig − midpoint_rig)`` with ``C_rig`` = 0 (left) or
   ``−R_right_leftᵀ · t_right_left`` (right).
2. **One clock, one set of lamps** — both frames see the same :class:`SimLed` objects. A lamp's controller
   runs on its own phase but the two cameras look at the *same* lamp at the same time: the right frame's
   rows start ``time_skew_s`` after the left's (0 = hardware-synchronised pair), so lamp i's waveform
   time at the right frame's start is ``phase_left_i + time_skew_s``. :func:`simulate_frame` draws each
   frame's start and lamp phases itself (first from ``rng``, documented order); the right frame is therefore
   rendered with each lamp's waveform read with a fixed time offset (the same slots, shifted in time) that
   maps the phases it draws onto the left frame's. The draws are predicted from a copy of ``rng`` and
   checked after rendering. The right frame's reported ``frame_start_s`` and ``LedTruth.phase_s`` are then
   rewritten onto the common clock and the real waveforms.
3. **Motion** (optional) — ``options.camera_velocity_world_m_s`` is taken as the velocity of the rig's
   reference point (baseline midpoint, venue frame) and ``options.camera_angular_velocity_cam_rad_s`` as
   the rig's angular rate in the rig frame. Each camera gets its own rigid-body share: centre velocity
   ``v + ω_world × (c − c_mid)`` and angular rate in its own frame (``R_right_left · ω`` for the right).
   The pose is the pose at the middle of the *left* frame's readout; the right camera is rendered at the
   middle of its own readout, ``Δt = time_skew_s + v_mid,R·t_row,R − v_mid,L·t_row,L`` later, with the
   simulator's constant-rate motion ``R·exp([ω]× Δt)``, ``c + v·Δt``. For a static rig the skew moves
   nothing.
4. **Ground truth** — for every lamp visible in both frames: its id and index, its rig-frame vector from
   the baseline midpoint ``l_rig_m`` (Paper B's l), and its pixel centres from :meth:`StereoRigModel.project`
   at the pose (equal to each frame's ``LedTruth.centre_px`` for a static rig rendered with
   :func:`stereo_cameras`); each frame's own :class:`LedTruth` is kept too.

Known limitation: with ``SimOptions.brightness_gradient > 0`` :func:`simulate_frame` draws each lamp's
gradient direction per frame, so the two views of a lamp get independent gradient directions (a real lamp
has one); it cannot be set from outside without changing :mod:`app.simulation.camera`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.beacons.waveform import BeaconWaveform
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.geometry import R_world_device_from_attitude
from app.algorithms.stereo.rig import StereoRigModel
from app.simulation.camera import CameraModel, LedTruth, SimLed, SimOptions, SimulatedFrame, simulate_frame
from app.simulation.scenes import PAPER_B_CEILING_M, paper_b_corridor, scene_leds

FloatArray = NDArray[np.float64]

#: Paper B's grid test: the lights are 2.6 m above the rig (m)
PAPER_B_LIGHTS_ABOVE_RIG_M = 2.6
#: height of the rig (baseline midpoint) above the floor in that test: 3.1 m ceiling − 2.6 m (m)
PAPER_B_RIG_HEIGHT_M = round(PAPER_B_CEILING_M - PAPER_B_LIGHTS_ABOVE_RIG_M, 9)
#: default rolling-shutter timing of :func:`stereo_cameras` (s): CameraModel's defaults (docs/physics.md
#: §7: 25 µs per row, 100 µs exposure); Paper B does not state its module's timing [U]
DEFAULT_ROW_TIME_S = 25e-6
DEFAULT_EXPOSURE_S = 100e-6


# ------------------------------------------------------------------------------------------------
# Pose
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StereoPose:
    """True pose of a stereo rig: its reference point in the venue and the IMU attitude.

    Attributes
    ----------
    position_m : ndarray of shape (3,)
        The rig's reference point, the baseline midpoint (``StereoRigModel.midpoint_rig_m``), in the venue (m).
    heading_deg : float
        IMU (device) heading ψ, clockwise from venue +y (deg).
    pitch_deg, roll_deg : float
        IMU pitch θ and roll φ (deg), device convention (:class:`ImuAttitude`).

    Raises
    ------
    ValueError
        If the position is not three finite numbers or an angle is not finite.
    """

    position_m: FloatArray
    heading_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def __post_init__(self) -> None:
        p = np.array(self.position_m, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError("position_m must be three finite numbers (m)")
        p.setflags(write=False)
        object.__setattr__(self, "position_m", p)
        for name in ("heading_deg", "pitch_deg", "roll_deg"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)

    @property
    def attitude(self) -> ImuAttitude:
        """The true IMU reading of this pose (what a perfect IMU reports)."""
        return ImuAttitude(self.heading_deg, self.pitch_deg, self.roll_deg)

    @property
    def R_world_imu(self) -> FloatArray:
        """IMU(device)-to-venue rotation ``Rz(−ψ)·Rx(θ)·Ry(φ)``, shape (3, 3)."""
        return R_world_device_from_attitude(self.heading_deg, self.pitch_deg, self.roll_deg)

    def R_world_rig(self, rig: StereoRigModel) -> FloatArray:
        """Rig-to-venue rotation ``R_world_imu · R_imu_rig``, shape (3, 3)."""
        return rig.R_world_rig(self.R_world_imu)

    def camera_rotations(self, rig: StereoRigModel) -> tuple[FloatArray, FloatArray]:
        """``(R_world_left, R_world_right)``, each (3, 3): ``R_world_rig`` and ``R_world_rig · R_right_leftᵀ``."""
        R = self.R_world_rig(rig)
        return R, R @ rig.R_right_left.T

    def camera_centres_world_m(self, rig: StereoRigModel) -> tuple[FloatArray, FloatArray]:
        """Venue positions (m) of the left and the right camera centre, each shape (3,).

        ``c = position_m + R_world_rig · (C_rig − midpoint_rig_m)``, C_rig = 0 (left) or the right
        centre ``−R_right_leftᵀ · t_right_left_m``.
        """
        R = self.R_world_rig(rig)
        left = self.position_m + R @ (np.zeros(3) - rig.midpoint_rig_m)
        right = self.position_m + R @ (rig.right_centre_rig_m - rig.midpoint_rig_m)
        return left, right

    def to_rig(self, rig: StereoRigModel, points_world_m: ArrayLike) -> FloatArray:
        """Rig-frame vectors from the baseline midpoint to venue points, (N, 3) → (N, 3) (m).

        ``l = R_world_rigᵀ · (p − position_m)``: Paper B's l for a lamp at p.
        """
        P = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
        return (P - self.position_m) @ self.R_world_rig(rig)


# ------------------------------------------------------------------------------------------------
# Cameras, lamps
# ------------------------------------------------------------------------------------------------


def _camera_model(
    intrinsics: CameraIntrinsics, row_time_s: float, exposure_s: float, name: str
) -> CameraModel:
    return CameraModel(
        intrinsics.width_px,
        intrinsics.height_px,
        np.array(intrinsics.K, dtype=float),
        np.array(intrinsics.distortion, dtype=float),
        row_time_s=row_time_s,
        exposure_s=exposure_s,
        name=name,
    )


def stereo_cameras(
    rig: StereoRigModel, *, row_time_s: float = DEFAULT_ROW_TIME_S, exposure_s: float = DEFAULT_EXPOSURE_S
) -> tuple[CameraModel, CameraModel]:
    """The rig's two cameras as the simulator's rolling-shutter :class:`CameraModel` s.

    Parameters
    ----------
    rig : StereoRigModel
    row_time_s : float
        Delay between consecutive rows' exposure starts (s), both cameras.
    exposure_s : float
        Exposure of each row (s), both cameras.

    Returns
    -------
    (left, right) : tuple of CameraModel
        Each with its intrinsics' size, K and distortion (copied).
    """
    return (
        _camera_model(rig.left, row_time_s, exposure_s, "stereo left"),
        _camera_model(rig.right, row_time_s, exposure_s, "stereo right"),
    )


def paper_b_pair_leds() -> list[SimLed]:
    """Paper B's lamp pair: two Ø 7 cm downlights 0.6 m apart at z = 3.1 m, Manchester ids 1 and 2.

    The first pair of :func:`app.simulation.scenes.paper_b_corridor` (scene LEDs D1, D2 at
    x = 1.2 and 1.8 m, y = 1.25 m; LED ids 1 and 2 as in ``scene_leds``). The pair's centre is
    (1.5, 1.25, 3.1) m; Paper B's grid test puts the rig :data:`PAPER_B_LIGHTS_ABOVE_RIG_M` below
    the lights, at z = :data:`PAPER_B_RIG_HEIGHT_M`.
    """
    sim, _ = scene_leds(paper_b_corridor())
    return sim[:2]


# ------------------------------------------------------------------------------------------------
# Result
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StereoLedTruth:
    """Ground truth of one lamp seen by both cameras.

    Attributes
    ----------
    led_id : int
    index : int
        Position of the lamp in the ``leds`` sequence given to :func:`simulate_stereo_pair`.
    beacon_scheme : str
    beacon_value : int
    position_world_m : ndarray of shape (3,)
        Lamp centre in the venue (m).
    l_rig_m : ndarray of shape (3,)
        Vector from the baseline midpoint to the lamp centre in the rig frame (m), Paper B's l, at the pose.
    centre_left_px, centre_right_px : ndarray of shape (2,)
        (u, v) of the lamp centre in each image, ``rig.project(midpoint_rig_m + l_rig_m)`` (distorted), at
        the pose. For a static rig rendered with :func:`stereo_cameras` they equal ``left.centre_px`` and
        ``right.centre_px``; with motion and a skew the right camera saw it elsewhere (``right``).
    left, right : LedTruth
        Each frame's own truth of the lamp (bbox, apparent diameter, depth, rendered centre under motion,
        phase on the real waveform).
    """

    led_id: int
    index: int
    beacon_scheme: str
    beacon_value: int
    position_world_m: FloatArray
    l_rig_m: FloatArray
    centre_left_px: FloatArray
    centre_right_px: FloatArray
    left: LedTruth
    right: LedTruth

    @property
    def disparity_px(self) -> float:
        """Horizontal disparity ``u_left − u_right`` of the true centres (px); f·B/Z for a parallel rig."""
        return float(self.centre_left_px[0] - self.centre_right_px[0])

    @property
    def depth_left_m(self) -> float:
        """Depth Z of the lamp centre along the left (rig) optical axis at the pose (m)."""
        return float(self.l_rig_m[2])


@dataclass(frozen=True, eq=False)
class StereoPair:
    """A simulated stereo pair and its ground truth.

    Attributes
    ----------
    left, right : SimulatedFrame
        Each camera's frame. ``right.frame_start_s = left.frame_start_s + time_skew_s`` on the common clock,
        and ``right.leds[i].phase_s = left.leds[i].phase_s + time_skew_s`` (same lamps, same waveforms).
    pose : StereoPose
        True rig pose at the middle of the left frame's readout.
    truth : tuple of StereoLedTruth
        Lamps visible in both frames (``LedTruth.visible`` in each), in the order they were given.
    rig : StereoRigModel
        The rig that was simulated.
    time_skew_s : float
        Right frame's row-0 exposure start minus the left's (s).
    """

    left: SimulatedFrame
    right: SimulatedFrame
    pose: StereoPose
    truth: tuple[StereoLedTruth, ...]
    rig: StereoRigModel
    time_skew_s: float = 0.0

    def truth_for(self, led_id: int) -> StereoLedTruth:
        """Stereo truth of the lamp with ``led_id``; ValueError if it is not seen by both cameras."""
        for t in self.truth:
            if t.led_id == led_id:
                return t
        raise ValueError(f"led_id {led_id} is not visible in both frames")

    @property
    def led_ids(self) -> tuple[int, ...]:
        """Ids of the lamps seen by both cameras."""
        return tuple(t.led_id for t in self.truth)


# ------------------------------------------------------------------------------------------------
# Simulator
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _TimeShiftedWaveform(BeaconWaveform):
    """The same slots read ``offset_s`` later in the controller's time: ``s'(t) = s(t + offset_s)``."""

    offset_s: float = 0.0

    def level_at(self, t_s: ArrayLike) -> NDArray[np.int8]:
        return super().level_at(np.asarray(t_s, dtype=float) + self.offset_s)

    def mean_level(self, t_start_s: ArrayLike, t_end_s: ArrayLike) -> FloatArray:
        # the mean over [t0, t1] of s' is the mean of s over [t0 + offset, t1 + offset]
        return super().mean_level(
            np.asarray(t_start_s, dtype=float) + self.offset_s,
            np.asarray(t_end_s, dtype=float) + self.offset_s,
        )


def _predicted_phases_s(rng: np.random.Generator, leds: tuple[SimLed, ...]) -> list[float]:
    """The lamp phases :func:`simulate_frame` will draw from ``rng`` (its documented first draws).

    ``frame_start = U(0, 1)``, then ``phase_i = frame_start + U(0, period_i)`` per lamp, replayed on a
    copy of the generator so that ``rng`` itself is not advanced.
    """
    probe = copy.deepcopy(rng)
    frame_start_s = float(probe.uniform(0.0, 1.0))
    return [frame_start_s + float(probe.uniform(0.0, led.waveform.period_s)) for led in leds]


def _rotate_body(R: FloatArray, w_body_rad_s: FloatArray, dt_s: float) -> FloatArray:
    """``R · exp([ω]× dt)``: constant body-frame rate, as the frame simulator moves a camera."""
    if dt_s == 0 or not np.any(w_body_rad_s):
        return R
    dR, _ = cv2.Rodrigues((w_body_rad_s * dt_s).reshape(3, 1))
    return R @ dR


def _check_camera(camera: object, intrinsics: CameraIntrinsics, name: str) -> CameraModel:
    if not isinstance(camera, CameraModel):
        raise ValueError(f"{name} must be a CameraModel")
    if (camera.width_px, camera.height_px) != (intrinsics.width_px, intrinsics.height_px):
        raise ValueError(
            f"{name} is {camera.width_px}×{camera.height_px} px but the rig's camera is "
            f"{intrinsics.width_px}×{intrinsics.height_px} px"
        )
    return camera


def simulate_stereo_pair(
    rig: StereoRigModel,
    leds: list[SimLed] | tuple[SimLed, ...],
    pose: StereoPose,
    *,
    options: SimOptions | None = None,
    rng: np.random.Generator,
    time_skew_s: float = 0.0,
    left_camera: CameraModel | None = None,
    right_camera: CameraModel | None = None,
) -> StereoPair:
    """Render the left and right rolling-shutter frames of a stereo rig (module docstring for the model).

    Parameters
    ----------
    rig : StereoRigModel
        Calibrated geometry: intrinsics, ``R_right_left``, ``t_right_left_m``, ``R_imu_rig``.
    leds : sequence of SimLed
        The lamps, seen by both cameras with the same waveforms and controller phases.
    pose : StereoPose
        True rig pose (baseline midpoint, IMU attitude) at the middle of the left frame's readout.
    options : SimOptions, optional
        Image formation for both frames; default ``SimOptions()``. Its motion fields describe the rig
        (midpoint velocity in the venue, m/s; angular rate in the rig frame, rad/s), module docstring step 3.
    rng : numpy.random.Generator
        Consumed by the left frame, then by the right frame (each as :func:`simulate_frame` documents).
    time_skew_s : float
        Right frame's row-0 exposure start minus the left's on the common clock (s); 0 for a
        hardware-synchronised pair. Shifts the right frame's stripes; moves the right camera only if the
        rig moves.
    left_camera, right_camera : CameraModel, optional
        Cameras to render with (e.g. another exposure or a lens unlike the calibration); default
        :func:`stereo_cameras` ``(rig)``. Must have the rig's image sizes.

    Returns
    -------
    StereoPair

    Raises
    ------
    ValueError
        For a malformed argument (non-Generator rng, non-StereoPose pose, camera size unlike the rig's,
        non-finite skew), or as :func:`simulate_frame` raises.
    RuntimeError
        If :func:`simulate_frame` no longer draws its frame start and lamp phases first (the right frame's
        phases would not match the left's).
    """
    if not isinstance(rig, StereoRigModel):
        raise ValueError("rig must be a StereoRigModel")
    if not isinstance(pose, StereoPose):
        raise ValueError("pose must be a StereoPose")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    skew_s = float(time_skew_s)
    if not math.isfinite(skew_s):
        raise ValueError(f"time_skew_s must be finite, got {time_skew_s!r}")
    opts = SimOptions() if options is None else options
    if not isinstance(opts, SimOptions):
        raise ValueError("options must be a SimOptions")
    leds = tuple(leds)
    for i, led in enumerate(leds):
        if not isinstance(led, SimLed):
            raise ValueError(f"leds[{i}] must be a SimLed")
    default_left, default_right = stereo_cameras(rig)
    cam_left = _check_camera(default_left if left_camera is None else left_camera, rig.left, "left_camera")
    cam_right = _check_camera(
        default_right if right_camera is None else right_camera, rig.right, "right_camera"
    )

    # step 1: each camera's pose from the rig pose (R_world_left = R_world_rig, R_world_right = R_world_rig R_rlᵀ)
    R_world_rig = pose.R_world_rig(rig)
    mid_rig = rig.midpoint_rig_m
    offset_left_rig = np.zeros(3) - mid_rig  # camera centre relative to the midpoint, rig frame
    offset_right_rig = rig.right_centre_rig_m - mid_rig
    v_mid = np.asarray(opts.camera_velocity_world_m_s, dtype=float)
    w_rig = np.asarray(opts.camera_angular_velocity_cam_rad_s, dtype=float)
    moving = bool(np.any(v_mid != 0) or np.any(w_rig != 0))

    # step 3: the right frame's reference instant (middle of its readout) relative to the left's
    dt_right_s = (
        skew_s + 0.5 * (cam_right.height_px - 1) * cam_right.row_time_s
        - 0.5 * (cam_left.height_px - 1) * cam_left.row_time_s
    )  # fmt: skip
    R_rig_at_right = _rotate_body(R_world_rig, w_rig, dt_right_s) if moving else R_world_rig
    mid_at_right = pose.position_m + v_mid * dt_right_s if moving else pose.position_m
    R_left, t_left = R_world_rig, pose.position_m + R_world_rig @ offset_left_rig
    R_right = R_rig_at_right @ rig.R_right_left.T
    t_right = mid_at_right + R_rig_at_right @ offset_right_rig

    opts_left, opts_right = opts, opts
    if moving:
        # rigid body: a camera centre moves at v + ω_world × (c − c_mid); its frame turns at ω in its own axes
        def _camera_options(R_rig: FloatArray, offset_rig: FloatArray, w_cam: FloatArray) -> SimOptions:
            v_cam = v_mid + R_rig @ np.cross(w_rig, offset_rig)
            return dataclasses.replace(
                opts,
                camera_velocity_world_m_s=(float(v_cam[0]), float(v_cam[1]), float(v_cam[2])),
                camera_angular_velocity_cam_rad_s=(float(w_cam[0]), float(w_cam[1]), float(w_cam[2])),
            )

        opts_left = _camera_options(R_world_rig, offset_left_rig, w_rig)
        opts_right = _camera_options(R_rig_at_right, offset_right_rig, rig.R_right_left @ w_rig)

    # the left frame: the simulator as it is (its drawn phases are the lamps' controller phases)
    left = simulate_frame(cam_left, leds, R_left, t_left, options=opts_left, rng=rng)

    # step 2: the right frame on the same clock — lamp i must be at waveform time phase_left_i + skew at the
    # right frame's start; simulate_frame will draw phase_drawn_i, so read each waveform offset_s later
    drawn = _predicted_phases_s(rng, leds)
    target = [truth.phase_s + skew_s for truth in left.leds]
    shifted = tuple(
        dataclasses.replace(
            led,
            waveform=_TimeShiftedWaveform(led.waveform.slots, led.waveform.slot_time_s, offset_s=goal - got),
        )
        for led, goal, got in zip(leds, target, drawn, strict=True)
    )
    raw_right = simulate_frame(cam_right, shifted, R_right, t_right, options=opts_right, rng=rng)
    if any(truth.phase_s != got for truth, got in zip(raw_right.leds, drawn, strict=True)):
        raise RuntimeError("simulate_frame's first draws are no longer the frame start and the lamp phases")
    # report the right frame on the common clock and the lamps' real waveforms
    right = dataclasses.replace(
        raw_right,
        frame_start_s=left.frame_start_s + skew_s,
        leds=tuple(
            dataclasses.replace(truth, phase_s=goal)
            for truth, goal in zip(raw_right.leds, target, strict=True)
        ),
    )

    # step 4: truth for lamps visible in both frames, geometry from the rig model at the pose
    truths: list[StereoLedTruth] = []
    for index, (led, lt, rt) in enumerate(zip(leds, left.leds, right.leds, strict=True)):
        if not (lt.visible and rt.visible):
            continue
        l_rig = pose.to_rig(rig, led.position_world_m).reshape(3)
        px_left, px_right = rig.project((mid_rig + l_rig)[None])
        truths.append(
            StereoLedTruth(
                led_id=led.led_id,
                index=index,
                beacon_scheme=led.beacon_scheme,
                beacon_value=led.beacon_value,
                position_world_m=led.position_world_m.copy(),
                l_rig_m=l_rig,
                centre_left_px=px_left.reshape(2),
                centre_right_px=px_right.reshape(2),
                left=lt,
                right=rt,
            )
        )
    return StereoPair(left=left, right=right, pose=pose, truth=tuple(truths), rig=rig, time_skew_s=skew_s)
