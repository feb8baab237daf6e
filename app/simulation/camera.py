"""Rolling-shutter frame simulator: grey frames of beacon LEDs with exact ground truth.

Model (docs/physics.md §1), per LED:

1. **Geometry** — the lamp is a flat disc of its real diameter facing ``facing_world`` (default straight
   down). 256 rim points are projected with :func:`app.algorithms.geometry.project_points` (pinhole +
   OpenCV lens distortion, any 6-DoF pose) and the polygon is filled with 4× super-sampling, giving
   the fraction of each pixel the lamp covers (an ellipse under a tilted camera).
2. **Lamp luminance** (optional, off by default; docs/physics.md §7b) — the coverage is weighted by a
   luminance map in the lamp's own disc coordinates (ρ = r/R; each pixel is mapped back to the disc
   plane by a homography fitted to the projected rim, an inner ring and the centre): ``"diffuser"``
   ``L(ρ) = edge + (1 − edge)·(1 − ρ²)^p`` (peaked behind a frosted dome), ``"halo"`` a flat disc plus
   a glow ring ``halo_level·(1 − smoothstep((ρ − 1)/w))`` outside the shade, and a linear gradient
   ``1 + (g/2)·(x cos θ + y sin θ)`` in a random disc direction θ. Each lamp's luminance is further
   scaled by ``cos^m φ`` (φ: angle between its facing normal and the direction to the camera,
   docs/physics.md §2.1), so off-axis lamps are dimmer and, with the gradient, image as uneven bars.
3. **Camera motion** (optional) — the given pose is the pose at the middle of the frame's readout. With
   a camera velocity / angular rate the lamp's image moves at (du/dt, dv/dt) px/s; row v is read
   (v − v_mid)·row_time_s later, so the lamp is sheared/stretched (rolling-shutter skew), and during the
   exposure it moves |(du, dv)|·exposure_s px (motion blur). An extra blur of a given length along a
   given image direction can be added to emulate hand shake.
4. **Optical blur** — a Gaussian PSF (σ px) on the coverage, *before* the temporal model
   (docs/physics.md §1.5): light from the lamp spreads over neighbouring pixels, but each pixel row
   still integrates during its own window.
5. **Rolling shutter** — row v integrates the LED waveform over ``[t0 + v·t_row, t0 + v·t_row + T_exp]``
   (§1.1), computed exactly with :meth:`BeaconWaveform.mean_level`; t0 = frame start + the LED's own
   random phase (controllers are not synchronised). This makes the horizontal stripes.
6. **Sensor** — expected signal ``(ambient + peak · coverage · level) · vignetting(u, v)`` (DN;
   vignetting ``1 − v·(r/r_corner)²``, optional) → electrons (÷ gain) → Poisson shot noise → clip at
   full well, a fraction of the excess charge spills along the column (blooming, §1.5) → Gaussian read
   noise → × gain → clip (§1.6).
7. **ISP** (optional, off by default; docs/physics.md §7b) — ``+ black_level_dn`` → clip to 0–255 →
   tone curve (linear, sRGB IEC 61966-2-1, or power 1/γ) → unsharp mask (amount, σ) → clip → 8-bit
   rounding → optional JPEG (``cv2.imencode``/``imdecode``).

Speed: only each LED's bounding box (plus a margin for blur, motion, bloom and halo) is rendered
through the sensor chain; the rest of the frame sees only the ambient level, so its codes are drawn
from that chain's exact output distribution by a 16-bit inverse-CDF table (probabilities exact to
2⁻¹⁶). With the ISP or vignetting on, the table holds the standardised *pre-quantisation* quantiles of
the Poisson–Gaussian ambient signal, so the background goes through the same tone curve and unsharp
mask as the lamps (exact for a uniform ambient; under vignetting exact per-pixel mean and variance, the
shape being that at the frame's reference level — see :func:`_standard_quantile_table`).

With every new option at its default (flat profile, emission order 0, no gradient, linear tone curve,
no sharpening, vignetting or black level) the frames, truths and random draws are bit-for-bit those of
the model without steps 2 and 7.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special, stats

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
#: lamp luminance profiles of :class:`SimOptions` (module docstring, step 2)
LAMP_PROFILES = ("flat", "diffuser", "halo")
#: ISP tone curves of :class:`SimOptions` (module docstring, step 7)
TONE_CURVES = ("linear", "srgb", "gamma")
#: points of the inner ring (ρ = ½) and of the halo's outer ring used to fit the disc homography
_PROFILE_RING_POINTS = 64
#: entries of the background's inverse-CDF tables (16-bit uniform draws)
_TABLE_SIZE = 65536
#: pixels per row strip of the ISP's whole-frame float work
_STRIP_PIXELS = 1 << 19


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


def _centred_camera(
    width_px: int, height_px: int, hfov_deg: float, row_time_s: float, exposure_s: float, name: str
) -> CameraModel:
    """An undistorted camera with square pixels and the principal point at the image centre."""
    f = _focal_from_hfov(width_px, hfov_deg)
    K = camera_matrix(f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0)
    return CameraModel(
        width_px, height_px, K, np.zeros(5), row_time_s=row_time_s, exposure_s=exposure_s, name=name
    )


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
    return _centred_camera(3264, 2448, 77.0, 15e-6, 100e-6, "Paper A Pixel front camera (sensor orientation)")


def hd_camera() -> CameraModel:
    """A 1080p30 phone video camera: 1920×1080, 65° HFOV → f ≈ 1508 px, row time 25 µs, exposure 100 µs.

    Focal length and row time are docs/physics.md §7's defaults (§1.2: 24–30 µs measured for
    1080p30 phones); exposure 100 µs as in Paper A. No distortion.
    """
    return _centred_camera(1920, 1080, 65.0, 25e-6, 100e-6, "1080p30 phone camera")


def phone_main_camera_41mp() -> CameraModel:
    """A ~40 MP phone main (rear) camera at full resolution: 7152×5368, 70° HFOV, row time 7 µs, 60 µs.

    * **Size**: 7152×5368 px (38.4 MP, the 4:3 output of a "41 MP" sensor), modelled in sensor
      orientation like :func:`paper_a_front_camera` (rows = short side).
    * **Focal length**: 70° horizontal FOV (a phone main camera's ≈ 26 mm-equivalent lens, [U]) →
      f = 3576 / tan 35° ≈ 5107 px (docs/physics.md §3.1).
    * **Row time**: 7 µs [U] — 5368 rows in 37.6 ms; §1.2 finds no measured figure for large sensors
      and bounds 4K video at ≤ 15.4 µs, likely 7–12 µs; docs/physics.md §7b: large sensors read out
      more slowly *per frame* (here 37.6 ms vs 27 ms for 1080p), not per row.
    * **Exposure**: 60 µs (1/16 000 s class, §1.3: Zamorano25's 61 µs). No distortion.
    """
    return _centred_camera(7152, 5368, 70.0, 7e-6, 60e-6, "41 MP phone main camera (sensor orientation)")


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
    lamp_profile : {"flat", "diffuser", "halo"}
        Luminance across the lamp (module docstring, step 2; docs/physics.md §7b). "flat": uniform
        disc (default). "diffuser": ``L(ρ) = edge + (1 − edge)·(1 − ρ²)^p``, ρ = r/R in the lamp's
        disc, L(0) = 1 (the centre reaches ``led_peak_dn``). "halo": uniform disc plus a glow ring
        outside the shade.
    diffuser_edge_level : float
        ``edge``: luminance at the rim relative to the centre, 0–1 (default 0.04 [U]: real frames show
        stripes falling to a few per cent at the rim).
    diffuser_exponent : float
        ``p`` > 0 (default 1.5 [U]).
    halo_level : float
        Halo luminance just outside the rim, relative to the disc (default 0.15 [U]), ≥ 0.
    halo_width_fraction : float
        Radial extent of the halo beyond the rim, as a fraction of the radius (default 0.35 [U]), > 0;
        the glow falls smoothly, ``halo_level·(1 − 3s² + 2s³)`` with s = (ρ − 1)/width, to 0.
    emission_order : float
        m ≥ 0: each lamp's luminance is multiplied by ``cos^m φ``, φ the angle between its facing
        normal and the direction to the camera (docs/physics.md §2.1's Lambertian factor). 0 (default)
        disables it. Note: the camera sees *radiance*; an emitter of Lambertian intensity order m_I
        has radiance ∝ cos^(m_I − 1) φ (its projected area already shrinks as cos φ, which the rim
        projection models), so ``emission_order = m_I − 1`` for such a lamp.
    brightness_gradient : float
        g in [0, 2): linear luminance gradient across the lamp, ``1 + (g/2)·(x cos θ + y sin θ)`` in
        disc coordinates (x, y) = (r/R)(cos, sin), i.e. a rim-to-rim change of g relative to the
        centre, in a direction θ drawn uniformly per lamp (drawn only when g > 0). Default 0.
    tone_curve : {"linear", "srgb", "gamma"}
        ISP transfer function on the 8-bit-scale linear signal x (module docstring, step 7;
        docs/physics.md §7b): "linear" (default) identity; "srgb" IEC 61966-2-1,
        ``255·V(x/255)`` with V(L) = 12.92 L for L ≤ 0.0031308, else 1.055 L^(1/2.4) − 0.055;
        "gamma" ``255·(x/255)^(1/γ)``.
    gamma : float
        γ > 0 of the "gamma" curve (default 2.2).
    sharpen_amount : float
        a ≥ 0 of the unsharp mask ``y + a·(y − G_σ * y)`` applied after the tone curve, then clipped
        to 0–255 (docs/physics.md §7b: ISP sharpening overshoots at stripe edges). Default 0.
    sharpen_sigma_px : float
        σ > 0 of that Gaussian (px), default 1.0.
    vignetting : float
        v in [0, 1): relative illumination ``1 − v·(r/r_corner)²`` (r from the principal point,
        r_corner to the farthest corner pixel), multiplied into the expected signal (ambient and lamps)
        before noise; v is the loss at that corner (docs/physics.md §7b, a cos⁴-like falloff). Default 0.
    black_level_dn : float
        Offset (DN, ≥ 0) added to the linear signal before the tone curve: an unremoved pedestal or
        veiling flare that lifts dark stripes [U]. Default 0.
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
    lamp_profile: str = "flat"
    diffuser_edge_level: float = 0.04
    diffuser_exponent: float = 1.5
    halo_level: float = 0.15
    halo_width_fraction: float = 0.35
    emission_order: float = 0.0
    brightness_gradient: float = 0.0
    tone_curve: str = "linear"
    gamma: float = 2.2
    sharpen_amount: float = 0.0
    sharpen_sigma_px: float = 1.0
    vignetting: float = 0.0
    black_level_dn: float = 0.0

    def __post_init__(self) -> None:
        nonneg = (
            "optical_blur_sigma_px",
            "motion_blur_px",
            "bloom_spill_fraction",
            "bloom_length_px",
            "ambient_dn",
            "led_peak_dn",
            "read_noise_e",
            "diffuser_edge_level",
            "halo_level",
            "emission_order",
            "brightness_gradient",
            "sharpen_amount",
            "vignetting",
            "black_level_dn",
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
        if self.lamp_profile not in LAMP_PROFILES:
            raise ValueError(f"lamp_profile must be one of {LAMP_PROFILES}, got {self.lamp_profile!r}")
        if self.tone_curve not in TONE_CURVES:
            raise ValueError(f"tone_curve must be one of {TONE_CURVES}, got {self.tone_curve!r}")
        for attr in ("diffuser_exponent", "halo_width_fraction", "gamma", "sharpen_sigma_px"):
            value = float(getattr(self, attr))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{attr} must be positive and finite, got {getattr(self, attr)!r}")
        if float(self.diffuser_edge_level) > 1:
            raise ValueError(f"diffuser_edge_level must be ≤ 1, got {self.diffuser_edge_level!r}")
        if float(self.brightness_gradient) >= 2:
            raise ValueError(f"brightness_gradient must be < 2, got {self.brightness_gradient!r}")
        if float(self.vignetting) >= 1:
            raise ValueError(f"vignetting must be < 1, got {self.vignetting!r}")

    @property
    def profile_active(self) -> bool:
        """True if lamps need a luminance map (a non-flat profile or a gradient), step 2."""
        return self.lamp_profile != "flat" or float(self.brightness_gradient) > 0

    @property
    def isp_active(self) -> bool:
        """True if the frame leaves the linear, unvignetted sensor path (steps 6–7)."""
        return (
            self.tone_curve != "linear"
            or float(self.sharpen_amount) > 0
            or float(self.vignetting) > 0
            or float(self.black_level_dn) != 0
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
# Realistic phone settings
# ------------------------------------------------------------------------------------------------


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    # log-uniform: ln x ~ U(ln low, ln high), for scale quantities (exposure, brightness)
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def realistic_options(rng: np.random.Generator) -> SimOptions:
    """Draw a plausible real-phone image-formation setting (docs/physics.md §7b).

    Every quantity is drawn on every call, in the order below, so a seed gives the same setting and
    the stream does not depend on earlier outcomes. Ranges and their sources:

    * ``lamp_profile``: diffuser 60 % / halo 20 % / flat 20 % [U] — most ceiling beacons are LEDs
      behind a frosted dome or a small downlight (§7b "lamp luminance profile"); halo and flat are
      lens glare and flat panels.
    * ``diffuser_edge_level`` U(0.02, 0.10) [U]: real frames (issue 10) show stripe brightness at the
      rim at a few per cent of the saturated centre. ``diffuser_exponent`` U(1, 2.5) [U].
      Halo level and width stay at their defaults (0.15, 0.35) [U].
    * ``tone_curve``: "srgb" or "gamma" with equal probability [U]; γ U(1.8, 2.4) [U] — around the
      sRGB curve's effective 2.2 (§7b [sRGB]), the span of common display gammas.
    * ``sharpen_amount`` U(0, 0.8) [U], σ 1 px: phone ISPs always sharpen somewhat (§7b).
    * ``vignetting`` U(0, 0.35) [U]: corner illumination loss of phone lenses after the ISP's lens
      shading correction (cos⁴ of a 38° half-diagonal alone is 0.38; §7b "roughly cos⁴").
    * ``emission_order`` U(0.5, 1.5) [U]: §2.1's Lambertian orders (m = 0.65–1 for Φ½ = 60–70°),
      widened for directional downlights.
    * ``brightness_gradient`` U(0, 0.3) [U]: uneven off-axis bars (§7b).
    * ``led_peak_dn`` log-uniform 200–900 DN [U]: at short exposure the centre is often clipped
      (P(> 255) ≈ 0.84, §7b).
    * ``ambient_dn`` U(5, 40) DN [U]: a lit ceiling at 1/8000–1/16000 s.
    * ``optical_blur_sigma_px`` U(0.7, 1.8) px: §1.5/§7's 0.5–2 px in focus [U].
    * ``jpeg_quality``: with probability ½ an integer in 80–95 [U] (phone camera apps save at ≈ 85–95),
      else None (a raw YUV frame from the camera API).
    * ``read_noise_e`` U(1.5, 3.5) e⁻: §1.6/§7's 1.5–3 e⁻ [U], widened for small pixels.

    Everything else (bloom, full well, gain, black level, motion) keeps the ``SimOptions`` defaults.

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    SimOptions
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    pick = float(rng.uniform())
    profile = "diffuser" if pick < 0.6 else ("halo" if pick < 0.8 else "flat")
    edge = float(rng.uniform(0.02, 0.10))
    exponent = float(rng.uniform(1.0, 2.5))
    tone = "srgb" if float(rng.uniform()) < 0.5 else "gamma"
    gamma = float(rng.uniform(1.8, 2.4))
    sharpen = float(rng.uniform(0.0, 0.8))
    vignetting = float(rng.uniform(0.0, 0.35))
    emission_order = float(rng.uniform(0.5, 1.5))
    gradient = float(rng.uniform(0.0, 0.3))
    peak_dn = _log_uniform(rng, 200.0, 900.0)
    ambient_dn = float(rng.uniform(5.0, 40.0))
    blur_px = float(rng.uniform(0.7, 1.8))
    use_jpeg = float(rng.uniform()) < 0.5
    quality = int(rng.integers(80, 96))
    read_noise_e = float(rng.uniform(1.5, 3.5))
    return SimOptions(
        optical_blur_sigma_px=blur_px,
        ambient_dn=ambient_dn,
        led_peak_dn=peak_dn,
        read_noise_e=read_noise_e,
        jpeg_quality=quality if use_jpeg else None,
        lamp_profile=profile,
        diffuser_edge_level=edge,
        diffuser_exponent=exponent,
        emission_order=emission_order,
        brightness_gradient=gradient,
        tone_curve=tone,
        gamma=gamma,
        sharpen_amount=sharpen,
        vignetting=vignetting,
    )


def realistic_camera(base: CameraModel, rng: np.random.Generator) -> CameraModel:
    """The same sensor with a drawn exposure and mild radial distortion (known to the solver).

    * exposure log-uniform 30–250 µs [U]: auto-exposure locked short, 1/33 000–1/4000 s around §1.3's
      1/8000–1/16000 s;
    * k1 U(−0.08, 0.08), k2 U(−0.02, 0.02) [U]: residual radial distortion of a phone lens; they replace
      the first two OpenCV coefficients of ``base`` (padded to 5), the rest are kept.

    Draw order: exposure, k1, k2.

    Parameters
    ----------
    base : CameraModel
    rng : numpy.random.Generator

    Returns
    -------
    CameraModel
        Same size, K and row time as ``base``.
    """
    if not isinstance(base, CameraModel):
        raise ValueError("base must be a CameraModel")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    exposure_s = _log_uniform(rng, 30e-6, 250e-6)
    k1 = float(rng.uniform(-0.08, 0.08))
    k2 = float(rng.uniform(-0.02, 0.02))
    dist = base.distortion.copy()
    if dist.shape[0] < 5:
        dist = np.concatenate([dist, np.zeros(5 - dist.shape[0])])
    dist[0], dist[1] = k1, k2
    return CameraModel(
        base.width_px,
        base.height_px,
        base.K.copy(),
        dist,
        row_time_s=base.row_time_s,
        exposure_s=exposure_s,
        name=f"{base.name} (realistic draw)",
    )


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
        viewed head-on); NaN if not visible. Geometric: a halo or diffuser profile makes the lamp
        *look* larger or smaller in the image (docs/physics.md §7b) but does not change this truth.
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


def _disc_basis(led: SimLed) -> tuple[FloatArray, FloatArray]:
    """An orthonormal basis (e1, e2) of the disc plane ⟂ the facing normal; disc coordinates use it."""
    n = led.facing_world
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return e1, e2


def _disc_rim_world(led: SimLed, n_points: int = RIM_POINTS) -> FloatArray:
    """Rim points of the lamp disc in the venue frame, shape (n_points, 3), at angles 2πk/n from e1."""
    e1, e2 = _disc_basis(led)
    a = np.linspace(0.0, 2.0 * math.pi, n_points, endpoint=False)
    r = 0.5 * led.diameter_m
    return led.position_world_m + r * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)


