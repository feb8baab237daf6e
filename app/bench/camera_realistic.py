"""``vlp bench camera --set realistic``: the camera pipeline on frames as hard as real phone optics.

Our plain simulator is kinder than real optics. This set draws every frame from the realism model of
:func:`app.simulation.camera.realistic_options` / :func:`~app.simulation.camera.realistic_camera`
(peaked diffuser and halo lamps, an ISP tone curve and sharpening, vignetting, off-axis dimming and
uneven lamps, saturation, exposure 30–250 µs, lens distortion known to the solver, JPEG) and adds what
a real venue adds:

* **venues** — Paper A's room (8-bit Manchester ids), a five-lamp 2–4 kHz tone rig with lamps one above
  the other along y, and a nine-lamp 1–9 kHz tone hall; phones anywhere in the room, 0.6–2.6 m below the
  ceiling, any heading, tilted 0–10°, so lamps are cut by the frame edge and stacked along the readout;
* **cameras** — Paper A's 8 MP front camera, a 1080p video camera, and a 38 MP main camera (1 in 10);
* **a surveyed map, not the truth** — every :data:`VENUE_BATCH` frames a new installation: each LED's map
  position is off by N(0, :data:`MAP_SIGMA_M`) per axis, and the physical lampshades differ from the
  map's diameter by a common factor U(1 − :data:`LAMP_SIZE_BIAS`, 1 + :data:`LAMP_SIZE_BIAS`) and a
  per-lamp N(0, 1 %); the installation's lamp type (flat, diffuser, halo) is drawn once for all its lamps;
* **calibration as a user does it** — an installation starts with the venue's default ``lamp_size_bias``
  (0, σ 10 %); once :data:`CALIBRATION_FIXES` of our fixes from ≥ 2 LEDs have noted their measured apparent /
  lampshade size ratio, the venue states their median − 1 (σ 5 %) for the rest of the installation's frames (the
  README's onboarding step; halo lamps image ~20 % larger than their shade);
* **IMU** — heading σ 2.5°, tilt σ 0.5°; one frame in five has no IMU at all (then three lamps can fit
  two poses: the pipeline must answer "ambiguous", not a confident twin).

Measured per lamp (fully in view, matched to its truth): beacon identified / wrong / missed for each
decoder that reads the venue's scheme (``robust`` and Luxapose's ``fft`` on tones, ``robust``, Paper A's
``fwr`` and ``classic`` on Manchester ids), with the number of tone periods inside the lamp, the
lamp's distance and the exposure in units of the beacon's shortest feature (a tone's period, a Manchester
slot): the groups "exposure ≤ ½ period" / "≤ 1 slot" are the lamps whose stripes survive the row's
integration window, which a user controls by fixing a short exposure. Per frame: the fix of the whole pipeline (``pose`` with ``robust``; Paper A's
``dual`` with ``fwr``) — error, ``accuracy_m`` coverage (true horizontal error ≤ the reported 95 %
radius) and confident wrong fixes (error > 3 × ``accuracy_m`` and > 5 cm). Timing: detect + decode +
solve on realistic 1080p raw frames, and a 33 MP JPEG against its own JPEG decode time, one core.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from app.algorithms import geometry
from app.algorithms.beacons import manchester
from app.algorithms.camera.detect import detect_lamps
from app.algorithms.camera.frames import decode_frame
from app.algorithms.camera.pipeline import (
    DECODER_SCHEMES,
    CameraSpec,
    Decoder,
    ImuReading,
    decode_blob,
    locate_from_frame,
    longest_dark_rows,
    prepare_frame,
)
from app.algorithms.venue import VenueSnapshot
from app.bench.report import fmt, summarize, table
from app.simulation.camera import (
    CameraModel,
    SimLed,
    SimOptions,
    hd_camera,
    paper_a_front_camera,
    phone_main_camera_41mp,
    realistic_camera,
    realistic_options,
    simulate_frame,
)
from app.simulation.scenes import Scene, paper_a_room, scene_leds, scene_snapshot, tone_hall, tone_rig

#: 1-σ error of a surveyed LED position per axis (m): a careful tape-and-laser survey
MAP_SIGMA_M = 0.01
#: an installation's lampshades differ from the map's diameter by up to this fraction (common factor)
LAMP_SIZE_BIAS = 0.03
#: per-lamp spread of the lampshade diameter (fraction)
LAMP_SIZE_SPREAD = 0.01
#: frames per drawn installation (map errors, lamp type, size bias)
VENUE_BATCH = 10
#: ≥ 2-LED fixes whose size-ratio notes calibrate an installation's lamp_size_bias
CALIBRATION_FIXES = 3
#: the lamp-size σ a calibrated installation states (the per-lamp-type spread about its own bias)
CALIBRATED_SIZE_SIGMA = 0.05
#: fraction of frames sent without any IMU reading
NO_IMU_FRACTION = 0.2
HEADING_SIGMA_DEG = 2.5
TILT_SIGMA_DEG = 0.5
#: a fix more than this many times its accuracy_m off (and > CONFIDENT_WRONG_M) is a confident wrong fix
CONFIDENT_FACTOR = 3.0
CONFIDENT_WRONG_M = 0.05
SCENES: tuple[tuple[str, Callable[[], Scene]], ...] = (
    ("Paper A room, manchester ids", paper_a_room),
    ("tone rig, 2–4 kHz", tone_rig),
    ("tone hall, 1–9 kHz", tone_hall),
)
#: (name, factory, probability)
CAMERAS: tuple[tuple[str, Callable[[], CameraModel], float], ...] = (
    ("8 MP front", paper_a_front_camera, 0.45),
    ("1080p", hd_camera, 0.45),
    ("38 MP main", phone_main_camera_41mp, 0.10),
)
#: end-to-end runs per frame: (label, decoder, solver)
PIPELINES: tuple[tuple[str, Decoder, str], ...] = (("ours: robust + pose", "robust", "pose"),
                                                    ("Paper A: fwr + dual", "fwr", "dual"),
                                                    ("Luxapose-style: fft + pose", "fft", "pose"))  # fmt: skip


@dataclass(frozen=True)
class RealisticConfig:
    frames_per_scene: int = 150
    timing_frames: int = 10
    seed: int = 20261221


REALISTIC_SMOKE = RealisticConfig(frames_per_scene=3, timing_frames=1)


@dataclass(frozen=True)
class Installation:
    """One drawn installation of a scene: the truth the simulator renders and the map the pipeline gets."""

    sim_leds: tuple[SimLed, ...]
    venue: VenueSnapshot
    lamp_profile: str


def draw_installation(scene: Scene, rng: np.random.Generator) -> Installation:
    """Map errors, the lampshades' size bias and the lamp type of one installation of ``scene``."""
    sim_leds, _ = scene_leds(scene)
    snapshot = scene_snapshot(scene)
    bias = rng.uniform(-LAMP_SIZE_BIAS, LAMP_SIZE_BIAS)
    pick = rng.uniform()
    profile = "diffuser" if pick < 0.6 else ("halo" if pick < 0.8 else "flat")
    physical = [
        dataclasses.replace(led, diameter_m=led.diameter_m * (1.0 + bias + rng.normal(0.0, LAMP_SIZE_SPREAD)))
        for led in sim_leds
    ]
    surveyed = tuple(
        dataclasses.replace(
            led,
            x_m=led.x_m + rng.normal(0.0, MAP_SIGMA_M),
            y_m=led.y_m + rng.normal(0.0, MAP_SIGMA_M),
            z_m=led.z_m + rng.normal(0.0, MAP_SIGMA_M),
        )
        for led in snapshot.leds
    )
    venue = dataclasses.replace(snapshot, leds=surveyed, map_sigma_m=MAP_SIGMA_M)
    return Installation(tuple(physical), venue, profile)


