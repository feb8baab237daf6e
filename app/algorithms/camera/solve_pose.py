"""Our default camera fix: a full pinhole pose from every decoded LED, with IMU priors.

Model
-----
Unknowns ``x = (t_world_cam_m (3,), ψ, θ, φ)`` — the camera centre in the venue frame and the device
attitude (heading, pitch, roll in radians, :mod:`app.algorithms.geometry` conventions), so that
``R_world_cam = Rz(−ψ)·Rx(θ)·Ry(φ) · R_device_cam``. For LED i at venue point P_i:

* centre (pinhole, after undistortion): ``p_c = R_world_camᵀ (P_i − t)``,
  ``(x, y) = (p_c,x / p_c,z, p_c,y / p_c,z)``, compared with the undistorted normalised centre;
  residuals are mapped back to pixels by the local Jacobian ∂(u, v)/∂(x, y) of the lens model
  (diag(f_x, f_y) without distortion);
* apparent diameter of the projected horizontal disc of diameter D, from the local affine image of
  the disc (``_disc_diameter_px``): the major axis of the ellipse (default — what detect.py reports)
  or the area-equivalent diameter ``√(f_x f_y)·D·√(|n_c · p_c| / p_c,z³)`` (image area =
  solid angle × f²/cos³ of the off-axis angle; n_c = R_world_camᵀ ẑ the disc normal); on a camera
  looking straight up both are Paper A's d = f·D/z. A known detector bias b scales it: d·(1 + b);
* IMU priors: θ and φ with σ_tilt, ψ with σ_heading (when known and consistent with the LEDs).

Noise model (weights)
---------------------
* centre of LED i, per image axis: ``σ_i² = σ_px² + (f·m_i·σ_map / Z_i)²`` — the detector's pixel
  noise and the map's 1-σ LED position error σ_map seen at depth Z_i (f = √(f_x f_y), m_i the local
  lens magnification). A 3-D map error δ moves the image by (f/Z)·(δ_x' − x·δ_z', δ_y' − y·δ_z') in
  camera axes; we keep the lateral term f·σ_map/Z (the depth term is x·f·σ_map/Z, x ≤ 0.6 in the
  field of view, and is left out). Z_i is the depth at the pose each refinement starts from; the
  refinement is repeated from its result until no σ_i moves by more than 1 % (iteratively
  re-weighted least squares), so the final weights are those of the solved pose.
  Guard: Z_i is floored at a quarter of the LED's range (an LED behind a bad hypothesis).
* apparent diameter: ``σ_d,i² = σ_d² + (ρ·d_i)²`` — pixel noise σ_d plus a relative σ ρ for
  everything that makes a lamp look larger or smaller than the map's diameter (exposure, threshold,
  diffuser: another renderer reads +2.4 %). With ρ = 5 % the size is a weak range prior: with ≥ 2
  LEDs their separations fix the range, with 1 LED the size does and the covariance says so.

Whitened residuals r = W^½ (model − observation) are minimised with ``scipy.optimize.least_squares``
(Levenberg–Marquardt); the reported covariance is the Gauss–Newton ``(Jᵀ W J)⁻¹`` at the optimum
(position block, m²; ``heading_sigma_deg`` from its ψ entry). Since W holds the map and size σ's,
so does the covariance.

Gates
-----
* outlier gate: an LED whose centre misses by more than k·σ_i, k = :data:`GATE_K` = 4, is set aside.
  The squared whitened radial error of an inlier is χ²(2 dof), so P(miss > 4σ) = exp(−16/2) ≈ 3.4e-4:
  a good LED is set aside once in ~3000, while a wrong identity (another LED ≥ 0.6 m away) misses by
  ≥ 60 σ_map-equivalents. ``outlier_threshold_px`` overrides the gate with a fixed pixel radius.
* goodness of fit: the whole fit is accepted when χ² = Σ r² ≤ the χ²(dof) quantile at the same
  false-alarm probability 1 − exp(−8) (= 16 for dof = 2, the gate itself), dof = residuals − 6.

Starts (closed form)
--------------------
* 1 LED: attitude from the IMU (heading required), bearing b from the undistorted centre, range
  from the diameter: the model scales as 1/range along a ray, so r = d_model(b)/d_observed —
  docs/physics.md §3.2 steps 1–4.
* 2 LEDs: tilt from the IMU levels both rays, m_i = (w_x, w_y)/w_z of the levelled ray w_i; with
  h_i = z_i − z_cam, |P_B − P_A|_xy = |h_B m_B − h_A m_A| (a quadratic in h_A; both roots are kept),
  and the heading is the angle between the venue baseline and the levelled image baseline — so the
  magnetic heading is not needed; the LED pair yields it.
* ≥ 3 LEDs: every LED pair as above (with an IMU) plus PnP (all P3P solutions for 3 points; SQPnP
  and both IPPE solutions for ≥ 4) on all LEDs and on every leave-one-out subset; the hypothesis
  with the lowest truncated (MSAC) cost — each LED's whitened centre + diameter error² capped at
  k², plus the IMU priors — is refined on its consensus set (centre residual within the gate), and
  the consensus is re-derived at the refined pose. An LED outside the consensus — typically one whose
  decoded identity (hence venue position) is wrong — is reported in ``rejected``.

No confident twins
------------------
After the fit, every start (each P3P/PnP solution, each pair root) is refined on the same LEDs with
the same priors. A refined pose *fits* when its χ² (centres, diameters **and** IMU priors) is within
the acceptance bound and it is physical (every LED in front of the camera and above it — the lamps
face down). Fits closer than the 3-D χ² bound (Mahalanobis, Σ_a + Σ_b) are one solution; two or more
distinct fits mean the measurements cannot tell them apart (typically 3 LEDs without IMU tilt: the
P3P twin): ``success=False``, reason "ambiguous: …", ``candidates_world_m`` every fitting centre.

Numerical failures are no-fixes whose reason starts "numerical failure: …", never exceptions or
made-up poses: undistorted centres or lens Jacobians that are not finite (absurd distortion
coefficients), a start that is not finite, a refinement that raises, an information matrix JᵀWJ that
is not finite.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from scipy.optimize import OptimizeResult, least_squares
from scipy.special import gammaincinv

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import (
    CameraIntrinsics,
    ImuAttitude,
    validate_solver_inputs,
)
from app.algorithms.camera.results import LedObservation, PoseEstimate

METHOD = "pose"

#: Paper B §2.6: an LED-pair heading more than C = 50° from the magnetic one means the magnetic
#: heading (or the pair's identity) is wrong; we then drop the heading prior and keep the geometry.
HEADING_CONSISTENCY_DEG = 50.0
#: image separation below which two LEDs carry no direction/scale information (px)
MIN_SEPARATION_PX = 1.0
#: JᵀWJ condition number above which the pose is reported as degenerate rather than made up
MAX_CONDITION = 1e12
#: depth (m) below which an LED counts as behind (or on) the camera
MIN_DEPTH_M = 1e-3
DIAMETER_MODELS = ("major_axis", "area_equivalent")
#: outlier gate in σ of an LED centre (module docstring "Gates")
GATE_K = 4.0
#: false-alarm probability of the gate and of every χ² test here: P(χ²₂ > k²) = exp(−k²/2) ≈ 3.4e-4
GATE_ALPHA = math.exp(-0.5 * GATE_K * GATE_K)
#: a weight moving by less than this (relative) between refinements ends the re-weighting
_REWEIGHT_TOLERANCE = 0.01
#: at most this many re-weighted refinements per fit
_MAX_REWEIGHTS = 3
#: the depth behind a weight is floored at this fraction of the LED's range (module docstring)
_MIN_DEPTH_FRACTION = 0.25


def chi2_bound(dof: int) -> float:
    """Acceptance bound on a χ² with ``dof`` degrees of freedom: its (1 − exp(−k²/2)) quantile, k = 4.

    Returns ``inf`` for dof ≤ 0 (nothing to test). Equals k² = 16 for dof = 2.
    """
    if dof <= 0:
        return math.inf
    # χ²_k quantile: F⁻¹(p) = 2·P⁻¹(k/2, p) with P the regularised lower incomplete gamma function
    return float(2.0 * gammaincinv(0.5 * dof, 1.0 - GATE_ALPHA))


@dataclass(frozen=True)
class _Data:
    """Observations as arrays. N LEDs."""

    ids: tuple[int, ...]
    P_world_m: np.ndarray  # (N, 3)
    D_m: np.ndarray  # (N,)
    uv_px: np.ndarray  # (N, 2) distorted pixel centres
    d_px: np.ndarray  # (N,) apparent diameters
    xy_norm: np.ndarray  # (N, 2) undistorted normalised centres
    J_pix: np.ndarray  # (N, 2, 2) ∂(u, v)/∂(x, y): normalised → distorted pixels at each centre
    mag: np.ndarray  # (N,) √|det J_pix| / √(f_x f_y): local linear magnification of the distortion (≈ 1)
    diameter_model: str  # "major_axis" or "area_equivalent": how diameter_px was measured


@dataclass(frozen=True)
class _Settings:
    pixel_sigma_px: float
    diameter_sigma_px: float
    heading_sigma_rad: float
    tilt_sigma_rad: float
    outlier_threshold_px: float | None  # None: the k·σ_i gate
    map_sigma_m: float = 0.0
    diameter_rel_sigma: float = 0.0
    diameter_bias: float = 0.0


@dataclass(frozen=True)
class _Weights:
    """Per-LED 1-σ of the residuals (all N LEDs; a fit uses its subset)."""

    centre_sigma_px: np.ndarray  # (N,) per image axis
    diameter_sigma_px: np.ndarray  # (N,)


@dataclass(frozen=True)
class _Fit:
    """A converged, re-weighted refinement on one LED subset."""

    sol: Any  # scipy OptimizeResult: x (6,), fun (M,), jac (M, 6), status, message
    weights: _Weights
    chi2: float
    dof: int


def _prepare(observations: Sequence[LedObservation], camera: CameraIntrinsics, diameter_model: str) -> _Data:
    ids = tuple(int(o.led_id) for o in observations)
    P = np.array([np.asarray(o.position_world_m, dtype=float) for o in observations]).reshape(-1, 3)
    D = np.array([o.diameter_m for o in observations], dtype=float)
    uv = np.array([[o.u_px, o.v_px] for o in observations], dtype=float).reshape(-1, 2)
    d = np.array([o.diameter_px for o in observations], dtype=float)
    # docs/physics.md §3.1: undo Brown–Conrady distortion → normalised pinhole coordinates
    xy = geometry.undistort_pixels(uv, camera.K, camera.distortion)
    J_pix = np.tile(np.diag([camera.fx_px, camera.fy_px]), (len(ids), 1, 1))
    if camera.distortion.size and np.any(camera.distortion != 0) and len(ids):
        # local Jacobian ∂(u, v)/∂(x, y) of the distortion model at each centre (central differences)
        eps = 1e-5
        pts = np.concatenate([xy + [eps, 0.0], xy - [eps, 0.0], xy + [0.0, eps], xy - [0.0, eps]])
        obj = np.column_stack([pts, np.ones(len(pts))]).reshape(-1, 1, 3)
        pix, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), camera.K, camera.distortion)
        pix = pix.reshape(4, -1, 2)
        J_pix = np.stack([(pix[0] - pix[1]) / (2 * eps), (pix[2] - pix[3]) / (2 * eps)], axis=2)
    mag = np.sqrt(np.abs(np.linalg.det(J_pix))) / camera.f_px
    return _Data(ids, P, D, uv, d, xy, J_pix, mag, diameter_model)


def _R_world_cam(params: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    psi, theta, phi = params[3], params[4], params[5]
    # geometry module: R_world_device = Rz(−ψ)·Rx(θ)·Ry(φ); R_world_cam = R_world_device·R_device_cam
    return geometry.rot_z(-psi) @ geometry.rot_x(theta) @ geometry.rot_y(phi) @ camera.R_device_cam


def _wrap_rad(angle: float | np.ndarray) -> float | np.ndarray:
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def _disc_diameter_px(
    p_c: np.ndarray, R_world_cam: np.ndarray, D_m: np.ndarray, J_pix: np.ndarray, model: str
) -> np.ndarray:
    """Apparent diameter (px, (n,)) of horizontal discs of diameter D_m (n,) centred at p_c (n, 3).

    The disc's image is, to first order in D/range, the ellipse A·unit-circle with
    A = J_pix · J(p_c) · [e_x e_y] · D/2, where J = (1/Z)[[1, 0, −X/Z], [0, 1, −Y/Z]] is the pinhole
    Jacobian at p_c, J_pix (n, 2, 2) the lens's ∂(u, v)/∂(x, y) (diag(f_x, f_y) without distortion)
    and e_x, e_y = R_world_camᵀ x̂, R_world_camᵀ ŷ span the disc. Its semi-axes
    are A's singular values σ1 ≥ σ2: major-axis diameter 2σ1 (what detect.py reports), area-equivalent
    diameter 2√(σ1σ2) = 2√|det A| (= √(f_x f_y)·D·√(|n_c·p_c|/Z³)). A camera looking straight up gives
    the circle d = f·D/Z of Paper A either way.
    """
    z = p_c[:, 2]
    xn, yn = p_c[:, 0] / z, p_c[:, 1] / z
    e = R_world_cam[:2, :]  # rows: venue x̂, ŷ in camera coordinates
    half = 0.5 * D_m / z
    # normalised-image ellipse matrix N = J(p_c)·[e_x e_y]·D/2: rows (e_k,x − x̂ e_k,z), (e_k,y − ŷ e_k,z)
    N = np.empty((len(z), 2, 2))
    N[:, 0, 0] = half * (e[0, 0] - xn * e[0, 2])
    N[:, 0, 1] = half * (e[1, 0] - xn * e[1, 2])
    N[:, 1, 0] = half * (e[0, 1] - yn * e[0, 2])
    N[:, 1, 1] = half * (e[1, 1] - yn * e[1, 2])
    A = J_pix @ N  # into pixels through the lens
    a, b, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
    det = np.abs(a * d - b * c)
    if model == "area_equivalent":
        return 2.0 * np.sqrt(det)
    # σ1 = √((‖A‖_F² + √(‖A‖_F⁴ − 4 det²)) / 2)
    fro2 = a * a + b * b + c * c + d * d
    return 2.0 * np.sqrt(0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))))


def _weights(params: np.ndarray, data: _Data, camera: CameraIntrinsics, s: _Settings) -> _Weights:
    """Per-LED residual σ's at the pose ``params`` (module docstring "Noise model")."""
    diff = data.P_world_m - params[:3]
    # p_cam = R_world_camᵀ (P − t): depth Z_i, floored at ¼ of the range (guard for a bad hypothesis)
    depth = (diff @ _R_world_cam(params, camera))[:, 2]
    range_m = np.linalg.norm(diff, axis=1)
    z = np.maximum(depth, np.maximum(_MIN_DEPTH_FRACTION * range_m, MIN_DEPTH_M))
    # map error seen in the image: f·m_i·σ_map/Z_i px per axis, in quadrature with the pixel noise
    map_px = camera.f_px * data.mag * s.map_sigma_m / z
    centre = np.sqrt(s.pixel_sigma_px**2 + map_px**2)
    # lamp size: σ_d² + (ρ·d_i)², pixel noise plus the relative size prior
    diameter = np.sqrt(s.diameter_sigma_px**2 + (s.diameter_rel_sigma * data.d_px) ** 2)
    return _Weights(centre, diameter)