def _disc_ring(led: SimLed, rho: float, n_points: int) -> tuple[FloatArray, FloatArray]:
    """A ring at ρ = r/R of the disc: venue points (n, 3) and their disc coordinates (n, 2) in units of R."""
    e1, e2 = _disc_basis(led)
    a = np.linspace(0.0, 2.0 * math.pi, n_points, endpoint=False)
    xy = rho * np.stack([np.cos(a), np.sin(a)], axis=1)
    r = 0.5 * led.diameter_m
    return led.position_world_m + r * (xy[:, :1] * e1 + xy[:, 1:] * e2), xy


@dataclass(frozen=True)
class _LampProfile:
    """Per-lamp data of the luminance map: pixel → disc homography and the gradient direction."""

    pix_to_disc: FloatArray  # (3, 3): (u, v, 1) ↦ homogeneous disc coordinates (x, y) in units of R
    gradient_dir: tuple[float, float] | None  # (cos θ, sin θ) in disc coordinates, or None
    den_sign: float  # sign of the homography's denominator at the lamp centre (the disc's side)


def _fit_pix_to_disc(
    led: SimLed,
    rim_px: FloatArray,
    centre_px: FloatArray,
    R: FloatArray,
    t: FloatArray,
    camera: CameraModel,
) -> FloatArray:
    """Homography (3, 3) from image pixels to the lamp's disc coordinates (units of R).

    Fitted (least squares, ``cv2.findHomography`` method 0) to the projected rim (ρ = 1), an inner ring
    (ρ = ½) and the centre. Under a pinhole it is exact (a plane's image is a homography); with lens
    distortion it is the best plane-to-image homography over the lamp, which distortion bends only
    slightly across one lamp.
    """
    inner_world, inner_xy = _disc_ring(led, 0.5, _PROFILE_RING_POINTS)
    inner_px, _ = project_points(inner_world, R, t, camera.K, camera.distortion)
    a = np.linspace(0.0, 2.0 * math.pi, rim_px.shape[0], endpoint=False)
    rim_xy = np.stack([np.cos(a), np.sin(a)], axis=1)
    src = np.concatenate([rim_px, inner_px, centre_px.reshape(1, 2)]).astype(np.float64)
    dst = np.concatenate([rim_xy, inner_xy, np.zeros((1, 2))]).astype(np.float64)
    H, _ = cv2.findHomography(src, dst, 0)
    if H is None or not np.all(np.isfinite(H)):  # pragma: no cover - degenerate (edge-on) lamp
        # fall back to the least-squares affine map: [x y] = [u v 1] @ A
        A, *_ = np.linalg.lstsq(np.column_stack([src, np.ones(len(src))]), dst, rcond=None)
        H = np.vstack([A.T, [0.0, 0.0, 1.0]])
    return np.asarray(H, dtype=np.float64)


