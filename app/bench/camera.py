"""``vlp bench camera``: every camera decoder and solver side by side on the same simulated frames.

Scene: Paper A's room (3.2 × 3.0 × 2.65 m, 9 LEDs Ø 20 cm, 8-bit Manchester beacons, 80 µs slots);
receiver: the Pixel front camera of :func:`app.simulation.camera.paper_a_front_camera` (phone lying
face up, front camera looking at the ceiling), simulator defaults of :class:`SimOptions` (optical blur
σ 1 px, bloom, ambient 20 DN, saturating LED, Poisson–Gaussian noise).

a. **Decode rate vs distance** (Paper A fig. 11): camera-to-ceiling distance 0.5–2.65 m, the phone under
   LED 5 (lateral offset ≤ 0.25·distance), moving (0.2–0.8 m/s in a random horizontal direction, yaw rate
   up to 0.5 rad/s), tilt ≤ 5°. A frame counts as decoded when the lamp of LED 5 is found and its id read
   correctly; a wrong id is counted separately.
b. **Positioning error** (Paper A fig. 14): random poses anywhere in the room, 0.5–2.0 m below the
   ceiling, heading uniform, tilt uniform 0–10° in a random direction, static; IMU noise heading σ 2.5°,
   tilt σ 0.5°. Every solver gets the same robust-decoded LEDs of the same frames.
c. **Time per frame** — detect + decode + solve (and image decoding for JPEG) on one core, at 1920×1080
   and 3264×2448, and end-to-end HTTP latency against a local server for 1 and 8 concurrent clients.
"""

from __future__ import annotations

import json
import math
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.algorithms import geometry
from app.algorithms.camera.detect import detect_leds
from app.algorithms.camera.frames import decode_frame
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.pipeline import (
    Decoder,
    Solver,
    decode_blob,
    detect_and_match,
    run_on_prepared_frame,
    solve_matched,
)
from app.bench import camera_realistic
from app.bench.report import finish_run, fmt, machine_facts, summarize, table
from app.simulation.camera import (
    CameraModel,
    SimOptions,
    hd_camera,
    paper_a_front_camera,
    simulate_frame,
)
from app.simulation.scenes import paper_a_room, scene_leds

DECODERS: tuple[Decoder, ...] = ("robust", "fwr", "classic")
SOLVERS: tuple[Solver, ...] = ("pose", "dual", "dual_legacy", "single")
DISTANCES_M = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.65)
TARGET_LED = 5
#: the plain simulator's LED map is exact: the venue states a 1 mm map accuracy (its smallest plausible
#: survey) to the pose solver, as a venue states its own ``map_sigma_m``
EXACT_MAP = {"map_sigma_m": 0.001}
HEADING_SIGMA_DEG = 2.5
TILT_SIGMA_DEG = 0.5


@dataclass(frozen=True)
class BenchConfig:
    frames_per_distance: int = 50
    poses: int = 300
    timing_frames: int = 20
    http_requests_per_client: int = 10
    seed: int = 20221019
    http: bool = True


SMOKE = BenchConfig(frames_per_distance=2, poses=6, timing_frames=2, http_requests_per_client=1)


def intrinsics_of(camera: CameraModel) -> CameraIntrinsics:
    return CameraIntrinsics(
        K=camera.K, distortion=camera.distortion, width_px=camera.width_px, height_px=camera.height_px,
        R_device_cam=geometry.R_DEVICE_FRONT_CAMERA,
    )  # fmt: skip


def _random_tilt(rng: np.random.Generator, max_tilt_deg: float) -> tuple[float, float]:
    magnitude = rng.uniform(0.0, max_tilt_deg)
    direction = rng.uniform(0.0, 2 * math.pi)
    return magnitude * math.cos(direction), magnitude * math.sin(direction)


def _noisy_imu(rng: np.random.Generator, heading: float, pitch: float, roll: float) -> ImuAttitude:
    return ImuAttitude(
        heading_deg=geometry.wrap_deg(heading + rng.normal(0.0, HEADING_SIGMA_DEG)),
        pitch_deg=pitch + rng.normal(0.0, TILT_SIGMA_DEG),
        roll_deg=roll + rng.normal(0.0, TILT_SIGMA_DEG),
    )


# --- a. decode rate vs distance -----------------------------------------------------------------


