"""Rolling-shutter frame simulator: grey frames of beacon LEDs with exact ground truth.

Model (docs/physics.md §1), per LED:

1. **Geometry** — the lamp is a flat disc of its real diameter facing ``facing_world`` (default straight
   down). 256 rim points are projected with :func:`app.algorithms.geometry.project_points` (pinhole +
   OpenCV lens distortion, any 6-DoF pose) and the polygon is filled with 4× super-sampling, giving
   the fraction of each pixel the lamp covers (an ellipse under a tilted camera).
2. **Camera motion** (optional) — the given pose is the pose at the middle of the frame's readout. With
   a camera velocity / angular rate the lamp's image moves at (du/dt, dv/dt) px/s; row v is read
   (v − v_mid)·row_time_s later, so the lamp is sheared/stretched (rolling-shutter skew), and during the
   exposure it moves |(du, dv)|·exposure_s px (motion blur). An extra blur of a given length along a
   given image direction can be added to emulate hand shake.
3. **Optical blur** — a Gaussian PSF (σ px) on the coverage, *before* the temporal model
   (docs/physics.md §1.5): light from the lamp spreads over neighbouring pixels, but each pixel row
   still integrates during its own window.
4. **Rolling shutter** — row v integrates the LED waveform over ``[t0 + v·t_row, t0 + v·t_row + T_exp]``
   (§1.1), computed exactly with :meth:`BeaconWaveform.mean_level`; t0 = frame start + the LED's own
   random phase (controllers are not synchronised). This makes the horizontal stripes.
5. **Sensor** — expected signal ``ambient + peak · coverage · level`` (DN) → electrons
   (÷ gain) → Poisson shot noise → clip at full well, a fraction of the excess charge spills along the
   column (blooming, §1.5) → Gaussian read noise → × gain → clip → 8-bit rounding (§1.6) →
   optional JPEG (``cv2.imencode``/``imdecode``).

Speed: only each LED's bounding box (plus a margin for blur, motion and bloom) is rendered through
the sensor chain; the rest of the frame sees only the ambient level, so its codes are drawn from that
chain's exact output distribution by a 16-bit inverse-CDF table (probabilities exact to 2⁻¹⁶).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from app.algorithms.beacons.waveform import BeaconWaveform
from app.algorithms.geometry import camera_matrix, project_points

FloatArray = NDArray[np.float64]

#: number of rim points of the projected lamp polygon
RIM_POINTS = 256
#: super-sampling factor of the coverage raster (per axis); lowered to 2 for lamps > 300 px across
SUPERSAMPLE = 4
#: sub-pixel bits of cv2.fillPoly
_FILL_SHIFT = 4
#: time step (s) of the finite difference that gives a lamp's image velocity
_VELOCITY_DT_S = 1e-3


# ------------------------------------------------------------------------------------------------
# Camera
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A rolling-shutter camera.

    Attributes
    ----------
    width_px, height_px : int
        Image size; rows (v) are read out one after another from v = 0.
    K : ndarray of shape (3, 3)
        Pinhole intrinsics (px).
    distortion : ndarray of shape (0,), (4,), (5,), (8,), (12,) or (14,)
        OpenCV distortion coefficients.
    row_time_s : float
        Delay between the exposure starts of consecutive rows (s), docs/physics.md §1.2.
    exposure_s : float
        Exposure time of each row (s), §1.3.
    name : str
        Free label.
    """

    width_px: int
    height_px: int
    K: FloatArray
    distortion: FloatArray = field(default_factory=lambda: np.zeros(5))
    row_time_s: float = 25e-6
    exposure_s: float = 100e-6
    name: str = "camera"

    def __post_init__(self) -> None:
        for attr in ("width_px", "height_px"):
            value = getattr(self, attr)
            if isinstance(value, bool) or int(value) != value or int(value) < 1:
                raise ValueError(f"{attr} must be a positive integer, got {value!r}")
            object.__setattr__(self, attr, int(value))
        K = np.asarray(self.K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError("K must be a finite 3x3 intrinsic matrix with positive focal lengths")
        dist = np.asarray(self.distortion, dtype=float).reshape(-1)
        if dist.shape[0] not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise ValueError("distortion must hold 0, 4, 5, 8, 12 or 14 finite OpenCV coefficients")
        for attr in ("row_time_s", "exposure_s"):
            value = float(getattr(self, attr))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{attr} must be positive and finite, got {getattr(self, attr)!r}")
            object.__setattr__(self, attr, value)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "distortion", dist)

    @property
    def focal_px(self) -> float:
        """Mean focal length (fx + fy)/2 (px)."""
        return 0.5 * float(self.K[0, 0] + self.K[1, 1])

    @property
    def readout_s(self) -> float:
        """Time from the first to the last row's exposure start (s)."""
        return (self.height_px - 1) * self.row_time_s