def _halo_margin_px(
    led: SimLed, rim_px: FloatArray, R: FloatArray, t: FloatArray, camera: CameraModel, opts: SimOptions
) -> int:
    """Extra render margin (px) so the box holds the halo out to ρ = 1 + halo_width_fraction."""
    if opts.lamp_profile != "halo" or opts.halo_level <= 0:
        return 0
    outer_world, _ = _disc_ring(led, 1.0 + opts.halo_width_fraction, _PROFILE_RING_POINTS)
    outer_px, outer_depth = project_points(outer_world, R, t, camera.K, camera.distortion)
    if np.all(outer_depth > 1e-6) and np.all(np.isfinite(outer_px)):
        grow = np.concatenate(
            [rim_px.min(axis=0) - outer_px.min(axis=0), outer_px.max(axis=0) - rim_px.max(axis=0)]
        )
        return math.ceil(max(0.0, float(grow.max()))) + 1
    # the outer ring reaches behind the camera: scale the rim's extent instead
    extent = float(np.max(rim_px.max(axis=0) - rim_px.min(axis=0)))
    return math.ceil(opts.halo_width_fraction * extent) + 1


def _apply_profile(
    cov: NDArray[np.float32], bu0: int, bv0: int, profile: _LampProfile, opts: SimOptions
) -> NDArray[np.float32]:
    """Weight the coverage by the lamp's luminance map (module docstring, step 2), same shape."""
    height, width = cov.shape
    # homography in box-local pixel coordinates (u − bu0, v − bv0): small terms, float32 is enough
    h = (profile.pix_to_disc @ np.array([[1.0, 0.0, bu0], [0.0, 1.0, bv0], [0.0, 0.0, 1.0]])).astype(
        np.float32
    )
    uu = np.arange(width, dtype=np.float32)
    vv = np.arange(height, dtype=np.float32)
    # (x, y) = (h₀·p, h₁·p) / (h₂·p), p = (u, v, 1): each row of h on the pixel grid, shape (height, width)
    den = (h[2, 1] * vv + h[2, 2])[:, None] + (h[2, 0] * uu)[None, :]
    inv_den = np.float32(1.0) / den
    x = ((h[0, 1] * vv + h[0, 2])[:, None] + (h[0, 0] * uu)[None, :]) * inv_den
    y = ((h[1, 1] * vv + h[1, 2])[:, None] + (h[1, 0] * uu)[None, :]) * inv_den
    rho2 = x * x + y * y
    off_plane = None
    if float(den.min()) * float(den.max()) <= 0 or float(den.flat[0]) * profile.den_sign < 0:
        # the disc plane's horizon line crosses the box: pixels beyond it do not see the disc
        off_plane = den * np.float32(profile.den_sign) <= 0
        rho2[off_plane] = np.inf
    if opts.lamp_profile == "diffuser":
        # L(ρ) = edge + (1 − edge)·(1 − ρ²)^p, clamped to the edge level at and beyond the rim
        edge = np.float32(opts.diffuser_edge_level)
        inside = cv2.pow(np.maximum(np.float32(1.0) - rho2, np.float32(0.0)), float(opts.diffuser_exponent))
        lum_in = edge + (np.float32(1.0) - edge) * inside
    else:
        lum_in = None  # uniform disc
    lum_out = None
    if opts.lamp_profile == "halo" and opts.halo_level > 0:
        # glow beyond the rim: halo_level·(1 − smoothstep(s)), s = (ρ − 1)/width clipped to [0, 1]
        s = np.sqrt(rho2)
        s -= np.float32(1.0)
        s *= np.float32(1.0 / opts.halo_width_fraction)
        np.clip(s, np.float32(0.0), np.float32(1.0), out=s)
        lum_out = np.float32(opts.halo_level) * (
            np.float32(1.0) - s * s * (np.float32(3.0) - np.float32(2.0) * s)
        )
    if profile.gradient_dir is not None:
        # linear gradient 1 + (g/2)·(x cos θ + y sin θ): rim-to-rim change g, never negative
        c, sn = profile.gradient_dir
        half_g = np.float32(0.5 * opts.brightness_gradient)
        grad = np.float32(half_g * c) * x + np.float32(half_g * sn) * y
        grad += np.float32(1.0)
        np.maximum(grad, np.float32(0.0), out=grad)
        if off_plane is not None:
            grad[off_plane] = 0.0
        lum_in = grad if lum_in is None else lum_in * grad
        if lum_out is not None:
            lum_out *= grad
    out = cov if lum_in is None else cov * lum_in
    if lum_out is not None:
        # the uncovered part of each pixel sees the halo
        out = out + (np.float32(1.0) - cov) * lum_out
    return np.ascontiguousarray(out, dtype=np.float32)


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
        Source of, in this order, the frame start time, the lamp phases, the gradient directions
        (only if ``options.brightness_gradient > 0``) and the sensor noise.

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
    # luminance-gradient directions θ (step 2), drawn only when the gradient is on so that the
    # default stream of draws is unchanged
    gradient_dirs: list[tuple[float, float] | None] = [None] * len(leds)
    if opts.brightness_gradient > 0:
        angles = rng.uniform(0.0, 2.0 * math.pi, size=len(leds))
        gradient_dirs = [(math.cos(a), math.sin(a)) for a in angles]

    # each rendered lamp: its box (u0, v0, u1, v1) (exclusive ends) and expected DN above ambient there
    contributions: list[tuple[tuple[int, int, int, int], NDArray[np.float32]]] = []
    truths: list[LedTruth] = []

    extra_kernel = _line_kernel(opts.motion_blur_px, math.radians(opts.motion_blur_angle_deg))
    bloom_reach = math.ceil(3.0 * opts.bloom_length_px) if opts.bloom_spill_fraction > 0 else 0

    for led, phase_s, gradient_dir in zip(leds, phases, gradient_dirs):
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
            profile = None
            if opts.profile_active:
                pix_to_disc = _fit_pix_to_disc(led, rim_px, centre, R, t, camera)
                den_c = float(pix_to_disc[2] @ np.array([centre[0], centre[1], 1.0]))
                profile = _LampProfile(pix_to_disc, gradient_dir, math.copysign(1.0, den_c))
                margin += _halo_margin_px(led, rim_px, R, t, camera, opts)
            bu0 = max(0, math.floor(min(u_min, rendered_centre[0] - (centre[0] - u_min))) - margin)
            bv0 = max(0, math.floor(min(v_min, rendered_centre[1] - (centre[1] - v_min))) - margin)
            bu1 = min(W, math.ceil(max(u_max, rendered_centre[0] + (u_max - centre[0]))) + margin + 1)
            bv1 = min(H, math.ceil(max(v_max, rendered_centre[1] + (v_max - centre[1]))) + margin + 1)
            inside = u_max >= -0.5 and v_max >= -0.5 and u_min <= W - 0.5 and v_min <= H - 0.5
            if inside and bu1 > bu0 and bv1 > bv0:
                # the coverage raster is built on a box unclipped by the skew margin so remap has data
                cov = _render_coverage(
                    rim_px,
                    bu0,
                    bv0,
                    bu1,
                    bv1,
                    centre,
                    vel,
                    moving,
                    camera,
                    v_mid,
                    opts,
                    extra_kernel,
                    profile,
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
                    if opts.emission_order > 0:
                        # docs/physics.md §2.1: luminance × cos^m φ, cos φ = n_L·(t − p)/|t − p|
                        to_cam = t - led.position_world_m
                        cos_phi = float(np.dot(to_cam, led.facing_world)) / float(np.linalg.norm(to_cam))
                        peak = np.float32(opts.led_peak_dn * led.brightness * cos_phi**opts.emission_order)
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

    if opts.isp_active:
        image = _sensor_isp(H, W, contributions, opts, gain, rng, camera.K)
    else:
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
    profile: _LampProfile | None = None,
) -> NDArray[np.float32]:
    """Lamp coverage in box [bu0, bu1) × [bv0, bv1), luminance-weighted (step 2) if ``profile`` is
    given, after skew, motion blur and optical blur."""
    width, height = bu1 - bu0, bv1 - bv0
    if profile is None:
        cov = _coverage(rim_px, bu0, bv0, width, height)
    else:
        # the box may hold a wide halo margin: raster the disc only over the rim's own pixels
        tu0 = min(max(bu0, math.floor(float(rim_px[:, 0].min())) - 1), bu1 - 1)
        tv0 = min(max(bv0, math.floor(float(rim_px[:, 1].min())) - 1), bv1 - 1)
        tu1 = max(min(bu1, math.ceil(float(rim_px[:, 0].max())) + 2), tu0 + 1)
        tv1 = max(min(bv1, math.ceil(float(rim_px[:, 1].max())) + 2), tv0 + 1)
        disc = _coverage(rim_px, tu0, tv0, tu1 - tu0, tv1 - tv0)
        cov = np.zeros((height, width), dtype=np.float32)
        # step 2: luminance map in the lamp's disc coordinates, before motion and blur; only a halo
        # puts light outside the rim's pixels
        if opts.lamp_profile == "halo" and opts.halo_level > 0:
            cov[tv0 - bv0 : tv1 - bv0, tu0 - bu0 : tu1 - bu0] = disc
            cov = _apply_profile(cov, bu0, bv0, profile, opts)
        else:
            cov[tv0 - bv0 : tv1 - bv0, tu0 - bu0 : tu1 - bu0] = _apply_profile(disc, tu0, tv0, profile, opts)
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
    return _quantise(_sensor_region_linear(expected_dn, opts, gain, rng))