def bench_decode_rate(config: BenchConfig, rng: np.random.Generator) -> dict[str, Any]:
    scene = paper_a_room()
    sim_leds, map_leds = scene_leds(scene)
    camera = paper_a_front_camera()
    target = sim_leds[TARGET_LED - 1]
    codebook = [m.beacon for m in map_leds if m.beacon is not None]
    rows = []
    for distance in DISTANCES_M:
        counts = {d: {"ok": 0, "wrong": 0} for d in DECODERS}
        detected = 0
        for _ in range(config.frames_per_distance):
            offset = rng.uniform(-0.25, 0.25, size=2) * distance
            position = np.array([target.position_world_m[0] + offset[0], target.position_world_m[1] + offset[1],
                                 scene.size_z_m - distance])  # fmt: skip
            heading = rng.uniform(0, 360)
            pitch, roll = _random_tilt(rng, 5.0)
            R_world_cam = geometry.R_world_front_camera(heading, pitch, roll)
            speed = rng.uniform(0.2, 0.8)
            direction = rng.uniform(0, 2 * math.pi)
            options = SimOptions(
                camera_velocity_world_m_s=(speed * math.cos(direction), speed * math.sin(direction), 0.0),
                camera_angular_velocity_cam_rad_s=(0.0, 0.0, rng.uniform(-0.5, 0.5)),
            )
            frame = simulate_frame(camera, sim_leds, R_world_cam, position, options=options, rng=rng)
            truth = frame.truth(target.led_id)
            if not truth.visible:
                continue
            blobs = detect_leds(frame.image)
            blob = _blob_at(blobs, truth.rendered_centre_px, truth.diameter_px)
            if blob is None:
                continue
            detected += 1
            for decoder in DECODERS:
                reading = decode_blob(
                    blob,
                    decoder,
                    row_time_s=camera.row_time_s,
                    exposure_s=camera.exposure_s,
                    codebook=codebook,
                )
                if reading.value is None:
                    continue
                correct = reading.scheme == target.beacon_scheme and reading.value == target.beacon_value
                counts[decoder]["ok" if correct else "wrong"] += 1
        n = config.frames_per_distance
        rows.append(
            {
                "distance_m": distance,
                "frames": n,
                "lamp_detected": detected,
                **{f"{d}_rate": counts[d]["ok"] / n for d in DECODERS},
                **{f"{d}_wrong": counts[d]["wrong"] for d in DECODERS},
            }
        )
    return {"rows": rows}


def _blob_at(blobs: Sequence[Any], centre_px: np.ndarray, diameter_px: float) -> Any:
    best, best_distance = None, max(diameter_px / 2.0, 4.0)
    for blob in blobs:
        d = math.hypot(blob.centre_u_px - centre_px[0], blob.centre_v_px - centre_px[1])
        if d < best_distance:
            best, best_distance = blob, d
    return best


# --- b. positioning error ------------------------------------------------------------------------