def _pick_camera(rng: np.random.Generator) -> tuple[str, CameraModel]:
    weights = np.array([w for _, _, w in CAMERAS])
    index = int(rng.choice(len(CAMERAS), p=weights / weights.sum()))
    name, factory, _ = CAMERAS[index]
    return name, realistic_camera(factory(), rng)


def camera_spec(camera: CameraModel) -> CameraSpec:
    """The pipeline's description of a simulated front camera (distortion included: it is calibrated)."""
    return CameraSpec(
        width_px=camera.width_px, height_px=camera.height_px, fx_px=float(camera.K[0, 0]),
        fy_px=float(camera.K[1, 1]), cx_px=float(camera.K[0, 2]), cy_px=float(camera.K[1, 2]),
        distortion=tuple(float(c) for c in camera.distortion), row_time_s=camera.row_time_s,
        exposure_s=camera.exposure_s, R_device_cam=tuple(tuple(r) for r in geometry.R_DEVICE_FRONT_CAMERA),
    )  # fmt: skip


@dataclass(frozen=True)
class DrawnFrame:
    image: np.ndarray
    camera_name: str
    camera: CameraModel
    position_m: np.ndarray
    imu: ImuReading | None
    truths: tuple[Any, ...]
    options: SimOptions


def draw_frame(scene: Scene, installation: Installation, rng: np.random.Generator) -> DrawnFrame:
    """One realistic frame of ``installation`` from a random pose below its ceiling."""
    camera_name, camera = _pick_camera(rng)
    options = dataclasses.replace(realistic_options(rng), lamp_profile=installation.lamp_profile)
    position = np.array([
        rng.uniform(0.3, scene.size_x_m - 0.3), rng.uniform(0.3, scene.size_y_m - 0.3),
        scene.size_z_m - rng.uniform(0.6, min(2.6, scene.size_z_m - 0.1)),
    ])  # fmt: skip
    heading = rng.uniform(0.0, 360.0)
    tilt, direction = rng.uniform(0.0, 10.0), rng.uniform(0.0, 2 * math.pi)
    pitch, roll = tilt * math.cos(direction), tilt * math.sin(direction)
    R_world_cam = geometry.R_world_front_camera(heading, pitch, roll)
    frame = simulate_frame(camera, installation.sim_leds, R_world_cam, position, options=options, rng=rng)
    imu = None
    if rng.uniform() >= NO_IMU_FRACTION:
        venue_heading = geometry.wrap_deg(heading + rng.normal(0.0, HEADING_SIGMA_DEG))
        imu = ImuReading(
            heading_deg=geometry.compass_from_venue_heading(venue_heading, scene.y_axis_azimuth_deg),
            pitch_deg=pitch + rng.normal(0.0, TILT_SIGMA_DEG),
            roll_deg=roll + rng.normal(0.0, TILT_SIGMA_DEG),
        )
    return DrawnFrame(frame.image, camera_name, camera, position, imu, frame.leds, options)