def _quantise(signal_dn: NDArray[np.float32]) -> NDArray[np.uint8]:
    """8-bit quantisation (§1.6): round to the nearest code (half to even), clip to 0–255."""
    return np.clip(np.rint(signal_dn), 0, 255).astype(np.uint8)


def _sensor_region_linear(
    expected_dn: NDArray[np.float32], opts: SimOptions, gain: float, rng: np.random.Generator
) -> NDArray[np.float32]:
    """Expected DN → e⁻ → shot noise → full-well clip + bloom → read noise → clip → DN, before rounding."""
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
    # × conversion gain: e⁻ → DN (float32; rounding is the caller's last step)
    return cast("NDArray[np.float32]", electrons * np.float32(gain))


# ------------------------------------------------------------------------------------------------
# ISP path (steps 6–7 with vignetting, tone curve, sharpening or black level)
# ------------------------------------------------------------------------------------------------


def _tone(signal_dn: NDArray[np.float32], opts: SimOptions) -> NDArray[np.float32]:
    """Pointwise ISP on the linear 8-bit-scale signal: + black level → clip 0–255 → tone curve (step 7)."""
    x = signal_dn + np.float32(opts.black_level_dn) if opts.black_level_dn != 0 else signal_dn
    x = np.ascontiguousarray(np.clip(x, np.float32(0.0), np.float32(255.0)), dtype=np.float32)
    if opts.tone_curve == "linear":
        return x
    if opts.tone_curve == "gamma":
        # out = 255·(x/255)^(1/γ) = x^(1/γ) · 255^(1 − 1/γ)
        p = 1.0 / float(opts.gamma)
        return cast("NDArray[np.float32]", cv2.pow(x, p) * np.float32(255.0 ** (1.0 - p)))
    # IEC 61966-2-1 (sRGB): V = 12.92·L for L ≤ 0.0031308, else 1.055·L^(1/2.4) − 0.055 (physics.md §7b),
    # L = x/255, out = 255·V
    p = 1.0 / 2.4
    out = cast("NDArray[np.float32]", cv2.pow(x, p) * np.float32(1.055 * 255.0 ** (1.0 - p)))
    out -= np.float32(0.055 * 255.0)
    low = x <= np.float32(0.0031308 * 255.0)
    if low.any():  # the linear toe (x ≤ 0.8 DN) is rare at any sensible ambient level
        out[low] = x[low] * np.float32(12.92)
    return out