def bench_positioning(config: BenchConfig, rng: np.random.Generator) -> dict[str, Any]:
    scene = paper_a_room()
    sim_leds, map_leds = scene_leds(scene)
    camera = paper_a_front_camera()
    intrinsics = intrinsics_of(camera)
    records: list[dict[str, Any]] = []
    no_led_in_view = 0
    for _ in range(config.poses):
        position = np.array(
            [rng.uniform(0.3, 2.9), rng.uniform(0.3, 2.7), scene.size_z_m - rng.uniform(0.5, 2.0)]
        )
        heading = rng.uniform(0, 360)
        pitch, roll = _random_tilt(rng, 10.0)
        R_world_cam = geometry.R_world_front_camera(heading, pitch, roll)
        frame = simulate_frame(camera, sim_leds, R_world_cam, position, options=SimOptions(), rng=rng)
        if not frame.visible_leds:
            no_led_in_view += 1
            continue
        imu = _noisy_imu(rng, heading, pitch, roll)
        matched = detect_and_match(
            frame.image, camera.row_time_s, camera.exposure_s, map_leds, decoder="robust"
        )
        record: dict[str, Any] = {
            "tilt_deg": math.hypot(pitch, roll),
            "visible": len(frame.visible_leds),
            "decoded": len(matched.candidates),
        }
        for solver in SOLVERS:
            estimate = solve_matched(
                matched, intrinsics, imu, solver, EXACT_MAP if solver == "pose" else None
            )
            if estimate.success and estimate.position_world_m is not None:
                error = np.asarray(estimate.position_world_m) - position
                record[solver] = {
                    "xy": float(np.hypot(error[0], error[1])),
                    "xyz": float(np.linalg.norm(error)),
                }
            else:
                record[solver] = None
        records.append(record)

    def group(name: str, predicate: Any) -> dict[str, Any]:
        chosen = [r for r in records if predicate(r)]
        out: dict[str, Any] = {"frames": len(chosen)}
        for solver in SOLVERS:
            fixes = [r[solver] for r in chosen if r[solver] is not None]
            out[solver] = {
                "fix_rate": len(fixes) / len(chosen) if chosen else None,
                "xy_m": summarize([f["xy"] for f in fixes]),
                "xyz_m": summarize([f["xyz"] for f in fixes]),
            }
        return {"group": name, **out}

    groups = [
        group("1 LED decoded", lambda r: r["decoded"] == 1),
        group("≥2 LEDs decoded", lambda r: r["decoded"] >= 2),
        group("≥2 LEDs, tilt ≥ 5°", lambda r: r["decoded"] >= 2 and r["tilt_deg"] >= 5.0),
        group("≥2 LEDs, tilt < 2°", lambda r: r["decoded"] >= 2 and r["tilt_deg"] < 2.0),
        group("all frames with an LED in view", lambda r: True),
    ]
    return {"poses": config.poses, "no_led_in_view": no_led_in_view, "groups": groups}


# --- c. time per frame ---------------------------------------------------------------------------


def bench_timing(config: BenchConfig, rng: np.random.Generator) -> dict[str, Any]:
    cv2.setNumThreads(1)  # one core, as the target states
    scene = paper_a_room()
    sim_leds, map_leds = scene_leds(scene)
    rows = []
    for camera in (hd_camera(), paper_a_front_camera()):
        intrinsics = intrinsics_of(camera)
        frames = []
        for _ in range(config.timing_frames):
            position = np.array(
                [rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0), scene.size_z_m - rng.uniform(1.2, 1.8)]
            )
            heading = rng.uniform(0, 360)
            pitch, roll = _random_tilt(rng, 5.0)
            R_world_cam = geometry.R_world_front_camera(heading, pitch, roll)
            frame = simulate_frame(camera, sim_leds, R_world_cam, position, options=SimOptions(), rng=rng)
            _ok, encoded = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            frames.append((frame.image, encoded.tobytes(), _noisy_imu(rng, heading, pitch, roll)))
        for decoder in DECODERS:
            for encoding in ("raw", "jpeg"):
                times = []
                for raw, jpeg, imu in frames:
                    start = time.perf_counter()
                    grey = raw if encoding == "raw" else decode_frame(jpeg, max_pixels=10**9).grey
                    run_on_prepared_frame(grey, intrinsics, camera.row_time_s, camera.exposure_s, map_leds, imu,
                                          pose_options=EXACT_MAP,
                                          decoder=decoder, solver="pose")  # fmt: skip
                    times.append((time.perf_counter() - start) * 1000.0)
                rows.append(
                    {"resolution": f"{camera.width_px}×{camera.height_px}", "decoder": decoder, "input": encoding,
                     "ms": summarize(times)}
                )  # fmt: skip
    return {"rows": rows}