def _focal_from_hfov(width_px: int, hfov_deg: float) -> float:
    # docs/physics.md §3.1: f_x = (W/2) / tan(HFOV/2)
    return (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def paper_a_front_camera() -> CameraModel:
    """Paper A's receiver: Google Pixel front camera, full-resolution still, exposure 100 µs.

    * **Size**: Paper A Table 1 gives "2448×3264" (the phone's portrait report). A rolling shutter
      reads the *sensor's* rows, and the 8 MP sensor is landscape, 3264 px per row; we therefore model
      the frame in sensor orientation, ``width_px = 3264, height_px = 2448`` (rows = short side), the
      way Android delivers the raw camera buffer. Rotate for display, not for the physics.
    * **Focal length**: ≈ 77° horizontal FOV across the 3264 px side (typical of phone front cameras;
      not stated by the paper, [U]) → f = 1632 / tan(38.5°) ≈ 2052 px.
    * **Row time**: 15 µs [U] — 2448 rows in ≈ 37 ms, i.e. full-resolution readout at ~27 fps; within the
      10–21 µs of the still-capture modes in docs/physics.md §1.2 (Lumia 21 µs, iPhone 5 18 µs).
      An 80 µs slot spans 5.3 rows.
    * **Exposure**: 100 µs (Paper A Table 1). No distortion (a calibrated, undistorted model).
    """
    width, height = 3264, 2448
    f = _focal_from_hfov(width, 77.0)
    K = camera_matrix(f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    return CameraModel(
        width,
        height,
        K,
        np.zeros(5),
        row_time_s=15e-6,
        exposure_s=100e-6,
        name="Paper A Pixel front camera (sensor orientation)",
    )


def hd_camera() -> CameraModel:
    """A 1080p30 phone video camera: 1920×1080, 65° HFOV → f ≈ 1508 px, row time 25 µs, exposure 100 µs.

    Focal length and row time are docs/physics.md §7's defaults (§1.2: 24–30 µs measured for
    1080p30 phones); exposure 100 µs as in Paper A. No distortion.
    """
    width, height = 1920, 1080
    f = _focal_from_hfov(width, 65.0)
    K = camera_matrix(f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    return CameraModel(
        width, height, K, np.zeros(5), row_time_s=25e-6, exposure_s=100e-6, name="1080p30 phone camera"
    )


# ------------------------------------------------------------------------------------------------
# Scene and options
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SimLed:
    """A beacon lamp in the venue.

    Attributes
    ----------
    led_id : int
    position_world_m : ndarray of shape (3,)
        Centre of the lamp disc (m).
    diameter_m : float
        Lampshade diameter (m).
    waveform : BeaconWaveform
        What its controller plays.
    beacon_scheme : str
        Ground truth: "manchester", "manchester_ext" or "tone".
    beacon_value : int
        Ground truth: id, or frequency in Hz for a tone.
    facing_world : ndarray of shape (3,)
        Unit normal of the emitting face (default straight down); it is visible only from that side.
    brightness : float
        Multiplier of ``SimOptions.led_peak_dn`` for this lamp.
    """

    led_id: int
    position_world_m: FloatArray
    diameter_m: float
    waveform: BeaconWaveform
    beacon_scheme: str = "manchester"
    beacon_value: int = 0
    facing_world: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    brightness: float = 1.0

    def __post_init__(self) -> None:
        p = np.asarray(self.position_world_m, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError("position_world_m must be three finite numbers")
        if not (math.isfinite(float(self.diameter_m)) and float(self.diameter_m) > 0):
            raise ValueError(f"diameter_m must be positive, got {self.diameter_m!r}")
        n = np.asarray(self.facing_world, dtype=float).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ValueError("facing_world must be a non-zero 3-vector")
        if not isinstance(self.waveform, BeaconWaveform):
            raise ValueError("waveform must be a BeaconWaveform")
        if not (math.isfinite(float(self.brightness)) and float(self.brightness) >= 0):
            raise ValueError(f"brightness must be ≥ 0, got {self.brightness!r}")
        object.__setattr__(self, "position_world_m", p)
        object.__setattr__(self, "facing_world", n / np.linalg.norm(n))
        object.__setattr__(self, "diameter_m", float(self.diameter_m))


@dataclass(frozen=True)
class SimOptions:
    """Image-formation settings; defaults follow docs/physics.md §7 unless noted.

    Attributes
    ----------
    optical_blur_sigma_px : float
        Gaussian PSF σ (px); §1.5/§7: 1.0 (0.5–2 in focus). 0 disables.
    camera_velocity_world_m_s : tuple of 3 floats
        Camera centre velocity in the venue frame (m/s) at the reference pose; gives rolling-shutter
        skew over the readout and blur over the exposure. Default at rest.
    camera_angular_velocity_cam_rad_s : tuple of 3 floats
        Camera angular rate in the camera frame (rad/s). Default at rest.
    motion_blur_px : float
        Extra linear blur length (px), e.g. hand shake during a longer effective integration. 0 disables.
    motion_blur_angle_deg : float
        Direction of that blur in the image, from +u towards +v (deg).
    bloom_spill_fraction : float
        Fraction of the charge above full well that spills into neighbouring pixels of the same column
        (§1.5/§7: 0.05, range 0–0.2 [U]); the rest is drained.
    bloom_length_px : float
        e-folding length (px) of the spill along the column [U].
    ambient_dn : float
        Mean background level (DN, expected, before noise): the lit ceiling around the lamp [U].
    led_peak_dn : float
        Expected level of a fully covered pixel while the LED is on all exposure long (DN). Above 255
        the on-stripes saturate, as in real OCC frames at ISO 64 [U].
    noise : bool
        Poisson–Gaussian sensor noise on/off.
    full_well_e : float
        Full-well capacity (e⁻); §1.6: 4 000–10 000 for 1.0–1.4 µm pixels [U].
    gain_dn_per_e : float or None
        Conversion gain (DN/e⁻); None → 255 / full_well_e, so the full well maps to 255 DN.
    read_noise_e : float
        Read noise σ (e⁻ rms); §1.6: 1.5–3 [U].
    jpeg_quality : int or None
        If set (1–100), the 8-bit frame is JPEG encoded and decoded at this quality.
    """

    optical_blur_sigma_px: float = 1.0
    camera_velocity_world_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_angular_velocity_cam_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    motion_blur_px: float = 0.0
    motion_blur_angle_deg: float = 0.0
    bloom_spill_fraction: float = 0.05
    bloom_length_px: float = 2.0
    ambient_dn: float = 20.0
    led_peak_dn: float = 300.0
    noise: bool = True
    full_well_e: float = 6000.0
    gain_dn_per_e: float | None = None
    read_noise_e: float = 2.5
    jpeg_quality: int | None = None

    def __post_init__(self) -> None:
        nonneg = (
            "optical_blur_sigma_px",
            "motion_blur_px",
            "bloom_spill_fraction",
            "bloom_length_px",
            "ambient_dn",
            "led_peak_dn",
            "read_noise_e",
        )
        for attr in nonneg:
            value = float(getattr(self, attr))
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{attr} must be a finite number ≥ 0, got {getattr(self, attr)!r}")
        if float(self.bloom_spill_fraction) > 1:
            raise ValueError(f"bloom_spill_fraction must be ≤ 1, got {self.bloom_spill_fraction!r}")
        if not (math.isfinite(float(self.full_well_e)) and float(self.full_well_e) > 0):
            raise ValueError(f"full_well_e must be positive, got {self.full_well_e!r}")
        if self.gain_dn_per_e is not None and not (
            math.isfinite(float(self.gain_dn_per_e)) and float(self.gain_dn_per_e) > 0
        ):
            raise ValueError(f"gain_dn_per_e must be positive, got {self.gain_dn_per_e!r}")
        for attr in ("camera_velocity_world_m_s", "camera_angular_velocity_cam_rad_s"):
            vec = np.asarray(getattr(self, attr), dtype=float).reshape(-1)
            if vec.shape != (3,) or not np.all(np.isfinite(vec)):
                raise ValueError(f"{attr} must be three finite numbers")
        if not math.isfinite(float(self.motion_blur_angle_deg)):
            raise ValueError("motion_blur_angle_deg must be finite")
        if self.jpeg_quality is not None and not (
            not isinstance(self.jpeg_quality, bool)
            and int(self.jpeg_quality) == self.jpeg_quality
            and 1 <= int(self.jpeg_quality) <= 100
        ):
            raise ValueError(
                f"jpeg_quality must be an integer within 1–100 or None, got {self.jpeg_quality!r}"
            )

    @property
    def gain(self) -> float:
        """Effective conversion gain (DN/e⁻)."""
        if self.gain_dn_per_e is not None:
            return float(self.gain_dn_per_e)
        return 255.0 / float(self.full_well_e)

    @classmethod
    def ideal(cls, **overrides: object) -> SimOptions:
        """No blur, bloom, noise or JPEG; LED peak 200 DN (unsaturated) on a 10 DN background."""
        base: dict[str, object] = {
            "optical_blur_sigma_px": 0.0,
            "bloom_spill_fraction": 0.0,
            "noise": False,
            "ambient_dn": 10.0,
            "led_peak_dn": 200.0,
            "jpeg_quality": None,
        }
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------
# Result
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LedTruth:
    """Ground truth of one lamp in a simulated frame.

    Attributes
    ----------
    led_id, beacon_scheme, beacon_value
        As in :class:`SimLed`.
    centre_px : ndarray of shape (2,)
        (u, v) projection of the lamp centre at the reference pose (``project_points``, distorted).
    rendered_centre_px : ndarray of shape (2,)
        Where the centre appears once rolling-shutter skew is applied (= ``centre_px`` at rest).
    depth_m : float
        Depth of the lamp centre along the optical axis (≤ 0: behind the camera).
    diameter_px : float
        Apparent diameter: that of the circle with the projected rim polygon's area (≈ f·D/Z when
        viewed head-on); NaN if not visible.
    visible : bool
        In front of the camera, seen from its emitting side, and at least partly inside the image.
    fully_inside : bool
        The whole projected rim lies inside the image.
    bbox : tuple (u0, v0, width, height) or None
        Pixel box of the projected rim (shifted with ``rendered_centre_px`` when moving), clipped to
        the image (None if not visible). Blur spreads light a few pixels beyond it.
    phase_s : float
        This lamp's waveform time at the frame start: row v integrates the waveform over
        ``[phase_s + v·row_time_s, phase_s + v·row_time_s + exposure_s]``.
    """

    led_id: int
    beacon_scheme: str
    beacon_value: int
    centre_px: FloatArray
    rendered_centre_px: FloatArray
    depth_m: float
    diameter_px: float
    visible: bool
    fully_inside: bool
    bbox: tuple[int, int, int, int] | None
    phase_s: float


@dataclass(frozen=True, eq=False)
class SimulatedFrame:
    """A simulated grey frame and its ground truth.

    Attributes
    ----------
    image : ndarray of shape (H, W), uint8
    leds : tuple of LedTruth, in the order the lamps were given
    R_world_cam : ndarray of shape (3, 3)
        Camera-to-venue rotation at the reference time (middle of the readout).
    t_world_cam : ndarray of shape (3,)
        Camera centre in the venue (m) at the reference time.
    frame_start_s : float
        Random start time of row 0's exposure on the common clock (s).
    camera : CameraModel
    options : SimOptions
    """

    image: NDArray[np.uint8]
    leds: tuple[LedTruth, ...]
    R_world_cam: FloatArray
    t_world_cam: FloatArray
    frame_start_s: float
    camera: CameraModel
    options: SimOptions

    def truth(self, led_id: int) -> LedTruth:
        """Ground truth of the lamp with ``led_id``; ValueError if it is not in the frame."""
        for t in self.leds:
            if t.led_id == led_id:
                return t
        raise ValueError(f"led_id {led_id} is not in this frame")

    @property
    def visible_leds(self) -> tuple[LedTruth, ...]:
        return tuple(t for t in self.leds if t.visible)


# ------------------------------------------------------------------------------------------------
# Rendering helpers
# ------------------------------------------------------------------------------------------------


def _disc_rim_world(led: SimLed, n_points: int = RIM_POINTS) -> FloatArray:
    """Rim points of the lamp disc in the venue frame, shape (n_points, 3)."""
    n = led.facing_world
    # an orthonormal basis (e1, e2) of the disc plane ⟂ n
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a = np.linspace(0.0, 2.0 * math.pi, n_points, endpoint=False)
    r = 0.5 * led.diameter_m
    return led.position_world_m + r * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)


def _pose_at(
    R: FloatArray, t: FloatArray, v_world: FloatArray, w_cam: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray]:
    """Pose after dt_s of constant velocity: R·exp([ω]× dt), t + v·dt."""
    dR, _ = cv2.Rodrigues((w_cam * dt_s).reshape(3, 1))
    return R @ dR, t + v_world * dt_s


def _image_velocity_px_s(
    point_world: FloatArray,
    camera: CameraModel,
    R: FloatArray,
    t: FloatArray,
    v_world: FloatArray,
    w_cam: FloatArray,
) -> FloatArray:
    """(du/dt, dv/dt) of a venue point's image (px/s), central finite difference."""
    dt = _VELOCITY_DT_S
    Rp, tp = _pose_at(R, t, v_world, w_cam, dt)
    Rm, tm = _pose_at(R, t, v_world, w_cam, -dt)
    up, _ = project_points(point_world[None], Rp, tp, camera.K, camera.distortion)
    um, _ = project_points(point_world[None], Rm, tm, camera.K, camera.distortion)
    return ((up - um) / (2.0 * dt)).reshape(2)


def _line_kernel(length_px: float, angle_rad: float) -> FloatArray | None:
    """Normalised linear motion-blur kernel of the given length and image direction, or None if < 0.5 px."""
    if length_px < 0.5:
        return None
    half = math.ceil(length_px / 2.0) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), dtype=np.float64)
    n_samples = max(2, math.ceil(length_px * 4) + 1)
    s = np.linspace(-length_px / 2.0, length_px / 2.0, n_samples)
    x = half + s * math.cos(angle_rad)
    y = half + s * math.sin(angle_rad)
    # bilinear splat of evenly spaced samples along the segment
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    corners = ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy))
    for dx, dy, w in corners:
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return kernel / kernel.sum()