def _row_strips(H: int, W: int) -> list[tuple[int, int]]:
    """Row ranges [s, e) of ≈ 2¹⁹ pixels: whole-frame float work is done strip by strip (cache-sized
    temporaries instead of frame-sized ones, which matters for 40 MP frames)."""
    rows = max(1, _STRIP_PIXELS // max(W, 1))
    return [(s, min(H, s + rows)) for s in range(0, H, rows)]


def _sharpen_quantise(frame: NDArray[np.float32], opts: SimOptions) -> NDArray[np.uint8]:
    """Unsharp mask y + a·(y − G_σ * y), clipped to 0–255, then 8-bit rounding (step 7).

    Done in row strips padded by the Gaussian's reach, so every output row sees exactly the rows the
    whole-frame filter would (frame edges: reflect-101).
    """
    H, W = frame.shape
    image = np.empty((H, W), dtype=np.uint8)
    a = float(opts.sharpen_amount)
    sigma = float(opts.sharpen_sigma_px)
    pad = math.ceil(4.0 * sigma) + 2  # cv2's float32 Gaussian reaches round(4σ) rows
    for s, e in _row_strips(H, W):
        if a <= 0:
            image[s:e] = _quantise(frame[s:e])
            continue
        lo, hi = max(0, s - pad), min(H, e + pad)
        block = frame[lo:hi]
        smooth = cv2.GaussianBlur(
            block, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101
        )
        # unsharp mask: (1 + a)·y − a·(G_σ * y)
        sharp = cast("NDArray[np.float32]", cv2.addWeighted(block, 1.0 + a, smooth, -a, 0.0))
        image[s:e] = _quantise(sharp[s - lo : e - lo])
    return image


@functools.lru_cache(maxsize=64)
def _standard_quantile_table(lam_e: float, read_noise_e: float) -> NDArray[np.float32]:
    """Standardised quantiles of the ambient pixel's pre-quantisation signal, shape (65536,).

    X = N + σ_r·Z electrons, N ~ Poisson(λ), Z ~ N(0, 1) (§1.6); entry k is the quantile of
    (X − λ)/√(λ + σ_r²) at u_k = (k + ½)/65536, so a 16-bit uniform draw k gives an exact sample of X
    (to the 2⁻¹⁶ probability resolution) as λ + √(λ + σ_r²)·q_k. The CDF
    ``F(x) = P(N < n₀(x)) + Σ_{|x − n| ≲ 6σ} p(n)·Φ((x − n)/σ)`` is evaluated on a 0.01-σ grid and
    inverted by linear interpolation. σ is floored at 0.5 e⁻ (a smooth table even without read
    noise; this changes only the shape, not the scale, which the caller takes from the true σ_r).
    For another level λ' the caller reuses this table with λ''s own mean and σ: exact mean and
    variance, third cumulant off by |λ'^(−½) − λ^(−½)| in skewness.
    """
    sigma = max(read_noise_e, 0.5)
    sd = math.sqrt(lam_e + sigma * sigma)
    z = np.linspace(-7.0, 7.0, 1401)  # u_k reaches z ≈ ±4.3; skew moves it by < 1
    x = lam_e + sd * z
    spread = 12.0 * math.sqrt(lam_e) + 12.0
    n_lo = max(0, math.floor(lam_e - spread))
    n = np.arange(n_lo, math.ceil(lam_e + spread) + 1)
    p_n = stats.poisson.pmf(n, lam_e) if lam_e > 0 else (n == 0).astype(float)
    p_n = p_n / p_n.sum()
    below = np.concatenate([[0.0], np.cumsum(p_n)])  # below[j] = P(N < n_lo + j)
    reach = math.ceil(6.0 * sigma)  # Φ(±6) = 1 − 1e-9: the window's ends are fully in or out
    first = np.floor(x).astype(np.int64) - reach  # window of n that are not ≈ fully below x
    nn = first[:, None] + np.arange(2 * reach + 2)[None, :]
    idx = nn - n_lo
    valid = (idx >= 0) & (idx < n.size)
    p_win = np.where(valid, p_n[np.clip(idx, 0, n.size - 1)], 0.0)
    cdf = below[np.clip(first - n_lo, 0, n.size)] + np.sum(
        p_win * special.ndtr((x[:, None] - nn) / sigma), axis=1
    )
    cdf = np.maximum.accumulate(np.clip(cdf, 0.0, 1.0))
    u = (np.arange(_TABLE_SIZE, dtype=float) + 0.5) / _TABLE_SIZE
    q = np.interp(u, cdf, z).astype(np.float32)
    q.setflags(write=False)
    return q


def _sensor_isp(
    H: int,
    W: int,
    contributions: list[tuple[tuple[int, int, int, int], NDArray[np.float32]]],
    opts: SimOptions,
    gain: float,
    rng: np.random.Generator,
    K: FloatArray,
) -> NDArray[np.uint8]:
    """The 8-bit frame through vignetting, the sensor chain and the ISP (steps 6–7).

    The background is one 16-bit draw per pixel (the same draw as :func:`_sample_background`'s, so the
    order of draws is unchanged) mapped through :func:`_standard_quantile_table` to the linear
    pre-quantisation signal of its (vignetted) ambient level; lamp boxes go through
    :func:`_sensor_region_linear`. The tone curve is pointwise, so it is applied to the background and
    to each box separately. Without vignetting every background pixel has the same law, so the curve
    (and, without sharpening, the rounding) is applied to the 65 536-entry table instead of the frame.
    """
    full_well_dn = np.float32(opts.full_well_e * gain)
    ambient = float(opts.ambient_dn)
    vig = float(opts.vignetting)
    # step 6, vignetting 1 − v·(r/r_corner)², r² = (u − c_x)² + (v − c_y)², r_corner to the farthest corner
    cx, cy = float(K[0, 2]), float(K[1, 2])
    r_corner2 = max((u - cx) ** 2 + (v - cy) ** 2 for u in (0.0, W - 1.0) for v in (0.0, H - 1.0))
    loss_u = (vig / max(r_corner2, 1e-12)) * (np.arange(W, dtype=np.float64) - cx) ** 2
    loss_v = (vig / max(r_corner2, 1e-12)) * (np.arange(H, dtype=np.float64) - cy) ** 2

    draws = rng.integers(0, _TABLE_SIZE, size=(H, W), dtype=np.uint16) if opts.noise else None
    read_var_dn2 = np.float32((gain * opts.read_noise_e) ** 2)
    q = None
    if opts.noise:
        # reference level: the geometric mean of the frame's ambient range ambient·[1 − v, 1]
        q = _standard_quantile_table(ambient * math.sqrt(1.0 - vig) / gain, float(opts.read_noise_e))
    boxes = _merge_boxes([box for box, _ in contributions])

    def _box_signal(box: tuple[int, int, int, int]) -> NDArray[np.float32]:
        """Toned linear signal of a merged lamp box: expected DN × vignetting → sensor → tone curve."""
        bu0, bv0, bu1, bv1 = box
        expected = np.full((bv1 - bv0, bu1 - bu0), opts.ambient_dn, dtype=np.float32)
        for (cu0, cv0, cu1, cv1), contrib in contributions:
            if cu0 >= bu0 and cv0 >= bv0 and cu1 <= bu1 and cv1 <= bv1:
                expected[cv0 - bv0 : cv1 - bv0, cu0 - bu0 : cu1 - bu0] += contrib
        if vig > 0:
            expected *= (1.0 - loss_v[bv0:bv1, None] - loss_u[None, bu0:bu1]).astype(np.float32)
        return _tone(_sensor_region_linear(expected, opts, gain, rng), opts)

    if vig == 0:
        # uniform background law: tone the table, ISP(min(ambient + sd·q_k, FW)), sd² = gain·A + (gain σ_r)²
        if q is not None:
            sd_dn = math.sqrt(gain * ambient + float(read_var_dn2))
            table = _tone(np.minimum(np.float32(ambient) + np.float32(sd_dn) * q, full_well_dn), opts)
        else:
            table = _tone(np.full((1,), min(ambient, float(full_well_dn)), dtype=np.float32), opts)
        if opts.sharpen_amount <= 0:
            codes = _quantise(table)
            image = np.take(codes, draws) if draws is not None else np.full((H, W), codes[0], dtype=np.uint8)
            for box in boxes:
                bu0, bv0, bu1, bv1 = box
                image[bv0:bv1, bu0:bu1] = _quantise(_box_signal(box))
            return image
        frame = np.empty((H, W), dtype=np.float32)
        for s, e in _row_strips(H, W):
            frame[s:e] = np.take(table, draws[s:e]) if draws is not None else table[0]
    else:
        # vignetted ambient A(u, v) = ambient·(1 − loss), sampled as A + sd(A)·q (exact mean/variance)
        amb_v = (ambient * (1.0 - loss_v)).astype(np.float32)
        amb_u = (ambient * loss_u).astype(np.float32)
        frame = np.empty((H, W), dtype=np.float32)
        for s, e in _row_strips(H, W):
            amb = amb_v[s:e, None] - amb_u[None, :]
            if q is not None and draws is not None:
                sd = cv2.sqrt(amb * np.float32(gain) + read_var_dn2)
                amb = amb + sd * np.take(q, draws[s:e])
            frame[s:e] = _tone(np.minimum(amb, full_well_dn), opts)
    for box in boxes:
        bu0, bv0, bu1, bv1 = box
        frame[bv0:bv1, bu0:bu1] = _box_signal(box)
    return _sharpen_quantise(frame, opts)