def _lamp_records(drawn: DrawnFrame, venue: VenueSnapshot) -> list[dict[str, Any]]:
    """Per fully visible lamp: which decoders identified it (correct / wrong / missed), periods, distance."""
    spec = camera_spec(drawn.camera)
    prepared, _, row_time_s, _ = prepare_frame(drawn.image, spec)
    codebook = [led.beacon for led in venue.leds if led.beacon is not None]
    detection = detect_lamps(prepared, max_dark_rows=longest_dark_rows(codebook, row_time_s))
    schemes = {scheme for scheme, _ in codebook}
    decoders = [d for d, readable in DECODER_SCHEMES.items() if schemes & set(readable)]
    records = []
    for truth in drawn.truths:
        if not truth.fully_inside:
            continue
        near = [
            b for b in detection.lamps
            if math.hypot(b.centre_u_px - truth.rendered_centre_px[0], b.centre_v_px - truth.rendered_centre_px[1])
            < 0.5 * truth.diameter_px
        ]  # fmt: skip
        record: dict[str, Any] = {
            "scheme": truth.beacon_scheme,
            "distance_m": float(truth.depth_m),
            "detected": bool(near),
            "periods": (
                float(truth.bbox[3] * row_time_s * truth.beacon_value)
                if truth.beacon_scheme == "tone"
                else None
            ),
            # the exposure in units of the beacon's shortest feature: a tone's period, a Manchester slot.
            # A row integrates the light over its exposure, so a longer window averages the stripes away
            # (a tone's fundamental vanishes at one full period; a saturated lamp loses single dark slots)
            "exposure_units": float(
                (spec.exposure_s or 0.0) * truth.beacon_value
                if truth.beacon_scheme == "tone"
                else (spec.exposure_s or 0.0) / manchester.DEFAULT_SLOT_TIME_S
            ),
        }
        for decoder in decoders:
            outcome = "missed"
            if near:
                reading = decode_blob(near[0], decoder, row_time_s=row_time_s, exposure_s=spec.exposure_s,
                                      codebook=codebook)  # fmt: skip
                if reading.value is not None:
                    right = (reading.scheme, reading.value) == (truth.beacon_scheme, truth.beacon_value)
                    outcome = "ok" if right else "wrong"
            record[decoder] = outcome
        records.append(record)
    return records