def bench_http(config: BenchConfig, rng: np.random.Generator, workdir: Path) -> dict[str, Any]:
    """End-to-end latency of POST /fixes/camera against a local uvicorn server (loopback only)."""
    import socket
    import urllib.request

    import uvicorn

    from app.config import Settings
    from app.main import create_app
    from app.persistence import migrate
    from app.persistence.session import make_engine, make_session_factory, session_scope
    from app.services import api_keys, cameras
    from app.services.demo import load_demo

    workdir.mkdir(parents=True, exist_ok=True)
    database = workdir / f"bench-{uuid.uuid4().hex[:8]}.sqlite3"
    settings = Settings(database_url=f"sqlite:///{database}", log_json=True, log_level="WARNING")
    engine = make_engine(settings.database_url)
    migrate.upgrade(engine)
    camera = hd_camera()
    with session_scope(make_session_factory(engine)) as session:
        load_demo(session, make_keys=False)
        _, key = api_keys.create_key(session, name="bench", role="device")
        from sqlalchemy import select

        from app.persistence.models import Venue

        venue_id = session.scalar(select(Venue.id).where(Venue.name == "Paper A room"))
        profile = cameras.create_camera_profile(
            session,
            {"name": "bench hd front", "width_px": camera.width_px, "height_px": camera.height_px,
             "fx_px": float(camera.K[0, 0]), "fy_px": float(camera.K[1, 1]), "cx_px": float(camera.K[0, 2]),
             "cy_px": float(camera.K[1, 2]), "distortion": [], "row_time_us": camera.row_time_s * 1e6,
             "exposure_us": camera.exposure_s * 1e6, "readout_axis": "rows",
             "R_device_cam": geometry.R_DEVICE_FRONT_CAMERA.tolist(), "mirrored": False},
        )  # fmt: skip
        profile_id = profile.id
    engine.dispose()

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning",
                                           access_log=False))  # fmt: skip
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.time() + 20
    while not server.started and time.time() < deadline:
        time.sleep(0.05)

    scene = paper_a_room()
    sim_leds, _ = scene_leds(scene)
    bodies = []
    for _ in range(max(4, config.http_requests_per_client)):
        position = np.array(
            [rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0), scene.size_z_m - rng.uniform(1.2, 1.8)]
        )
        heading = rng.uniform(0, 360)
        R_world_cam = geometry.R_world_front_camera(heading, 0.0, 0.0)
        frame = simulate_frame(camera, sim_leds, R_world_cam, position, options=SimOptions(), rng=rng)
        _, jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        compass = geometry.compass_from_venue_heading(heading, scene.y_axis_azimuth_deg)
        imu = {"heading_deg": round(compass, 3), "pitch_deg": 0, "roll_deg": 0}
        params = json.dumps({"camera_profile_id": profile_id, "imu": imu})
        bodies.append(_multipart(jpeg.tobytes(), params))

    url = f"http://127.0.0.1:{port}/v1/venues/{venue_id}/fixes/camera"

    def post(body: tuple[bytes, str]) -> tuple[float, bool]:
        data, content_type = body
        request = urllib.request.Request(url, data=data, method="POST",
                                         headers={"Content-Type": content_type, "X-API-Key": key})  # fmt: skip
        start = time.perf_counter()
        with urllib.request.urlopen(request, timeout=60) as response:
            payload = response.read()
        return (time.perf_counter() - start) * 1000.0, b'"position":{' in payload

    results = []
    try:
        for clients in (1, 8):
            latencies: list[float] = []
            fixes = 0
            lock = threading.Lock()

            def worker(
                worker_index: int, lock: threading.Lock = lock, latencies: list[float] = latencies
            ) -> None:
                nonlocal fixes
                for i in range(config.http_requests_per_client):
                    ms, has_fix = post(bodies[(worker_index + i) % len(bodies)])
                    with lock:
                        latencies.append(ms)
                        fixes += int(has_fix)

            started = time.perf_counter()
            workers = [threading.Thread(target=worker, args=(w,)) for w in range(clients)]
            for w in workers:
                w.start()
            for w in workers:
                w.join()
            elapsed = time.perf_counter() - started
            results.append(
                {"clients": clients, "requests": len(latencies), "fixes": fixes, "latency_ms": summarize(latencies),
                 "throughput_per_s": len(latencies) / elapsed if elapsed > 0 else None}
            )  # fmt: skip
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        for suffix in ("", "-wal", "-shm"):
            Path(str(database) + suffix).unlink(missing_ok=True)
    return {"resolution": f"{camera.width_px}×{camera.height_px}", "format": "jpeg q90", "rows": results}


def _multipart(frame: bytes, params: str) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    parts = [
        f'--{boundary}\r\nContent-Disposition: form-data; name="params"\r\n\r\n{params}\r\n'.encode(),
        f'--{boundary}\r\nContent-Disposition: form-data; name="frame"; filename="frame.jpg"\r\n'
        "Content-Type: image/jpeg\r\n\r\n".encode()
        + frame
        + b"\r\n",
        f"--{boundary}--\r\n".encode(),
    ]
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"