def _led_terms(
    params: np.ndarray, data: _Data, idx: np.ndarray, camera: CameraIntrinsics, s: _Settings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre errors (px, (n, 2)), diameter errors (px, (n,)) and depths (m, (n,)) at ``params``."""
    R = _R_world_cam(params, camera)
    # p_cam = R_world_camᵀ (P − t)  (geometry.project_points)
    p_c = (data.P_world_m[idx] - params[:3]) @ R
    depth = p_c[:, 2]
    z = np.maximum(depth, MIN_DEPTH_M)  # guard: an LED behind the camera gets a huge, finite error
    # pinhole: (x, y) = (X/Z, Y/Z); residual in pixels = J_pix · Δ(x, y) (linearised lens model)
    xy_pred = p_c[:, :2] / z[:, None]
    centre_err = np.einsum("nij,nj->ni", data.J_pix[idx], xy_pred - data.xy_norm[idx])
    # apparent diameter of the horizontal disc (major axis or area-equivalent, _disc_diameter_px),
    # times the detector's known bias (1 + b)
    p_safe = np.column_stack([p_c[:, :2], z])
    d_pred = _disc_diameter_px(p_safe, R, data.D_m[idx], data.J_pix[idx], data.diameter_model)
    diam_err = d_pred * (1.0 + s.diameter_bias) - data.d_px[idx]
    return centre_err, diam_err, depth


def _prior_residuals(
    params: np.ndarray, imu: ImuAttitude | None, use_heading: bool, s: _Settings
) -> list[np.ndarray]:
    """Whitened IMU prior residuals at one parameter vector (empty list without an IMU)."""
    if imu is None:
        return []
    # IMU gravity prior: (θ − θ_imu)/σ_tilt, (φ − φ_imu)/σ_tilt
    parts = [
        np.array(
            [
                _wrap_rad(params[4] - math.radians(imu.pitch_deg)),
                _wrap_rad(params[5] - math.radians(imu.roll_deg)),
            ]
        )
        / s.tilt_sigma_rad
    ]
    if use_heading and imu.heading_deg is not None:
        # magnetic heading prior: (ψ − ψ_imu)/σ_heading
        parts.append(np.array([_wrap_rad(params[3] - math.radians(imu.heading_deg))]) / s.heading_sigma_rad)
    return parts


def _residuals(
    params: np.ndarray,
    data: _Data,
    idx: np.ndarray,
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    use_heading: bool,
    s: _Settings,
    w: _Weights,
) -> np.ndarray:
    """Whitened residuals (M,) at one parameter vector: centre and diameter errors, IMU priors.

    The same model as :func:`_residuals_batch` (a test checks they agree), kept separate because the
    solver evaluates single points most often and this unbatched form is ~2× cheaper per call.
    """
    centre_err, diam_err, _ = _led_terms(params, data, idx, camera, s)
    # r = (model − observation)/σ_i per LED (module docstring "Noise model")
    parts = [
        (centre_err / w.centre_sigma_px[idx, None]).ravel(),
        diam_err / w.diameter_sigma_px[idx],
        *_prior_residuals(params, imu, use_heading, s),
    ]
    return np.concatenate(parts)


def _R_world_cam_batch(params: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """:func:`_R_world_cam` for a batch of parameter vectors (B, 6) → (B, 3, 3)."""
    B = params.shape[0]
    a, th, ph = -params[:, 3], params[:, 4], params[:, 5]
    ca, sa, ct, st, cp, sp = np.cos(a), np.sin(a), np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
    Rz = np.zeros((B, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = ca, -sa, sa, ca, 1.0
    Rx = np.zeros((B, 3, 3))
    Rx[:, 0, 0], Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = 1.0, ct, -st, st, ct
    Ry = np.zeros((B, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = cp, sp, 1.0, -sp, cp
    return Rz @ Rx @ Ry @ camera.R_device_cam


def _residuals_batch(
    params: np.ndarray,
    data: _Data,
    idx: np.ndarray,
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    use_heading: bool,
    s: _Settings,
    w: _Weights,
) -> np.ndarray:
    """Whitened residuals for a batch of parameter vectors (B, 6) → (B, M), in one vectorised pass.

    The model of :func:`_led_terms` (pinhole centres through the linearised lens, disc diameters as in
    :func:`_disc_diameter_px`) plus the IMU priors; batched so the Jacobian costs one call, not six.
    """
    R = _R_world_cam_batch(params, camera)  # (B, 3, 3)
    # p_cam = R_world_camᵀ (P − t), per batch entry: (B, n, 3)
    diff = data.P_world_m[idx][None, :, :] - params[:, None, :3]
    p_c = diff @ R
    z = np.maximum(p_c[:, :, 2], MIN_DEPTH_M)
    xn, yn = p_c[:, :, 0] / z, p_c[:, :, 1] / z
    J_pix = data.J_pix[idx]  # (n, 2, 2)
    dxy = np.stack([xn, yn], axis=2) - data.xy_norm[idx][None]
    centre_err = (J_pix[None] @ dxy[..., None])[..., 0]
    # disc diameters (see _disc_diameter_px), e = rows 0, 1 of R_world_cam
    half = 0.5 * data.D_m[idx][None, :] / z
    e00, e01, e02 = R[:, 0, 0][:, None], R[:, 0, 1][:, None], R[:, 0, 2][:, None]
    e10, e11, e12 = R[:, 1, 0][:, None], R[:, 1, 1][:, None], R[:, 1, 2][:, None]
    N = np.empty(z.shape + (2, 2))
    N[..., 0, 0] = half * (e00 - xn * e02)
    N[..., 0, 1] = half * (e10 - xn * e12)
    N[..., 1, 0] = half * (e01 - yn * e02)
    N[..., 1, 1] = half * (e11 - yn * e12)
    A = J_pix[None] @ N
    a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    det = np.abs(a * d - b * c)
    if data.diameter_model == "area_equivalent":
        d_pred = 2.0 * np.sqrt(det)
    else:
        fro2 = a * a + b * b + c * c + d * d
        d_pred = 2.0 * np.sqrt(0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))))
    parts = [
        (centre_err / w.centre_sigma_px[idx][None, :, None]).reshape(params.shape[0], -1),
        (d_pred * (1.0 + s.diameter_bias) - data.d_px[idx][None, :]) / w.diameter_sigma_px[idx][None, :],
    ]
    if imu is not None:
        parts.append(_wrap_rad(params[:, 4:5] - math.radians(imu.pitch_deg)) / s.tilt_sigma_rad)
        parts.append(_wrap_rad(params[:, 5:6] - math.radians(imu.roll_deg)) / s.tilt_sigma_rad)
        if use_heading and imu.heading_deg is not None:
            parts.append(_wrap_rad(params[:, 3:4] - math.radians(imu.heading_deg)) / s.heading_sigma_rad)
    return np.concatenate(parts, axis=1)


#: forward-difference steps of the Jacobian: 1 µm in position, 1 µrad in angle
_JAC_STEPS = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])


def _jacobian(params, data, idx, camera, imu, use_heading, s, w) -> np.ndarray:
    """Forward-difference Jacobian (M, 6) of the residuals from one batched evaluation of 7 points."""
    batch = np.vstack([params, params + np.diag(_JAC_STEPS)])
    r = _residuals_batch(batch, data, idx, camera, imu, use_heading, s, w)
    return ((r[1:] - r[0]) / _JAC_STEPS[:, None]).T


def _params_from_R_t(
    R_world_cam: np.ndarray, t_world_cam_m: np.ndarray, camera: CameraIntrinsics
) -> np.ndarray:
    # R_world_device = R_world_cam · R_device_camᵀ, then the inverse of Rz(−ψ)Rx(θ)Ry(φ)
    heading, pitch, roll = geometry.attitude_from_R_world_device(R_world_cam @ camera.R_device_cam.T)
    return np.array([*t_world_cam_m, math.radians(heading), math.radians(pitch), math.radians(roll)])


def _start_single(
    data: _Data, i: int, camera: CameraIntrinsics, imu: ImuAttitude, s: _Settings
) -> np.ndarray | str:
    """Closed-form 1-LED start: IMU attitude + bearing + range from the diameter."""
    assert imu.heading_deg is not None
    R = imu.R_world_device() @ camera.R_device_cam
    ray = np.array([data.xy_norm[i, 0], data.xy_norm[i, 1], 1.0])
    b = ray / np.linalg.norm(ray)  # unit bearing in the camera frame
    b_world = R @ b  # docs/physics.md §3.2 step 2: b = R·K⁻¹·[u, v, 1]ᵀ
    if b_world[2] <= 0:
        return f"LED {data.ids[i]} is not above the camera for the IMU attitude (its ray points down)"
    # the diameter model scales as 1/range along a fixed ray: d(r·b) = (1 + bias)·d(b)/r
    #   →  r = (1 + bias)·d(b)/d_observed  (docs/physics.md §3.2 step 4)
    d_unit = float(
        _disc_diameter_px(b[None], R, data.D_m[i : i + 1], data.J_pix[i : i + 1], data.diameter_model)[0]
    )
    r_m = d_unit * (1.0 + s.diameter_bias) / data.d_px[i]
    # docs/physics.md §3.2 step 3: p = p_LED − r·b_world
    t = data.P_world_m[i] - r_m * b_world
    return np.array(
        [*t, math.radians(imu.heading_deg), math.radians(imu.pitch_deg), math.radians(imu.roll_deg)]
    )


def _start_pair(
    data: _Data, i: int, j: int, camera: CameraIntrinsics, imu: ImuAttitude, s: _Settings
) -> list[np.ndarray] | str:
    """Closed-form 2-LED starts with the IMU tilt: height from the baseline length, heading from its direction.

    One start per admissible root of the height quadratic (two only when the LEDs' heights differ),
    the root whose range best matches the apparent diameters first.
    """
    R_level = geometry.rot_x(math.radians(imu.pitch_deg)) @ geometry.rot_y(math.radians(imu.roll_deg))
    R_level = R_level @ camera.R_device_cam  # = Rz(ψ)·R_world_cam: venue axes up to the unknown heading
    w = np.column_stack([data.xy_norm[[i, j]], np.ones(2)]) @ R_level.T  # levelled rays (2, 3)
    if np.any(w[:, 2] <= 1e-6):
        return f"LEDs {data.ids[i]}, {data.ids[j]}: a ray points at or below the horizon for the IMU tilt"
    m = w[:, :2] / w[:, 2:3]  # horizontal offset per metre of height, (2, 2)
    dm = m[1] - m[0]
    if np.linalg.norm(dm) * camera.f_px < MIN_SEPARATION_PX:
        return f"degenerate geometry: LEDs {data.ids[i]} and {data.ids[j]} project to the same pixel"
    P_a, P_b = data.P_world_m[i], data.P_world_m[j]
    L = float(np.hypot(*(P_b[:2] - P_a[:2])))
    if L < 1e-3:
        return f"degenerate geometry: LEDs {data.ids[i]} and {data.ids[j]} share a horizontal position"
    dz = float(P_b[2] - P_a[2])
    # |h_A·(m_B − m_A) + Δz·m_B|² = L²  with h_B = h_A + Δz  →  a h² + b h + c = 0
    a = float(dm @ dm)
    bq = 2.0 * dz * float(dm @ m[1])
    c = dz * dz * float(m[1] @ m[1]) - L * L
    disc = bq * bq - 4 * a * c
    if disc < 0:
        return f"LEDs {data.ids[i]}, {data.ids[j]}: no camera height fits their separation"
    roots = [(-bq + sgn * math.sqrt(disc)) / (2 * a) for sgn in (1.0, -1.0)]
    roots = [h for h in roots if h > MIN_DEPTH_M and h + dz > MIN_DEPTH_M]
    if not roots:
        return f"LEDs {data.ids[i]}, {data.ids[j]}: the fitting camera height puts an LED behind the camera"
    # order the roots by how well their range matches the apparent diameter: r ≈ (1 + b)·f·D/(d/m)
    d_ref = camera.f_px * data.D_m[i] * (1.0 + s.diameter_bias) / (data.d_px[i] / data.mag[i])
    roots.sort(key=lambda h: abs(h * math.sqrt(1 + m[0] @ m[0]) - d_ref))
    if len(roots) == 2 and abs(roots[0] - roots[1]) < 1e-9:
        roots = roots[:1]  # a double root (Δz = 0 gives ±h, only one positive): one start
    starts = []
    for h_a in roots:
        h_b = h_a + dz
        q = h_b * m[1] - h_a * m[0]  # levelled image baseline (m)
        # heading: Rz(−ψ) turns q onto the venue baseline, so −ψ = angle(P_B − P_A) − angle(q)
        psi = -(math.atan2(P_b[1] - P_a[1], P_b[0] - P_a[0]) - math.atan2(q[1], q[0]))
        Rz = geometry.rot_z(-psi)[:2, :2]
        # P_i − t = h_i·(Rz(−ψ) m_i, 1); average the two estimates of t
        t_a = np.array([*(P_a[:2] - h_a * (Rz @ m[0])), P_a[2] - h_a])
        t_b = np.array([*(P_b[:2] - h_b * (Rz @ m[1])), P_b[2] - h_b])
        t = 0.5 * (t_a + t_b)
        starts.append(
            np.array([*t, float(_wrap_rad(psi)), math.radians(imu.pitch_deg), math.radians(imu.roll_deg)])
        )
    return starts


def _start_pnp(data: _Data, idx: np.ndarray, camera: CameraIntrinsics) -> list[np.ndarray]:
    """PnP starts on undistorted normalised centres (K = I), every solution OpenCV offers.

    3 points: all P3P (AP3P) solutions — up to 4; the IMU priors / diameters pick one later, or the
    twin check reports them all. ≥ 4 points: SQPnP (globally optimal) plus both IPPE solutions
    (ceiling LEDs are coplanar; docs/physics.md §3.3).
    """
    obj = data.P_world_m[idx].reshape(-1, 1, 3).astype(np.float64)
    img = data.xy_norm[idx].reshape(-1, 1, 2).astype(np.float64)
    K = np.eye(3)
    rvecs: list[np.ndarray] = []
    tvecs: list[np.ndarray] = []
    calls = (
        [lambda: cv2.solveP3P(obj, img, K, None, flags=cv2.SOLVEPNP_AP3P)]
        if len(idx) == 3
        else [
            lambda: cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)[:3],
            lambda: cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)[:3],
        ]
    )
    for call in calls:
        try:
            count, rs, ts = call()
        except cv2.error:
            continue
        for k in range(int(count)):
            rvecs.append(np.asarray(rs[k], dtype=float).reshape(3))
            tvecs.append(np.asarray(ts[k], dtype=float).reshape(3))
    starts = []
    for rvec, tvec in zip(rvecs, tvecs):
        R_cam_world, _ = cv2.Rodrigues(rvec)
        R_world_cam = R_cam_world.T
        # p_cam = R_cw p_world + t  →  camera centre t_world_cam = −R_cwᵀ t
        t_world_cam = -R_world_cam @ tvec
        if np.all(np.isfinite(t_world_cam)) and np.all(np.isfinite(R_world_cam)):
            starts.append(_params_from_R_t(R_world_cam, t_world_cam, camera))
    return starts


def _refine(params0, data, idx, camera, imu, use_heading, s, w):
    return least_squares(
        _residuals,
        params0,
        jac=_jacobian,
        args=(data, idx, camera, imu, use_heading, s, w),
        method="lm",
        x_scale=np.array([0.1, 0.1, 0.1, 0.01, 0.01, 0.01]),
        # stop once the χ² cost changes by < 1e-4 relative (Δχ² ≈ 1e-4 for χ² of a few: a position
        # change orders of magnitude below the pixel noise), or the step is < 1e-6 of the scaled
        # parameters (≈ 0.1 µm, 0.01 µrad)
        ftol=1e-4,
        xtol=1e-6,
        max_nfev=400,
    )


def _safe_refine(params0, data, idx, camera, imu, use_heading, s, w) -> OptimizeResult | str:
    """:func:`_refine`, or the reason (a string) why it could not run: a start that is not finite, or a
    refinement that raised on non-finite residuals."""
    if not np.all(np.isfinite(params0)):
        return "numerical failure: the closed-form start pose is not finite"
    try:
        with np.errstate(all="ignore"):
            return _refine(params0, data, idx, camera, imu, use_heading, s, w)
    except (ValueError, np.linalg.LinAlgError) as error:
        return f"numerical failure: the pose refinement failed ({error})"


def _fit(
    params0: np.ndarray,
    data: _Data,
    idx: np.ndarray,
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    use_heading: bool,
    s: _Settings,
) -> _Fit | str:
    """Iteratively re-weighted refinement on the LEDs ``idx``: weights at the start, refine, weights at
    the result, … until no centre σ moves by more than 1 % (≤ 3 refinements); or why it failed."""
    w = _weights(params0, data, camera, s)
    params = params0
    for _ in range(_MAX_REWEIGHTS):
        sol = _safe_refine(params, data, idx, camera, imu, use_heading, s, w)
        if isinstance(sol, str):
            return sol
        if sol.status <= 0 or not np.all(np.isfinite(sol.x)) or not np.all(np.isfinite(sol.fun)):
            return f"no convergence ({sol.message})"
        fit = _Fit(sol, w, float(sol.fun @ sol.fun), int(sol.fun.size - sol.x.size))  # sol made with w
        w_new = _weights(sol.x, data, camera, s)
        change = float(np.max(np.abs(w_new.centre_sigma_px[idx] / w.centre_sigma_px[idx] - 1.0)))
        if change <= _REWEIGHT_TOLERANCE:
            break
        params, w = sol.x, w_new
    return fit


def _gate_px(w: _Weights, s: _Settings) -> np.ndarray:
    """Per-LED outlier gate (px, (N,)): k·σ_i, or the fixed ``outlier_threshold_px`` override."""
    if s.outlier_threshold_px is not None:
        return np.full(w.centre_sigma_px.shape, s.outlier_threshold_px)
    return GATE_K * w.centre_sigma_px


def _consensus(params, data, camera, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-LED centre error (px, (N,)), gate (px, (N,)) and inlier mask (error ≤ gate, LED in front)."""
    all_idx = np.arange(len(data.ids))
    centre_err, _, depth = _led_terms(params, data, all_idx, camera, s)
    err_px = np.linalg.norm(centre_err, axis=1)
    err_px = np.where(depth > MIN_DEPTH_M, err_px, np.inf)
    gate = _gate_px(_weights(params, data, camera, s), s)
    return err_px, gate, err_px <= gate


def _msac_cost(params, data, camera, imu, use_heading, s) -> tuple[float, np.ndarray]:
    """Truncated (MSAC) cost of a hypothesis over all LEDs, and its inlier indices.

    Each LED costs its whitened centre + diameter error² (σ's at the hypothesis), capped at what an
    outlier costs, (gate/σ_i)² = k²; so a pose that explains every LED only by breaking the IMU
    priors (a 35° tilt "fitting" a mis-identified LED) loses to one that sets that LED aside.
    """
    all_idx = np.arange(len(data.ids))
    w = _weights(params, data, camera, s)
    centre_err, diam_err, depth = _led_terms(params, data, all_idx, camera, s)
    err_px = np.where(depth > MIN_DEPTH_M, np.linalg.norm(centre_err, axis=1), np.inf)
    per_led = (err_px / w.centre_sigma_px) ** 2 + (diam_err / w.diameter_sigma_px) ** 2
    gate = _gate_px(w, s)
    cap = (gate / w.centre_sigma_px) ** 2
    inlier = err_px <= gate
    per_led = np.where(inlier, np.minimum(per_led, cap), cap)
    prior = np.concatenate([np.zeros(0), *_prior_residuals(params, imu, use_heading, s)])
    return float(per_led.sum() + prior @ prior), np.flatnonzero(inlier)


def _position_covariance(fit: _Fit) -> np.ndarray | None:
    """Position block (3, 3) m² of (JᵀWJ)⁻¹ of a fit, or None when JᵀWJ is not invertible."""
    info = fit.sol.jac.T @ fit.sol.jac
    if not np.all(np.isfinite(info)):
        return None
    cond = np.linalg.cond(info)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        return None
    cov = np.linalg.inv(info)[:3, :3]
    return 0.5 * (cov + cov.T)


def _physical(params: np.ndarray, data: _Data, idx: np.ndarray, camera: CameraIntrinsics) -> bool:
    """Every LED in ``idx`` in front of the camera and above it (the lamps are downward-facing discs)."""
    depth = ((data.P_world_m[idx] - params[:3]) @ _R_world_cam(params, camera))[:, 2]
    height = data.P_world_m[idx, 2] - params[2]
    return bool(np.all(depth > MIN_DEPTH_M) and np.all(height > MIN_DEPTH_M))


def _distinct(a: _Fit, b: _Fit) -> bool:
    """Whether two fits are different solutions: camera centres further apart than the 3-D χ² bound
    in the metric of Σ_a + Σ_b (Mahalanobis distance² > χ²₃ quantile at 1 − exp(−8), ≈ 4.3σ)."""
    cov_a, cov_b = _position_covariance(a), _position_covariance(b)
    if cov_a is None or cov_b is None:
        return False  # an unbounded covariance covers the other pose: not told apart as distinct
    delta = a.sol.x[:3] - b.sol.x[:3]
    try:
        d2 = float(delta @ np.linalg.solve(cov_a + cov_b, delta))
    except np.linalg.LinAlgError:
        return False
    return d2 > chi2_bound(3)


#: a twin start is refined only when its χ² on the LEDs is within this factor of the acceptance bound
#: (refinement only lowers χ², and a rigid P3P/IPPE twin 10× beyond the bound does not reach it)
_TWIN_PRESCREEN = 10.0
#: relative lamp-size σ with which a twin pose is judged to fit (the size prior's σ when that is larger)
AMBIGUITY_SIZE_SIGMA = 0.25
#: starts whose attitude is within this (rad, each angle) of a tried pose and whose centre is within
#: its 4σ region are the same solution
_SAME_ATTITUDE_RAD = math.radians(2.0)


def _twin_starts(
    data: _Data, idx: np.ndarray, camera: CameraIntrinsics, imu: ImuAttitude | None, s: _Settings
) -> list[np.ndarray]:
    """Every closed-form pose of the LEDs ``idx``: both roots of the pair (2 LEDs, IMU tilt), every
    P3P solution (3 LEDs) or SQPnP + both IPPE solutions (≥ 4). (With ≥ 3 LEDs a pair's second root is
    pinned down by the third LED; the twins that survive are PnP's.)"""
    if len(idx) >= 3:
        return _start_pnp(data, idx, camera)
    if len(idx) == 2 and imu is not None:
        pair = _start_pair(data, int(idx[0]), int(idx[1]), camera, imu, s)
        return [] if isinstance(pair, str) else pair
    return []


def _fitting_poses(
    main: _Fit,
    data: _Data,
    idx: np.ndarray,
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    use_heading: bool,
    s: _Settings,
) -> list[_Fit]:
    """Every distinct physical pose that fits the LEDs ``idx`` within the acceptance bound, best first.

    Candidates: ``main`` and each closed-form start of :func:`_twin_starts`, refined on ``idx`` with
    the same priors. A start inside the 4σ region of ``main`` (or of a start already tried) with the
    same attitude (2°) is the same solution and is not refined; nor is one whose χ² exceeds 10× the
    bound. Fits closer than :func:`_distinct` are merged (the lower χ² kept).
    """
    bound = chi2_bound(main.dof)
    cov_main = _position_covariance(main)
    inv_main = None if cov_main is None else np.linalg.pinv(cov_main)
    tried: list[np.ndarray] = [main.sol.x]

    def same(a: np.ndarray, b: np.ndarray) -> bool:
        delta = a[:3] - b[:3]
        close = (
            float(delta @ inv_main @ delta) <= chi2_bound(3)
            if inv_main is not None
            else float(np.linalg.norm(delta)) < 0.01
        )
        return close and bool(np.all(np.abs(_wrap_rad(a[3:] - b[3:])) < _SAME_ATTITUDE_RAD))

    pool = [main]
    for start in _twin_starts(data, idx, camera, imu, s):
        if not np.all(np.isfinite(start)) or any(same(start, other) for other in tried):
            continue
        tried.append(start)
        r0 = _residuals(start, data, idx, camera, imu, use_heading, s, _weights(start, data, camera, s))
        if not np.isfinite(r0 @ r0) or (math.isfinite(bound) and r0 @ r0 > _TWIN_PRESCREEN * bound):
            continue
        fit = _fit(start, data, idx, camera, imu, use_heading, s)
        if not isinstance(fit, str):
            pool.append(fit)
    # a lamp's size is a weak cue (a halo lamp images ~20 % larger than its shade): without an IMU tilt
    # it is all that tells geometric twins apart, so there a twin counts as fitting unless its lamps'
    # sizes are off by far more than that — judged with the size σ widened to AMBIGUITY_SIZE_SIGMA, so a
    # biased size cannot pick one of two twins with confidence (with a tilt prior the twins, ~40° apart in
    # tilt, are told apart by the IMU)
    weak = dataclasses.replace(s, diameter_rel_sigma=max(s.diameter_rel_sigma, AMBIGUITY_SIZE_SIGMA))

    def weak_chi2(f: _Fit) -> float:
        if imu is not None:
            return f.chi2
        r = _residuals(
            f.sol.x, data, idx, camera, imu, use_heading, weak, _weights(f.sol.x, data, camera, weak)
        )
        return float(r @ r)

    good = sorted(
        (
            f
            for f in pool
            if min(f.chi2, weak_chi2(f)) <= chi2_bound(f.dof) and _physical(f.sol.x, data, idx, camera)
        ),
        key=lambda f: f.chi2,
    )
    distinct: list[_Fit] = []
    for fit in good:
        if all(_distinct(fit, other) for other in distinct):
            distinct.append(fit)
    return distinct


def _fail(reason: str, **kw) -> PoseEstimate:
    return PoseEstimate(success=False, method=METHOD, reason=reason, **kw)


def _check_settings(positive: dict[str, float | None], non_negative: dict[str, float]) -> None:
    for group, values in (("positive", positive), ("non-negative", non_negative)):
        for name, value in values.items():
            if value is None and name == "outlier_threshold_px":
                continue
            try:
                number = float(value)  # type: ignore[arg-type]
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name} must be a {group} number") from exc
            if not math.isfinite(number) or number < 0 or (group == "positive" and number == 0):
                raise ValueError(f"{name} must be a {group} finite number, got {value!r}")


def solve_pose(
    observations: Sequence[LedObservation],
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    *,
    pixel_sigma_px: float = 1.0,
    diameter_sigma_px: float = 1.0,
    heading_sigma_deg: float = 3.0,
    tilt_sigma_deg: float = 0.5,
    outlier_threshold_px: float | None = None,
    diameter_model: Literal["major_axis", "area_equivalent"] = "major_axis",
    map_sigma_m: float = 0.01,
    diameter_rel_sigma: float = 0.05,
    diameter_bias: float = 0.0,
) -> PoseEstimate:
    """Camera pose from every decoded LED: pinhole + undistortion, IMU tilt/heading as priors.

    Parameters
    ----------
    observations : sequence of LedObservation, length N ≥ 0
        Decoded LEDs: distorted pixel centre (u, v), apparent diameter px, venue position (3,) m of a
        horizontal, downward-facing disc of diameter ``diameter_m``.
    camera : CameraIntrinsics
        Intrinsics, distortion and camera-in-device rotation.
    imu : ImuAttitude or None
        Gravity tilt (pitch, roll) and, optionally, the magnetic heading (degrees). Needed for N ≤ 2.
    pixel_sigma_px : float
        1-σ noise of an LED centre per image axis (px), > 0.
    diameter_sigma_px : float
        1-σ pixel noise of an apparent diameter (px), > 0.
    heading_sigma_deg, tilt_sigma_deg : float
        1-σ errors of the IMU heading and of pitch/roll (degrees), > 0.
    outlier_threshold_px : float or None
        ``None`` (default): an LED whose centre misses by more than 4 σ_i (its own centre σ, pixel
        noise and map error combined; module docstring "Gates") is set aside as inconsistent with the
        others (N ≥ 3). A number overrides that with a fixed radius in pixels.
    diameter_model : {"major_axis", "area_equivalent"}
        How ``diameter_px`` was measured: the major axis of the fitted ellipse (what
        :mod:`app.algorithms.camera.detect` reports) or √(4·area/π).
    map_sigma_m : float
        1-σ error of each mapped LED centre (m, ≥ 0), default 1 cm; adds f·σ/Z_i px to the centre σ.
    diameter_rel_sigma : float
        Relative 1-σ of an apparent diameter (≥ 0), default 0.05: the lamp size is a weak range prior,
        σ_d,i = √(diameter_sigma_px² + (diameter_rel_sigma·d_i)²).
    diameter_bias : float
        Known relative detector bias of the apparent diameter (|b| < 0.5), default 0: the model
        predicts d·(1 + b).

    Returns
    -------
    PoseEstimate
        ``method="pose"``: camera centre (3,) m, ``R_world_cam`` (3, 3), device ``heading_deg``
        (from the LEDs when N ≥ 2) and ``heading_sigma_deg`` (ψ entry of (Jᵀ W J)⁻¹),
        ``covariance_m2`` (3, 3) position block of (Jᵀ W J)⁻¹, ``residual_px`` RMS pixel reprojection
        error over the LEDs used, ``used_led_ids``, ``rejected`` (id → reason), ``notes`` (e.g. a
        dropped heading prior; also joined into ``reason`` on success, as before).
        ``success=False`` with a reason for: no LED, one LED without a heading, two LEDs without IMU
        tilt, degenerate geometry, an LED behind the camera, no consistent subset, no convergence, a
        fit beyond the χ² bound ("inconsistent"), and — reason starting "ambiguous:" with
        ``candidates_world_m`` — two or more distinct poses that fit equally well.

    Raises
    ------
    ValueError
        On malformed input (wrong types or shapes, NaN/inf, non-positive sigmas or diameters).
    """
    validate_solver_inputs(observations, camera, imu)
    if diameter_model not in DIAMETER_MODELS:
        raise ValueError(f"diameter_model must be one of {DIAMETER_MODELS}, got {diameter_model!r}")
    _check_settings(
        {
            "pixel_sigma_px": pixel_sigma_px,
            "diameter_sigma_px": diameter_sigma_px,
            "heading_sigma_deg": heading_sigma_deg,
            "tilt_sigma_deg": tilt_sigma_deg,
            "outlier_threshold_px": outlier_threshold_px,
        },
        {"map_sigma_m": map_sigma_m, "diameter_rel_sigma": diameter_rel_sigma},
    )
    try:
        bias = float(diameter_bias)
    except (TypeError, ValueError) as exc:
        raise ValueError("diameter_bias must be a number") from exc
    if not (math.isfinite(bias) and abs(bias) < 0.5):
        raise ValueError(
            f"diameter_bias must be a finite relative bias with |b| < 0.5, got {diameter_bias!r}"
        )
    s = _Settings(
        float(pixel_sigma_px),
        float(diameter_sigma_px),
        math.radians(heading_sigma_deg),
        math.radians(tilt_sigma_deg),
        None if outlier_threshold_px is None else float(outlier_threshold_px),
        float(map_sigma_m),
        float(diameter_rel_sigma),
        bias,
    )
    n = len(observations)
    if n == 0:
        return _fail("no decoded LED in the frame")
    with np.errstate(all="ignore"):  # a lens model that overflows is reported just below
        data = _prepare(observations, camera, diameter_model)
    if not (
        np.all(np.isfinite(data.xy_norm))
        and np.all(np.isfinite(data.J_pix))
        and np.all(np.isfinite(data.mag))
    ):
        return _fail(
            "numerical failure: the lens model cannot undistort the LED centres (distortion coefficients "
            "out of any real lens's range?)",
            used_led_ids=data.ids,
        )
    has_heading = imu is not None and imu.heading_deg is not None
    notes: list[str] = []
    rejected: dict[int, str] = {}

    if n == 1:
        if imu is None or not has_heading:
            return _fail("one LED needs the IMU tilt and heading", used_led_ids=data.ids)
        start = _start_single(data, 0, camera, imu, s)
        if isinstance(start, str):
            return _fail(start, used_led_ids=data.ids)
        idx = np.array([0])
        use_heading = True
        params0 = start
    elif n == 2:
        if imu is None:
            return _fail("two LEDs need the IMU tilt (pitch and roll)", used_led_ids=data.ids)
        pair = _start_pair(data, 0, 1, camera, imu, s)
        if isinstance(pair, str):
            return _fail(pair, used_led_ids=data.ids)
        idx = np.array([0, 1])
        use_heading = _heading_consistent(pair[0], imu, notes)
        params0 = pair[0]
    else:
        picked = _best_hypothesis(data, camera, imu, s, notes)
        if isinstance(picked, str):
            return _fail(picked, used_led_ids=data.ids)
        params0, idx, use_heading = picked

    # Gauss–Newton/LM on the whitened reprojection + diameter + IMU-prior residuals. With N ≥ 3:
    # re-derive the consensus at the refined pose, then drop the worst LED while one used LED still
    # misses by more than its gate (keeping at least two).
    def used_ids(ix: np.ndarray) -> tuple[int, ...]:
        return tuple(data.ids[i] for i in ix)

    fit: _Fit | str = "no refinement ran"
    fit_idx = None
    for _ in range(2 * n + 2):
        fit = _fit(params0, data, idx, camera, imu, use_heading, s)
        fit_idx = idx
        if isinstance(fit, str):
            return _fail(fit, used_led_ids=used_ids(idx))
        if n < 3:
            break
        err_px, gate_px, inlier = _consensus(fit.sol.x, data, camera, s)
        new_idx = np.flatnonzero(inlier)
        if len(new_idx) < 2 or np.all(np.isin(new_idx, idx)):
            # no LED to re-admit: drop the worst used one (in σ of its gate) if it is out of tolerance
            worst = idx[int(np.argmax(err_px[idx] / gate_px[idx]))]
            if err_px[worst] <= gate_px[worst] or len(idx) <= 2:
                break
            new_idx = idx[idx != worst]
        if np.array_equal(new_idx, idx):
            break
        idx, params0 = new_idx, fit.sol.x
    assert fit_idx is not None  # set by the loop's first pass (2n + 2 ≥ 4 passes, none exits before it)
    if not np.array_equal(fit_idx, idx):  # the loop ran out after changing the consensus
        fit = _fit(params0, data, idx, camera, imu, use_heading, s)
    if isinstance(fit, str):
        return _fail(fit, used_led_ids=used_ids(idx))

    # no confident twins: every start refined on the same LEDs; ≥ 2 distinct fits → ambiguous
    fits = _fitting_poses(fit, data, idx, camera, imu, use_heading, s)
    if len(fits) >= 2:
        spread_m = max(float(np.linalg.norm(f.sol.x[:3] - fits[0].sol.x[:3])) for f in fits)
        why = (
            "no IMU tilt prior to tell them apart"
            if imu is None
            else "the IMU priors and the lamp sizes do not tell them apart"
        )
        return _fail(
            f"ambiguous: {len(fits)} camera poses up to {spread_m:.2f} m apart fit the {len(idx)} LEDs "
            f"within the noise (χ² {', '.join(f'{f.chi2:.3g}' for f in fits)} ≤ {chi2_bound(fit.dof):.3g}); "
            + why,
            used_led_ids=used_ids(idx),
            candidates_world_m=tuple(f.sol.x[:3].copy() for f in fits),
        )
    if fits:
        fit = fits[0]
    elif fit.chi2 > chi2_bound(fit.dof):
        # goodness of fit: χ² = Σ r² of the whitened residuals (centres, diameters, priors) beyond the
        # χ²(dof) quantile at 1 − exp(−8) means no pose explains the LEDs (e.g. one of two LEDs
        # mis-identified: its separation and its apparent diameters then imply different ranges)
        return _fail(
            f"observations inconsistent with any pose (χ² = {fit.chi2:.3g} > {chi2_bound(fit.dof):.3g} "
            f"for {fit.dof} dof): a mis-identified LED?",
            used_led_ids=used_ids(idx),
        )
    params = fit.sol.x

    _, _, depth = _led_terms(params, data, idx, camera, s)
    if np.any(depth <= MIN_DEPTH_M):
        behind = [data.ids[i] for i, dep in zip(idx, depth) if dep <= MIN_DEPTH_M]
        return _fail(f"LED(s) {behind} behind the camera at the solved pose", used_led_ids=used_ids(idx))
    if n >= 3:
        err_px, gate_px, _ = _consensus(params, data, camera, s)
        for i in range(n):
            if i not in idx:
                rejected[data.ids[i]] = (
                    f"reprojection residual {err_px[i]:.1f} px > gate {gate_px[i]:.1f} px: "
                    "its decoded identity disagrees with the other LEDs' geometry"
                )

    J = fit.sol.jac
    info = J.T @ J  # Jᵀ W J (residuals are already whitened)
    if not np.all(np.isfinite(info)):
        return _fail(
            "numerical failure: the information matrix JᵀWJ at the solved pose is not finite",
            used_led_ids=used_ids(idx),
            rejected=rejected,
        )
    cond = np.linalg.cond(info)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        return _fail(
            f"degenerate geometry: information matrix is singular (condition {cond:.2g})",
            used_led_ids=used_ids(idx),
            rejected=rejected,
        )
    covariance = np.linalg.inv(info)
    cov_pos = 0.5 * (covariance[:3, :3] + covariance[:3, :3].T)
    # heading 1-σ: the ψ diagonal entry of (JᵀWJ)⁻¹ (rad²) — the reported heading is ψ itself
    heading_sigma = math.degrees(math.sqrt(max(float(covariance[3, 3]), 0.0)))

    R_world_cam = _R_world_cam(params, camera)
    t_world_cam_m = params[:3].copy()
    pixels, _ = geometry.project_points(
        data.P_world_m[idx], R_world_cam, t_world_cam_m, camera.K, camera.distortion
    )
    residual_px = float(np.sqrt(np.mean(np.sum((pixels - data.uv_px[idx]) ** 2, axis=1))))
    return PoseEstimate(
        success=True,
        method=METHOD,
        reason="; ".join(notes) if notes else None,
        position_world_m=t_world_cam_m,
        R_world_cam=R_world_cam,
        # device heading via R_world_device = R_world_cam · R_device_camᵀ
        heading_deg=geometry.heading_of_device(R_world_cam @ camera.R_device_cam.T),
        covariance_m2=cov_pos,
        residual_px=residual_px,
        used_led_ids=used_ids(idx),
        rejected=rejected,
        heading_sigma_deg=heading_sigma,
        notes=tuple(notes),
    )


def _heading_consistent(params: np.ndarray, imu: ImuAttitude, notes: list[str]) -> bool:
    """Whether to keep the magnetic heading prior given an LED-derived start (Paper B §2.6, C = 50°)."""
    if imu.heading_deg is None:
        return False
    diff = abs(geometry.angle_diff_deg(math.degrees(params[3]), imu.heading_deg))
    if diff > HEADING_CONSISTENCY_DEG:
        notes.append(
            f"magnetic heading prior dropped: {diff:.0f}° from the LED geometry (> {HEADING_CONSISTENCY_DEG:g}°)"
        )
        return False
    return True


def _best_hypothesis(
    data: _Data, camera: CameraIntrinsics, imu: ImuAttitude | None, s: _Settings, notes: list[str]
) -> tuple[np.ndarray, np.ndarray, bool] | str:
    """Consensus over LED pairs (with IMU tilt) and PnP subsets; returns (start, inlier idx, use_heading)."""
    n = len(data.ids)
    all_idx = np.arange(n)
    starts: list[np.ndarray] = []
    failures: list[str] = []
    if imu is not None:
        for i, j in itertools.combinations(range(n), 2):
            pair = _start_pair(data, i, j, camera, imu, s)
            if isinstance(pair, str):
                failures.append(pair)
            else:
                starts.extend(pair)
    subsets = [all_idx] + ([np.delete(all_idx, k) for k in range(n)] if n >= 4 else [])
    for subset in subsets:
        starts.extend(_start_pnp(data, subset, camera))
    if not starts:
        return "degenerate geometry: no LED pair or subset gives a pose" + (
            f" ({failures[0]})" if failures else ""
        )

    best = None
    for start in starts:
        use_heading = imu is not None and imu.heading_deg is not None
        if use_heading:
            assert imu is not None and imu.heading_deg is not None  # implied by use_heading
            diff = abs(geometry.angle_diff_deg(math.degrees(start[3]), imu.heading_deg))
            use_heading = diff <= HEADING_CONSISTENCY_DEG
        cost, idx = _msac_cost(start, data, camera, imu, use_heading, s)
        if len(idx) < 2:
            continue
        if best is None or cost < best[0]:
            best = (cost, start, idx)
    if best is None:
        return "no two LEDs agree on a pose (every hypothesis leaves fewer than 2 consistent LEDs)"
    _, start, idx = best
    use_heading = _heading_consistent(start, imu, notes) if imu is not None else False
    return start, idx, use_heading


__all__ = [
    "DIAMETER_MODELS",
    "GATE_ALPHA",
    "GATE_K",
    "HEADING_CONSISTENCY_DEG",
    "METHOD",
    "chi2_bound",
    "solve_pose",
]