def _fix_records(drawn: DrawnFrame, venue: VenueSnapshot) -> dict[str, Any]:
    spec = camera_spec(drawn.camera)
    schemes = {led.beacon_scheme for led in venue.leds}
    out: dict[str, Any] = {
        "imu": drawn.imu is not None,
        "visible": sum(t.visible for t in drawn.truths),
        "camera": drawn.camera_name,
    }
    for label, decoder, solver in PIPELINES:
        if not schemes & set(DECODER_SCHEMES[decoder]):
            continue
        fix = locate_from_frame(drawn.image, spec, venue, drawn.imu, decoder=decoder, solver=solver)  # type: ignore[arg-type]
        used = sum(led.used for led in fix.leds)
        entry: dict[str, Any] = {"used": used, "reason": fix.no_fix_reason, "size_ratio": _size_ratio(fix.notes),
                                 "calibrated": venue.lamp_size_bias != 0.0}  # fmt: skip
        if fix.position_m is not None:
            error = np.asarray(fix.position_m) - drawn.position_m
            entry.update(
                xy_m=float(math.hypot(error[0], error[1])), xyz_m=float(np.linalg.norm(error)),
                accuracy_m=fix.accuracy_m, method=fix.method, crlb_m=fix.crlb_m,
            )  # fmt: skip
        out[label] = entry
    return out


def _size_ratio(notes: tuple[str, ...]) -> float | None:
    """The apparent / lampshade size ratio a ≥ 2-LED fix noted (app.algorithms.camera.pipeline), or None."""
    for note in notes:
        if note.startswith("apparent lamp size"):
            return float(note.split("= ", 1)[1].split()[0])
    return None


def bench_realistic(config: RealisticConfig, rng: np.random.Generator) -> dict[str, Any]:
    """Decode and positioning on realistic frames of every scene (module docstring)."""
    sections = []
    for scene_name, factory in SCENES:
        scene = factory()
        lamps: list[dict[str, Any]] = []
        fixes: list[dict[str, Any]] = []
        installation = draw_installation(scene, rng)
        ratios: list[float] = []
        for index in range(config.frames_per_scene):
            if index and index % VENUE_BATCH == 0:
                installation = draw_installation(scene, rng)
                ratios = []
            drawn = draw_frame(scene, installation, rng)
            lamps.extend(_lamp_records(drawn, installation.venue))
            fixes.append(_fix_records(drawn, installation.venue))
            ratio = fixes[-1][PIPELINES[0][0]].get("size_ratio")
            if ratio is not None and installation.venue.lamp_size_bias == 0.0:
                ratios.append(ratio)
                if len(ratios) >= CALIBRATION_FIXES:  # the venue states the size bias its fixes measured
                    venue = dataclasses.replace(
                        installation.venue,
                        lamp_size_bias=float(np.median(ratios)) - 1.0,
                        lamp_size_sigma_rel=CALIBRATED_SIZE_SIGMA,
                    )
                    installation = dataclasses.replace(installation, venue=venue)
        sections.append({"scene": scene_name, "decode": _decode_summary(lamps), "fixes": _fix_summary(fixes),
                         "frames": config.frames_per_scene})  # fmt: skip
    return {"scenes": sections, "timing": bench_realistic_timing(config, rng)}


def _decode_summary(lamps: list[dict[str, Any]]) -> list[dict[str, Any]]:
    if not lamps:
        return []
    decoders = [d for d in DECODER_SCHEMES if d in lamps[0]]
    groups: list[tuple[str, Callable[[dict[str, Any]], bool]]] = [("all lamps in full view", lambda r: True)]
    if lamps[0]["scheme"] == "tone":
        groups.append(("≥ 1.5 periods in the lamp", lambda r: (r["periods"] or 0.0) >= 1.5))
        groups.append(("≥ 1.5 periods, exposure ≤ ½ period",
                       lambda r: (r["periods"] or 0.0) >= 1.5 and r["exposure_units"] <= 0.5))  # fmt: skip
    else:
        groups += [("≤ 1.5 m", lambda r: r["distance_m"] <= 1.5), ("≤ 2 m", lambda r: r["distance_m"] <= 2.0),
                   ("≤ 2 m, exposure ≤ 1 slot", lambda r: r["distance_m"] <= 2.0 and r["exposure_units"] <= 1.0)]  # fmt: skip
    rows = []
    for name, keep in groups:
        chosen = [r for r in lamps if keep(r)]
        row: dict[str, Any] = {
            "group": name,
            "lamps": len(chosen),
            "detected": sum(r["detected"] for r in chosen),
        }
        for d in decoders:
            row[f"{d}_rate"] = sum(r[d] == "ok" for r in chosen) / len(chosen) if chosen else None
            row[f"{d}_wrong"] = sum(r[d] == "wrong" for r in chosen)
        rows.append(row)
    return rows