# --- the command ---------------------------------------------------------------------------------


#: the scene sets of ``vlp bench camera --set``
SETS = ("current", "realistic")


def run(
    config: BenchConfig,
    out: Path,
    *,
    sets: Sequence[str] = SETS,
    realistic: camera_realistic.RealisticConfig | None = None,
) -> dict[str, Any]:
    """Run the chosen scene sets: ``current`` (our plain simulator, sections a–c) and ``realistic``."""
    started = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "camera", "config": config.__dict__, "machine": machine_facts()}
    if "current" in sets:
        rng = np.random.default_rng(config.seed)
        result["decode_rate"] = bench_decode_rate(config, rng)
        print(render_decode_rate(result["decode_rate"]))
        result["positioning"] = bench_positioning(config, rng)
        print(render_positioning(result["positioning"]))
        result["timing"] = bench_timing(config, rng)
        print(render_timing(result["timing"]))
        if config.http:
            result["http"] = bench_http(config, rng, out.parent)
            print(render_http(result["http"]))
    if "realistic" in sets:
        realistic = realistic or camera_realistic.RealisticConfig()
        result["realistic_config"] = realistic.__dict__
        result["realistic"] = camera_realistic.bench_realistic(
            realistic, np.random.default_rng(realistic.seed)
        )
        print(camera_realistic.render_realistic(result["realistic"]))
    return finish_run(out, result, started)


def render(result: dict[str, Any]) -> str:
    """Every table of a ``vlp bench camera`` run, from its JSON (as printed during the run)."""
    parts = []
    if "decode_rate" in result:
        parts += [
            render_decode_rate(result["decode_rate"]),
            render_positioning(result["positioning"]),
            render_timing(result["timing"]),
        ]
    if "http" in result:
        parts.append(render_http(result["http"]))
    if "realistic" in result:
        parts.append(camera_realistic.render_realistic(result["realistic"]))
    return "\n".join(parts)


def render_decode_rate(section: dict[str, Any]) -> str:
    rows = [
        [f"{r['distance_m']:.2f}", r["frames"], r["lamp_detected"],
         *(f"{100 * r[f'{d}_rate']:.0f} %" for d in DECODERS), *(r[f"{d}_wrong"] for d in DECODERS)]
        for r in section["rows"]
    ]  # fmt: skip
    headers = ["distance m", "frames", "lamp found", *DECODERS, *(f"{d} wrong id" for d in DECODERS)]
    return table("a. Decode rate vs camera-to-ceiling distance (moving, one LED)", headers, rows)


def render_positioning(section: dict[str, Any]) -> str:
    rows = []
    for g in section["groups"]:
        for solver in SOLVERS:
            s = g[solver]
            rows.append([
                g["group"], g["frames"], solver, fmt(s["fix_rate"], 100, 0) + " %",
                fmt(s["xy_m"]["mean"], 100), fmt(s["xy_m"]["p95"], 100), fmt(s["xy_m"]["max"], 100),
                fmt(s["xyz_m"]["mean"], 100),
            ])  # fmt: skip
    return table(
        f"b. Positioning error, cm ({section['poses']} poses; {section['no_led_in_view']} had no LED in view)",
        ["frames", "n", "solver", "fix rate", "xy mean", "xy 95 %", "xy max", "xyz mean"],
        rows,
    )


def render_timing(section: dict[str, Any]) -> str:
    rows = [[r["resolution"], r["decoder"], r["input"], fmt(r["ms"]["median"]), fmt(r["ms"]["p95"])]
            for r in section["rows"]]  # fmt: skip
    return table(
        "c. Detect + decode + solve (pose) per frame, one core, ms",
        ["resolution", "decoder", "input", "median", "p95"],
        rows,
    )


def render_http(section: dict[str, Any]) -> str:
    rows = [[r["clients"], r["requests"], r["fixes"], fmt(r["latency_ms"]["median"]), fmt(r["latency_ms"]["p95"]),
             fmt(r["throughput_per_s"], 1, 1)] for r in section["rows"]]  # fmt: skip
    return table(
        f"c. HTTP POST /fixes/camera end to end ({section['resolution']}, {section['format']})",
        ["clients", "requests", "fixes", "median ms", "p95 ms", "req/s"],
        rows,
    )