def _bloom_kernel(length_px: float) -> FloatArray:
    """Column kernel (k, 1) spreading spilled charge to rows ±1…±L, weights ∝ exp(−|d|/length), sum 1."""
    reach = max(1, math.ceil(3.0 * length_px))
    d = np.arange(-reach, reach + 1, dtype=float)
    w = np.exp(-np.abs(d) / max(length_px, 1e-6))
    w[reach] = 0.0  # the saturated pixel itself keeps none of the spill
    return (w / w.sum()).reshape(-1, 1)


def _coverage(poly_px: FloatArray, u0: int, v0: int, width: int, height: int) -> NDArray[np.float32]:
    """Fraction of each pixel of the box covered by the polygon, shape (height, width), float32.

    Pixel (u, v) covers [u − ½, u + ½] × [v − ½, v + ½] (OpenCV pixel centres at integers).
    """
    # large lamps need less super-sampling for the same relative edge accuracy; keep the raster ≲ 1200²
    s = int(min(SUPERSAMPLE, max(2, 1200 // max(width, height))))
    # super-sampled raster: sub-pixel j of pixel u has centre u − ½ + (j + ½)/s
    pts = (poly_px - np.array([u0, v0]) + 0.5) * s - 0.5
    pts_fixed = np.round(pts * (1 << _FILL_SHIFT)).astype(np.int32).reshape(-1, 1, 2)
    raster = np.zeros((height * s, width * s), dtype=np.uint8)
    cv2.fillPoly(raster, [pts_fixed], 255, lineType=cv2.LINE_8, shift=_FILL_SHIFT)
    # box-average s×s sub-pixels → coverage fraction (INTER_AREA with an integer factor is that mean)
    cov = cv2.resize(raster.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    return cov * np.float32(1.0 / 255.0)


def _polygon_area(poly: FloatArray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    # shoelace formula
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


# ------------------------------------------------------------------------------------------------
# Simulator
# ------------------------------------------------------------------------------------------------


def simulate_frame(
    camera: CameraModel,
    leds: list[SimLed] | tuple[SimLed, ...],
    R_world_cam: ArrayLike,
    t_world_cam: ArrayLike,
    *,
    options: SimOptions | None = None,
    rng: np.random.Generator,
) -> SimulatedFrame:
    """Render one rolling-shutter grey frame of beacon lamps (module docstring for the model).

    Parameters
    ----------
    camera : CameraModel
    leds : sequence of SimLed
    R_world_cam : array of shape (3, 3)
        Camera-to-venue rotation at the middle of the readout (geometry module conventions).
    t_world_cam : array of shape (3,)
        Camera centre in the venue (m) at the same time.
    options : SimOptions, optional
        Defaults to ``SimOptions()``.
    rng : numpy.random.Generator
        Source of the frame start time, the lamp phases and the sensor noise.

    Returns
    -------
    SimulatedFrame

    Raises
    ------
    ValueError
        If the pose is malformed, ``rng`` is not a Generator or a lamp is not a SimLed.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    if not isinstance(camera, CameraModel):
        raise ValueError("camera must be a CameraModel")
    opts = SimOptions() if options is None else options
    if not isinstance(opts, SimOptions):
        raise ValueError("options must be a SimOptions")
    R = np.asarray(R_world_cam, dtype=float)
    if (
        R.shape != (3, 3)
        or not np.all(np.isfinite(R))
        or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0
    ):
        raise ValueError("R_world_cam must be a 3x3 rotation matrix")
    t = np.asarray(t_world_cam, dtype=float).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError("t_world_cam must be three finite numbers")
    leds = tuple(leds)
    for i, led in enumerate(leds):
        if not isinstance(led, SimLed):
            raise ValueError(f"leds[{i}] must be a SimLed")

    W, H = camera.width_px, camera.height_px
    gain = opts.gain
    v_world = np.asarray(opts.camera_velocity_world_m_s, dtype=float)
    w_cam = np.asarray(opts.camera_angular_velocity_cam_rad_s, dtype=float)
    moving = bool(np.any(v_world != 0) or np.any(w_cam != 0))
    v_mid = 0.5 * (H - 1)  # the reference pose is the pose when row v_mid is read

    # random timing: a frame start on the common clock, and each controller's own phase (§1.1: t0)
    frame_start_s = float(rng.uniform(0.0, 1.0))
    phases = [frame_start_s + float(rng.uniform(0.0, led.waveform.period_s)) for led in leds]

    # each rendered lamp: its box (u0, v0, u1, v1) (exclusive ends) and expected DN above ambient there
    contributions: list[tuple[tuple[int, int, int, int], NDArray[np.float32]]] = []
    truths: list[LedTruth] = []

    extra_kernel = _line_kernel(opts.motion_blur_px, math.radians(opts.motion_blur_angle_deg))
    bloom_reach = math.ceil(3.0 * opts.bloom_length_px) if opts.bloom_spill_fraction > 0 else 0

    for led, phase_s in zip(leds, phases):
        centre_px, depth = project_points(led.position_world_m[None], R, t, camera.K, camera.distortion)
        centre = centre_px.reshape(2)
        depth_m = float(depth[0])
        rim_world = _disc_rim_world(led)
        rim_px, rim_depth = project_points(rim_world, R, t, camera.K, camera.distortion)
        facing_camera = float(np.dot(t - led.position_world_m, led.facing_world)) > 0
        # every rim point must be in front of the camera, within a sane field (distortion polynomials
        # fold far off-axis points back into the image) — otherwise the lamp is not rendered
        in_front = depth_m > 0 and bool(np.all(rim_depth > 1e-6))
        sane = False
        if in_front:
            p_cam = (rim_world - t) @ R
            xy = p_cam[:, :2] / p_cam[:, 2:3]
            corner_r = math.hypot((W / 2.0) / camera.K[0, 0], (H / 2.0) / camera.K[1, 1])
            sane = bool(np.all(np.hypot(xy[:, 0], xy[:, 1]) < 1.5 * corner_r + 1e-9))
        rendered_centre = centre.copy()
        fully_inside = False
        visible = False
        bbox = None
        diameter_px = float("nan")
        if in_front and facing_camera and sane:
            # rolling-shutter skew: row v is read (v − v_mid)·t_row after the reference time
            vel = np.zeros(2)
            if moving:
                vel = _image_velocity_px_s(led.position_world_m, camera, R, t, v_world, w_cam)
                # the centre row satisfies v = v_c + dv/dt·(v − v_mid)·t_row
                denom = 1.0 - vel[1] * camera.row_time_s
                tau = (centre[1] - v_mid) * camera.row_time_s / denom if abs(denom) > 1e-9 else 0.0
                rendered_centre = centre + vel * tau
            u_min, v_min = rim_px.min(axis=0)
            u_max, v_max = rim_px.max(axis=0)
            fully_inside = bool(u_min >= -0.5 and v_min >= -0.5 and u_max <= W - 0.5 and v_max <= H - 0.5)
            diameter_px = 2.0 * math.sqrt(_polygon_area(rim_px) / math.pi)
            # render box: rim box + blur/motion/bloom margin
            exposure_motion_px = float(np.hypot(*vel)) * camera.exposure_s
            span_rows = v_max - v_min + 1.0
            speed_px_s = float(np.hypot(*vel))
            skew_px = speed_px_s * (abs(rendered_centre[1] - v_mid) + span_rows) * camera.row_time_s
            margin = (
                math.ceil(
                    4.0 * opts.optical_blur_sigma_px + exposure_motion_px + opts.motion_blur_px + skew_px
                )
                + 2
                + bloom_reach
            )
            bu0 = max(0, math.floor(min(u_min, rendered_centre[0] - (centre[0] - u_min))) - margin)
            bv0 = max(0, math.floor(min(v_min, rendered_centre[1] - (centre[1] - v_min))) - margin)
            bu1 = min(W, math.ceil(max(u_max, rendered_centre[0] + (u_max - centre[0]))) + margin + 1)
            bv1 = min(H, math.ceil(max(v_max, rendered_centre[1] + (v_max - centre[1]))) + margin + 1)
            inside = u_max >= -0.5 and v_max >= -0.5 and u_min <= W - 0.5 and v_min <= H - 0.5
            if inside and bu1 > bu0 and bv1 > bv0:
                # the coverage raster is built on a box unclipped by the skew margin so remap has data
                cov = _render_coverage(
                    rim_px, bu0, bv0, bu1, bv1, centre, vel, moving, camera, v_mid, opts, extra_kernel
                )
                if float(cov.max()) > 0:
                    visible = True
                    # truth box: the rim's extent moved with the (skewed) centre, clipped to the image
                    du, dv = rendered_centre - centre
                    vis_u0 = max(0, math.floor(u_min + du + 0.5))
                    vis_v0 = max(0, math.floor(v_min + dv + 0.5))
                    vis_u1 = min(W - 1, math.floor(u_max + du + 0.5))
                    vis_v1 = min(H - 1, math.floor(v_max + dv + 0.5))
                    bbox = (vis_u0, vis_v0, vis_u1 - vis_u0 + 1, vis_v1 - vis_v0 + 1)
                    # §1.1: row v integrates the waveform over [t0 + v·t_row, t0 + v·t_row + T_exp]
                    rows = np.arange(bv0, bv1, dtype=float)
                    t_row0 = phase_s + rows * camera.row_time_s
                    level = led.waveform.mean_level(t_row0, t_row0 + camera.exposure_s).astype(np.float32)
                    peak = np.float32(opts.led_peak_dn * led.brightness)
                    contributions.append(((bu0, bv0, bu1, bv1), cov * (level[:, None] * peak)))
        truths.append(
            LedTruth(
                led_id=led.led_id,
                beacon_scheme=led.beacon_scheme,
                beacon_value=led.beacon_value,
                centre_px=centre,
                rendered_centre_px=rendered_centre,
                depth_m=depth_m,
                diameter_px=diameter_px if visible else float("nan"),
                visible=visible,
                fully_inside=fully_inside and visible,
                bbox=bbox,
                phase_s=phase_s,
            )
        )

    image = _sensor(H, W, contributions, opts, gain, rng)
    if opts.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", image, [int(cv2.IMWRITE_JPEG_QUALITY), int(opts.jpeg_quality)])
        if not ok:  # pragma: no cover - OpenCV always encodes a uint8 grey image
            raise RuntimeError("JPEG encoding failed")
        decoded = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        # OpenCV decodes the JPEG it has just encoded; IMREAD_GRAYSCALE gives 8-bit grey
        assert decoded is not None
        image = cast("NDArray[np.uint8]", decoded)

    return SimulatedFrame(
        image=image,
        leds=tuple(truths),
        R_world_cam=R.copy(),
        t_world_cam=t.copy(),
        frame_start_s=frame_start_s,
        camera=camera,
        options=opts,
    )


def _render_coverage(
    rim_px: FloatArray,
    bu0: int,
    bv0: int,
    bu1: int,
    bv1: int,
    centre: FloatArray,
    vel: FloatArray,
    moving: bool,
    camera: CameraModel,
    v_mid: float,
    opts: SimOptions,
    extra_kernel: FloatArray | None,
) -> NDArray[np.float32]:
    """Lamp coverage in box [bu0, bu1) × [bv0, bv1) after skew, motion blur and optical blur."""
    width, height = bu1 - bu0, bv1 - bv0
    cov = _coverage(rim_px, bu0, bv0, width, height)
    if moving and np.any(vel != 0):
        # row v sees the scene (v − v_mid)·t_row after the reference: the lamp is displaced by vel·τ,
        # so output pixel (u, v) samples the static coverage at (u, v) − vel·τ(v)
        vv = np.arange(bv0, bv1, dtype=np.float32)
        tau = (vv - v_mid) * camera.row_time_s
        uu = np.arange(bu0, bu1, dtype=np.float32)
        map_x = (uu[None, :] - bu0 - np.float32(vel[0]) * tau[:, None]).astype(np.float32)
        row_src = (vv - bv0 - np.float32(vel[1]) * tau)[:, None]
        map_y = np.broadcast_to(row_src, (height, width)).astype(np.float32)
        # remap, filter2D (ddepth −1) and GaussianBlur keep the float32 depth of cov
        cov = cast(
            "NDArray[np.float32]",
            cv2.remap(
                cov,
                map_x,
                map_y,
                interpolation=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0.0,
            ),
        )
        # motion during the exposure: a line of length |vel|·T_exp along the motion (§1.5 blur)
        k = _line_kernel(float(np.hypot(*vel)) * camera.exposure_s, math.atan2(vel[1], vel[0]))
        if k is not None:
            cov = cast(
                "NDArray[np.float32]",
                cv2.filter2D(cov, -1, k.astype(np.float32), borderType=cv2.BORDER_CONSTANT),
            )
    if extra_kernel is not None:
        cov = cast(
            "NDArray[np.float32]",
            cv2.filter2D(cov, -1, extra_kernel.astype(np.float32), borderType=cv2.BORDER_CONSTANT),
        )
    if opts.optical_blur_sigma_px > 0:
        # §1.5: Gaussian PSF applied before the temporal (rolling-shutter) model
        sigma = opts.optical_blur_sigma_px
        cov = cast(
            "NDArray[np.float32]",
            cv2.GaussianBlur(cov, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_CONSTANT),
        )
    return cov


def _merge_boxes(boxes: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Replace overlapping boxes (u0, v0, u1, v1) by their bounding boxes until none overlap."""
    merged = list(boxes)
    changed = True
    while changed:
        changed = False
        out: list[tuple[int, int, int, int]] = []
        for b in merged:
            for i, o in enumerate(out):
                if b[0] < o[2] and o[0] < b[2] and b[1] < o[3] and o[1] < b[3]:
                    out[i] = (min(b[0], o[0]), min(b[1], o[1]), max(b[2], o[2]), max(b[3], o[3]))
                    changed = True
                    break
            else:
                out.append(b)
        merged = out
    return merged


def _background_cdf(opts: SimOptions, gain: float) -> FloatArray:
    return _background_cdf_cached(
        float(opts.ambient_dn),
        float(gain),
        float(opts.full_well_e),
        float(opts.read_noise_e),
        bool(opts.noise),
    )


@functools.lru_cache(maxsize=64)
def _background_cdf_cached(
    ambient_dn: float, gain: float, full_well_e: float, read_noise_e: float, noise: bool
) -> FloatArray:
    """CDF over the 256 output codes of a pixel that sees only the ambient level, shape (256,).

    Exact for the sensor chain of :func:`_sensor_region` without bloom (the ambient is below full
    well in any sensible setting; if not, the clip is honoured): n ~ Poisson(λ = ambient/gain) shot
    electrons, clipped at full well; e = n + σ_r·Z read noise, clipped at full well; code = rint(e·gain)
    clipped to 0–255 (§1.6). ``P(code ≤ k) = Σ_n p(n) Φ(((k + ½)/gain − n)/σ_r)``.
    """
    lam = ambient_dn / gain
    full_well = full_well_e
    k = np.arange(256, dtype=float)
    if not noise:
        code = min(255.0, max(0.0, float(np.rint(min(lam, full_well) * gain))))
        step = (k >= code).astype(float)
        step.setflags(write=False)
        return step
    spread = 12.0 * math.sqrt(lam) + 12.0
    n = np.arange(max(0, math.floor(lam - spread)), math.ceil(lam + spread) + 1, dtype=float)
    p_n = stats.poisson.pmf(n, lam) if lam > 0 else (n == 0).astype(float)
    n = np.minimum(n, full_well)
    sigma = max(read_noise_e, 1e-9)
    cdf = stats.norm.cdf(((k[None, :] + 0.5) / gain - n[:, None]) / sigma).T @ p_n
    cdf = cdf / max(float(p_n.sum()), 1e-300)
    # the full-well clip: codes at or above round(FW·gain) absorb everything brighter
    cdf[(k + 0.5) > full_well * gain] = 1.0
    cdf[-1] = 1.0
    out = np.maximum.accumulate(np.clip(cdf, 0.0, 1.0))
    out.setflags(write=False)
    return out


def _sample_background(
    H: int, W: int, opts: SimOptions, gain: float, rng: np.random.Generator
) -> NDArray[np.uint8]:
    """Whole-frame background codes by inverse-CDF lookup of 16-bit uniform draws.

    A 65 536-entry table maps each 16-bit draw to the code whose CDF interval contains it, so every
    code's probability is exact to within 2⁻¹⁶ (codes rarer than that do not occur). This is ~5× faster
    than drawing Gaussian noise for 2 M pixels.
    """
    cdf = _background_cdf(opts, gain)
    if not opts.noise:
        return np.full((H, W), int(np.argmax(cdf >= 1.0)), dtype=np.uint8)
    u = (np.arange(65536, dtype=float) + 0.5) / 65536.0
    table = np.minimum(np.searchsorted(cdf, u, side="right"), 255).astype(np.uint8)
    draws = rng.integers(0, 65536, size=(H, W), dtype=np.uint16)
    return np.take(table, draws)


def _sensor(
    H: int,
    W: int,
    contributions: list[tuple[tuple[int, int, int, int], NDArray[np.float32]]],
    opts: SimOptions,
    gain: float,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """The 8-bit frame: sampled background, then every (merged) lamp box through the sensor chain."""
    image = _sample_background(H, W, opts, gain, rng)
    boxes = _merge_boxes([box for box, _ in contributions])
    for box in boxes:
        bu0, bv0, bu1, bv1 = box
        expected = np.full((bv1 - bv0, bu1 - bu0), opts.ambient_dn, dtype=np.float32)
        for (cu0, cv0, cu1, cv1), contrib in contributions:
            if cu0 >= bu0 and cv0 >= bv0 and cu1 <= bu1 and cv1 <= bv1:
                expected[cv0 - bv0 : cv1 - bv0, cu0 - bu0 : cu1 - bu0] += contrib
        image[bv0:bv1, bu0:bu1] = _sensor_region(expected, opts, gain, rng)
    return image


def _sensor_region(
    expected_dn: NDArray[np.float32], opts: SimOptions, gain: float, rng: np.random.Generator
) -> NDArray[np.uint8]:
    """Expected DN → e⁻ → Poisson shot noise → full-well clip + bloom → read noise → 8-bit (§1.5, §1.6)."""
    full_well = np.float32(opts.full_well_e)
    electrons = expected_dn / np.float32(gain)  # DN → e⁻ (÷ conversion gain)
    if opts.noise:
        # §1.6 Poisson–Gaussian model, shot part: exact Poisson law of the collected electrons
        electrons = rng.poisson(electrons).astype(np.float32)
    if opts.bloom_spill_fraction > 0:
        excess = np.maximum(electrons - full_well, 0.0)
        if float(excess.max()) > 0:
            # §1.5: clip at full well, spill a fraction of the excess along the column
            kernel = _bloom_kernel(opts.bloom_length_px).astype(np.float32)
            spill = cv2.filter2D(
                excess * np.float32(opts.bloom_spill_fraction), -1, kernel, borderType=cv2.BORDER_CONSTANT
            )
            electrons = np.minimum(electrons, full_well) + spill
    electrons = np.minimum(electrons, full_well)
    if opts.noise and opts.read_noise_e > 0:
        # §1.6, signal-independent part: Gaussian read noise
        electrons += np.float32(opts.read_noise_e) * rng.standard_normal(electrons.shape, dtype=np.float32)
    electrons = np.minimum(electrons, full_well)
    # 8-bit quantisation (§1.6): round to the nearest code, clip to 0–255
    return np.clip(np.rint(electrons * np.float32(gain)), 0, 255).astype(np.uint8)