def _fix_summary(fixes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    labels = [label for label, _, _ in PIPELINES if any(label in f for f in fixes)]
    groups: list[tuple[str, Callable[[dict[str, Any], dict[str, Any]], bool]]] = [
        ("1 LED used", lambda f, e: e["used"] == 1),
        ("1 LED, venue's lamp size calibrated", lambda f, e: e["used"] == 1 and e["calibrated"]),
        ("≥ 2 LEDs used", lambda f, e: e["used"] >= 2),
        ("no IMU", lambda f, e: not f["imu"]),
        ("all frames with a lamp in view", lambda f, e: f["visible"] > 0),
    ]
    for label in labels:
        for group, keep in groups:
            chosen = [f[label] for f in fixes if label in f and keep(f, f[label])]
            fixed = [e for e in chosen if "xyz_m" in e]
            with_accuracy = [e for e in fixed if e.get("accuracy_m")]
            ratios = [e["xy_m"] / e["accuracy_m"] for e in with_accuracy]
            confident_wrong = sum(
                r > CONFIDENT_FACTOR and e["xy_m"] > CONFIDENT_WRONG_M for r, e in zip(ratios, with_accuracy)
            )
            bounded = [e for e in fixed if e.get("crlb_m")]
            # RMS over the fixes of (3-D error / that fix's Cramér–Rao bound) — 1.0 for an efficient solver whose
            # noise model is right; above 1 the stated covariance is too optimistic or the solver inefficient. Per fix, because the bounds of one group differ by 100×
            # (a frame without an IMU, two lamps close together): a pooled RMS would be one frame's
            efficiency = (
                math.sqrt(np.mean([(e["xyz_m"] / e["crlb_m"]) ** 2 for e in bounded])) if bounded else None
            )
            rows.append({
                "pipeline": label, "group": group, "frames": len(chosen),
                "crlb_m": summarize([e["crlb_m"] for e in bounded]), "rms_over_crlb": efficiency,
                "fix_rate": len(fixed) / len(chosen) if chosen else None,
                "ambiguous": sum(bool(e["reason"] and e["reason"].startswith("ambiguous")) for e in chosen),
                "xyz_m": summarize([e["xyz_m"] for e in fixed]), "xy_m": summarize([e["xy_m"] for e in fixed]),
                "coverage": sum(r <= 1.0 for r in ratios) / len(ratios) if ratios else None,
                "worst_ratio": max(ratios) if ratios else None, "confident_wrong": confident_wrong,
            })  # fmt: skip
    return rows


def _33mp_camera() -> CameraModel:
    """A 33 MP (6656×4992) sensor: the 38 MP main camera's optics, cropped."""
    base = phone_main_camera_41mp()
    width, height = 6656, 4992
    K = base.K.copy()
    K[0, 2], K[1, 2] = (width - 1) / 2.0, (height - 1) / 2.0
    return dataclasses.replace(base, width_px=width, height_px=height, K=K, name="33 MP main camera")


def bench_realistic_timing(config: RealisticConfig, rng: np.random.Generator) -> dict[str, Any]:
    """Whole pipeline per realistic frame on one core: 1080p raw, and a 33 MP JPEG vs its JPEG decode."""
    cv2.setNumThreads(1)
    scene = paper_a_room()
    rows = []
    for name, factory, encoding in (("1080p", hd_camera, "raw"), ("33 MP", _33mp_camera, "jpeg")):
        pipeline_ms, decode_ms = [], []
        for _ in range(config.timing_frames):
            installation = draw_installation(scene, rng)
            camera = realistic_camera(factory(), rng)
            options = dataclasses.replace(realistic_options(rng), jpeg_quality=None,
                                          lamp_profile=installation.lamp_profile)  # fmt: skip
            position = np.array(
                [rng.uniform(1.0, 2.2), rng.uniform(1.0, 2.0), scene.size_z_m - rng.uniform(1.2, 1.8)]
            )
            heading_deg = rng.uniform(0.0, 360.0)
            R_world_cam = geometry.R_world_front_camera(heading_deg, 2.0, -1.0)
            frame = simulate_frame(
                camera, installation.sim_leds, R_world_cam, position, options=options, rng=rng
            )
            # a full IMU reading, so that one-LED frames are solved too (the solve is part of the figure)
            imu = ImuReading(
                heading_deg=geometry.compass_from_venue_heading(heading_deg, scene.y_axis_azimuth_deg),
                pitch_deg=2.0, roll_deg=-1.0,
            )  # fmt: skip
            spec = camera_spec(camera)
            jpeg = b""
            if encoding == "jpeg":
                ok, buffer = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 92])
                assert ok
                jpeg = buffer.tobytes()
            for _ in range(3):  # repeat: the median of three takes out the machine's noise
                start = time.perf_counter()
                grey = frame.image if encoding == "raw" else decode_frame(jpeg, max_pixels=10**9).grey
                decoded = time.perf_counter()
                locate_from_frame(grey, spec, installation.venue, imu)
                end = time.perf_counter()
                decode_ms.append((decoded - start) * 1000.0)
                pipeline_ms.append((end - decoded) * 1000.0)
        rows.append({"resolution": name, "input": encoding, "pipeline_ms": summarize(pipeline_ms),
                     "image_decode_ms": summarize(decode_ms)})  # fmt: skip
    return {"rows": rows}


def render_realistic(section: dict[str, Any]) -> str:
    parts = []
    for scene in section["scenes"]:
        if scene["decode"]:
            decoders = [k[: -len("_rate")] for k in scene["decode"][0] if k.endswith("_rate")]
            rows = [
                [r["group"], r["lamps"], r["detected"], *(fmt(r[f"{d}_rate"], 100, 1) + " %" for d in decoders),
                 *(r[f"{d}_wrong"] for d in decoders)]
                for r in scene["decode"]
            ]  # fmt: skip
            parts.append(table(
                f"r. Realistic set — beacons identified, {scene['scene']} ({scene['frames']} frames)",
                ["lamps", "n", "detected", *decoders, *(f"{d} wrong id" for d in decoders)], rows,
            ))  # fmt: skip
        rows = [
            [r["pipeline"], r["group"], r["frames"], fmt(r["fix_rate"], 100, 0) + " %", r["ambiguous"],
             fmt(r["xyz_m"]["mean"], 100), fmt(r["xyz_m"]["median"], 100), fmt(r["xy_m"]["p95"], 100),
             fmt(r["coverage"], 100, 0) + " %", fmt(r["worst_ratio"], 1, 1), r["confident_wrong"],
             fmt((r.get("crlb_m") or {}).get("median"), 100), fmt(r.get("rms_over_crlb"), 1)]
            for r in scene["fixes"]
        ]  # fmt: skip
        parts.append(table(
            f"r. Realistic set — fixes, {scene['scene']} (errors in cm; coverage = share with xy error ≤ accuracy_m; "
            "CRLB = the pose solver's Cramér–Rao bound on the 3-D RMS error at each fix)",
            ["pipeline", "frames", "n", "fix rate", "ambiguous", "xyz mean", "xyz median", "xy 95 %", "coverage",
             "worst err/acc", "confident wrong", "CRLB median", "RMS err/CRLB"], rows,
        ))  # fmt: skip
    rows = [
        [r["resolution"], r["input"], fmt(r["pipeline_ms"]["median"]), fmt(r["pipeline_ms"]["p95"]),
         fmt(r["image_decode_ms"]["median"]) if r["input"] == "jpeg" else "—"]
        for r in section["timing"]["rows"]
    ]  # fmt: skip
    parts.append(table(
        "r. Realistic set — detect + decode + solve per frame, one core, ms",
        ["resolution", "input", "pipeline median", "pipeline p95", "JPEG decode median"], rows,
    ))  # fmt: skip
    return "\n".join(parts)
