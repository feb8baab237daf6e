"""``vlp bench http``: photodiode fixes, camera fixes and routes over HTTP, next to the pure pipelines.

The server is ``vlp serve --workers N`` in a subprocess (SQLite in the work directory unless a database
URL is given), on fixtures built in-process before it starts:

* **PD** — the demo venue "Paper C room"; 32 request bodies of simulated powers (Paper C's LEDs and
  receiver, random points at a known height of 0.75 m, 40 dB), solver ``lsq``.
* **Camera** — the demo venue "Paper A room"; one 1920×1080 JPEG (q90) frame of the camera simulator
  (the 1080p phone camera looking at the ceiling) with its stored camera profile and IMU heading, as the
  multipart body of ``POST /fixes/camera``. The fix is checked once over HTTP before timing.
* **Route** — a venue with a 25 × 40 grid of corridors 1 m apart (1,000 nodes) as its path graph; 32
  random point-to-point ``POST /routes`` queries.

1. **In-process limit** — each pure pipeline timed on the same inputs in this process, one OpenCV/BLAS
   thread (as a worker runs it): PD ``locate_from_powers``, camera ``decode_frame`` (``cv2.imdecode``) +
   ``locate_from_frame``, route ``plan_graph`` on the built ``GraphIndex``. With the median time per call
   t, N workers can serve at most min(N, cores) / t requests per second. This machine's speed drifts
   (its CPU is shared: the same PD pipeline took 0.6 ms in one run and 2 ms an hour later), so each
   throughput cell's ratio is taken against the limit re-measured right after that cell, with the server
   idle (64 PD or route calls, 5 camera calls): req/s ÷ that limit.
2. **Throughput** — per worker count and concurrency: ``wrk --latency`` (one thread, keep-alive) for a
   warm-up, then the measured run: requests per second, p50/p99 latency, the share of 2xx answers, and
   how the kernel split the connections over the workers (they share one listening socket; a kept-alive
   connection stays with its worker). The server runs with ``VLP_MAX_HEAVY_REQUESTS`` above every
   concurrency, so no camera fix is refused. Without ``wrk`` a Python client (``http.client``, one
   thread per connection) does the same; the JSON says which ran. The load generator runs on the same
   cores as the server and takes its share of them.
3. **Upload storm** — 2 workers with the default heavy-request budget: 50 client threads
   (``http.client``) each POST an 8 MP (3264×2448) JPEG frame over and over (a refused one is sent again
   at once), while two probers in another process ``GET /healthz`` every 20 ms, one on a new connection
   per probe (as a load balancer or kubelet does), one on a kept-alive connection. Reported: the probes'
   latency, the uploads' outcomes (200, 503, other, timeouts at 30 s; the request in flight at the end
   is awaited) and whether every 503 carried ``Retry-After``.
"""

from __future__ import annotations

import http.client
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Self

import cv2
import numpy as np

from app.algorithms import geometry
from app.algorithms.fix import Fix
from app.algorithms.navigation import Route
from app.bench.camera import _multipart
from app.bench.navigation import corridor_graph
from app.bench.report import finish_run, fmt, machine_facts, summarize, table
from app.bench.stream import _measurement_bodies
from app.simulation.camera import CameraModel, SimOptions, hd_camera, paper_a_front_camera, simulate_frame
from app.simulation.scenes import paper_a_room, scene_leds

ENDPOINTS = ("pd", "camera", "route")
#: the issue's targets (reported as flags, never asserted)
TARGET_PD_REQ_S = 800.0
TARGET_CAMERA_REQ_S = 120.0
TARGET_RATIO = 0.7
TARGET_ROUTE_P50_MS = 2.0
TARGET_HEALTHZ_P99_MS = 50.0
#: workers at which the req/s targets apply
TARGET_WORKERS = 2
#: the 1,000-node corridor network of the route fixture: rows × columns of nodes 1 m apart
ROUTE_GRID = (25, 40)
#: request bodies per JSON endpoint (the load generator cycles through them)
JSON_BODIES = 32
#: the height of the PD receiver (m), as in ``vlp bench stream``
PD_HEIGHT_M = 0.75


@dataclass(frozen=True)
class HttpBenchConfig:
    """What to run. Durations are whole seconds (``wrk -d`` takes integers)."""

    workers: tuple[int, ...] = (1, 2)
    concurrency: tuple[int, ...] = (1, 8, 32)
    duration_s: int = 5
    warmup_s: int = 1
    #: ``VLP_MAX_HEAVY_REQUESTS`` of the throughput phases: above every concurrency, so none is refused
    throughput_max_heavy_requests: int = 64
    #: in-process calls timed per pipeline
    pd_calls: int = 320
    camera_calls: int = 20
    route_calls: int = 320
    storm_workers: int = 2
    storm_clients: int = 50
    storm_duration_s: int = 5
    storm_probe_interval_s: float = 0.02
    storm_timeout_s: float = 30.0
    #: "auto": wrk when installed, else the Python client
    client: Literal["auto", "wrk", "python"] = "auto"
    wrk_threads: int = 1
    #: None: a fresh SQLite file in the work directory; else this (migrated here) database
    database_url: str | None = None
    seed: int = 20260115


SMOKE = HttpBenchConfig(
    workers=(1,), concurrency=(1, 4), duration_s=1, warmup_s=1, pd_calls=32, camera_calls=3, route_calls=32,
    storm_workers=1, storm_clients=5, storm_duration_s=1,
)  # fmt: skip


def run(config: HttpBenchConfig, out: Path, workdir: Path) -> dict[str, Any]:
    """Build the fixtures, time the pipelines, run every HTTP phase; print the tables, JSON to ``out``."""
    started = time.perf_counter()
    workdir.mkdir(parents=True, exist_ok=True)
    client = _client_name(config)
    use_wrk = client.startswith("wrk")
    result: dict[str, Any] = {
        "benchmark": "http", "config": asdict(config), "machine": machine_facts(),
        "client": {"name": client, "threads": config.wrk_threads if use_wrk else None,
                   "note": "the load generator runs on the same cores as the server"},
    }  # fmt: skip
    fixtures = build_fixtures(config, workdir)
    result["database"] = fixtures.database
    result["fixtures"] = fixtures.describe()
    result["in_process"] = bench_in_process(config, fixtures)
    print(render_in_process(result["in_process"]))
    cells: list[dict[str, Any]] = []
    for workers in config.workers:
        with Server(workers, fixtures.database_url, workdir, config.throughput_max_heavy_requests) as server:
            if fixtures.camera_http_fix is None:
                fixtures.camera_http_fix = _camera_fix_over_http(server, fixtures)
                result["fixtures"]["camera"]["http_fix"] = fixtures.camera_http_fix
                if not fixtures.camera_http_fix["has_position"]:
                    print(f"warning: the camera fix over HTTP has no position: {fixtures.camera_http_fix}")
            for endpoint in ENDPOINTS:
                for concurrency in config.concurrency:
                    cell = bench_cell(config, server, fixtures, endpoint, concurrency, workdir, use_wrk)
                    cell.update(_against_limit(cell, cell_limit(fixtures, endpoint, workers)))
                    cells.append(cell)
    result["cells"] = cells
    print(render_cells(result))
    result["storm"] = bench_storm(config, fixtures, workdir)
    print(render_storm(result["storm"]))
    result["targets"] = evaluate_targets(result)
    print(render_targets(result["targets"]))
    return finish_run(out, result, started)


def render(result: dict[str, Any]) -> str:
    """Every table of a ``vlp bench http`` run, from its JSON (as printed during the run)."""
    return "\n".join(
        [
            render_in_process(result["in_process"]),
            render_cells(result),
            render_storm(result["storm"]),
            render_targets(result["targets"]),
        ]
    )


# --- fixtures ---------------------------------------------------------------------------------------


@dataclass
class LoadTarget:
    """One endpoint under load: its path, content type and the request bodies to cycle through."""

    path: str
    content_type: str
    bodies: list[bytes]


@dataclass
class Fixtures:
    """The database, key, request bodies and pipeline inputs every phase uses."""

    database_url: str
    database: str
    key: str
    targets: dict[str, LoadTarget]
    storm: LoadTarget
    #: per endpoint: the in-process calls, one per body (same order as the bodies)
    calls: dict[str, list[Any]]
    facts: dict[str, Any] = field(default_factory=dict)
    camera_http_fix: dict[str, Any] | None = None

    def describe(self) -> dict[str, Any]:
        return {
            name: {**self.facts.get(name, {}), "path": t.path, "bodies": len(t.bodies),
                   "body_bytes": summarize([float(len(b)) for b in t.bodies])}
            for name, t in {**self.targets, "storm": self.storm}.items()
        }  # fmt: skip


def build_fixtures(config: HttpBenchConfig, workdir: Path) -> Fixtures:
    """Migrate the database, load the demo venues and the route venue, make the bodies (module docstring)."""
    from sqlalchemy import select

    from app.algorithms.camera.pipeline import CameraSpec
    from app.algorithms.navigation import GraphIndex
    from app.api.routes.fixes import camera_params_from, pd_params_from
    from app.api.schemas.camera_fixes import CameraFixRequest
    from app.api.schemas.pd_fixes import PdFixRequest
    from app.persistence import migrate
    from app.persistence.models import Venue
    from app.persistence.session import make_engine, make_session_factory, session_scope
    from app.services import api_keys, cameras, navigation, venues
    from app.services import leds as led_service
    from app.services.demo import load_demo
    from app.services.snapshots import load_venue_snapshot

    tag = uuid.uuid4().hex[:8]
    database_url = config.database_url or f"sqlite:///{workdir / f'http-{tag}.sqlite3'}"
    rng = np.random.default_rng(config.seed)
    engine = make_engine(database_url)
    try:
        migrate.upgrade(engine)
        with session_scope(make_session_factory(engine)) as session:
            load_demo(session, make_keys=False)
            _, key = api_keys.create_key(session, name=f"bench http {tag}", role="device")
            pd_venue, camera_venue = (
                session.execute(select(Venue.id).where(Venue.name == name)).scalar_one()
                for name in ("Paper C room", "Paper A room")
            )
            _, stored_leds = led_service.get_led_map(session, pd_venue)
            pd_snapshot = load_venue_snapshot(session, pd_venue)
            camera_snapshot = load_venue_snapshot(session, camera_venue)
            hd, eight_mp = hd_camera(), paper_a_front_camera()
            hd_profile = cameras.create_camera_profile(session, _profile_fields(hd, f"bench http hd {tag}"))
            hd_profile_id, hd_spec = hd_profile.id, CameraSpec.from_profile(hd_profile)
            big_profile = cameras.create_camera_profile(
                session, _profile_fields(eight_mp, f"bench http 8mp {tag}")
            )
            big_profile_id = big_profile.id
            rows, cols = ROUTE_GRID
            graph = corridor_graph(rows, cols)
            route_venue_row = venues.create_venue(
                session,
                {"name": f"bench http corridors {tag}", "size_x_m": float(cols), "size_y_m": float(rows),
                 "size_z_m": 3.0, "y_axis_azimuth_deg": 0.0},
            )  # fmt: skip
            route_venue = route_venue_row.id
            stored_graph = navigation.put_path_graph(
                session, route_venue,
                [{"key": k, "x_m": x, "y_m": y} for k, (x, y) in graph.nodes.items()],
                [{"from_key": e.from_key, "to_key": e.to_key, "one_way": e.one_way} for e in graph.edges],
            )  # fmt: skip
            route_size = (route_venue_row.size_x_m, route_venue_row.size_y_m)
            route_azimuth = route_venue_row.y_axis_azimuth_deg
    finally:
        engine.dispose()
    dialect = engine.dialect.name

    # PD: the stream benchmark's measurements, as REST bodies (solver lsq, known height)
    pd_bodies = []
    for message in _measurement_bodies([{"id": led.id} for led in stored_leds], rng, JSON_BODIES):
        body = {k: v for k, v in json.loads(message).items() if k != "type"}
        pd_bodies.append(json.dumps({**body, "solver": "lsq"}).encode())
    pd_calls = [pd_params_from(PdFixRequest.model_validate_json(b)) for b in pd_bodies]

    # camera: one 1080p frame whose fix succeeds in-process (at most a few draws), and the 8 MP storm frame
    scene = paper_a_room()
    sim_leds, _ = scene_leds(scene)
    for _attempt in range(10):
        jpeg, params = _camera_frame(hd, hd_profile_id, sim_leds, scene, rng)
        camera_call = (
            jpeg,
            hd_spec,
            camera_snapshot,
            camera_params_from(CameraFixRequest.model_validate_json(params)),
        )
        in_process_fix = _camera_call(camera_call).position_m is not None
        if in_process_fix:
            break
    camera_body, camera_type = _multipart(jpeg, params)
    big_jpeg, big_params = _camera_frame(eight_mp, big_profile_id, sim_leds, scene, rng)
    storm_body, storm_type = _multipart(big_jpeg, big_params)

    # route: random point-to-point queries inside the corridor network's bounding box
    lo = np.array([0.5, 0.5])
    hi = np.array([cols - 0.5, rows - 0.5])
    queries = [(rng.uniform(lo, hi), rng.uniform(lo, hi)) for _ in range(JSON_BODIES)]
    route_bodies = [
        json.dumps({"from": {"x_m": float(a[0]), "y_m": float(a[1])},
                    "to": {"point": {"x_m": float(b[0]), "y_m": float(b[1])}}}).encode()
        for a, b in queries
    ]  # fmt: skip
    index = GraphIndex(stored_graph.graph, size_x_m=route_size[0], size_y_m=route_size[1])
    route_calls = [
        (index, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])), route_azimuth) for a, b in queries
    ]

    return Fixtures(
        database_url=database_url,
        database=dialect,
        key=key,
        targets={
            "pd": LoadTarget(f"/v1/venues/{pd_venue}/fixes/pd", "application/json", pd_bodies),
            "camera": LoadTarget(f"/v1/venues/{camera_venue}/fixes/camera", camera_type, [camera_body]),
            "route": LoadTarget(f"/v1/venues/{route_venue}/routes", "application/json", route_bodies),
        },
        storm=LoadTarget(f"/v1/venues/{camera_venue}/fixes/camera", storm_type, [storm_body]),
        calls={
            "pd": [(pd_snapshot, p) for p in pd_calls],
            "camera": [camera_call],
            "route": route_calls,
        },
        facts={
            "pd": {"venue": "Paper C room", "solver": "lsq", "known_height_m": PD_HEIGHT_M, "snr_db": 40.0},
            "camera": {"venue": "Paper A room", "resolution": f"{hd.width_px}×{hd.height_px}",
                       "format": "jpeg q90", "in_process_fix": in_process_fix},
            "route": {"nodes": len(stored_graph.graph.nodes), "edges": len(stored_graph.graph.edges),
                      "grid": f"{rows}×{cols}, 1 m apart"},
            "storm": {"venue": "Paper A room", "resolution": f"{eight_mp.width_px}×{eight_mp.height_px}",
                      "format": "jpeg q90"},
        },
    )  # fmt: skip


def _profile_fields(camera: CameraModel, name: str) -> dict[str, Any]:
    """The stored camera profile of a simulator camera (the phone's front camera orientation)."""
    return {
        "name": name, "width_px": camera.width_px, "height_px": camera.height_px,
        "fx_px": float(camera.K[0, 0]), "fy_px": float(camera.K[1, 1]), "cx_px": float(camera.K[0, 2]),
        "cy_px": float(camera.K[1, 2]), "distortion": [], "row_time_us": camera.row_time_s * 1e6,
        "exposure_us": None if camera.exposure_s is None else camera.exposure_s * 1e6, "readout_axis": "rows",
        "R_device_cam": geometry.R_DEVICE_FRONT_CAMERA.tolist(), "mirrored": False,
    }  # fmt: skip


def _camera_frame(
    camera: CameraModel, profile_id: int, sim_leds: Sequence[Any], scene: Any, rng: np.random.Generator
) -> tuple[bytes, str]:
    """A JPEG (q90) frame of the room's ceiling, level, 1.2–1.8 m below it, and its fix params (JSON)."""
    position = np.array(
        [rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0), scene.size_z_m - rng.uniform(1.2, 1.8)]
    )
    heading = rng.uniform(0, 360)
    R_world_cam = geometry.R_world_front_camera(heading, 0.0, 0.0)
    frame = simulate_frame(camera, list(sim_leds), R_world_cam, position, options=SimOptions(), rng=rng)
    ok, encoded = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok, "OpenCV could not encode the simulated frame"
    compass = geometry.compass_from_venue_heading(heading, scene.y_axis_azimuth_deg)
    imu = {"heading_deg": round(compass, 3), "pitch_deg": 0, "roll_deg": 0}
    return encoded.tobytes(), json.dumps({"camera_profile_id": profile_id, "imu": imu})


def _camera_fix_over_http(server: Server, fixtures: Fixtures) -> dict[str, Any]:
    """POST the camera body once: status and whether the fix has a position (checked before timing)."""
    target = fixtures.targets["camera"]
    connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)
    try:
        headers = {"Content-Type": target.content_type, "X-API-Key": fixtures.key}
        connection.request("POST", target.path, body=target.bodies[0], headers=headers)
        response = connection.getresponse()
        answer = response.read()
    finally:
        connection.close()
    kind = response.getheader("Content-Type") or ""
    payload = json.loads(answer) if kind.endswith("json") else {}
    return {
        "status": response.status,
        "has_position": response.status == 200 and payload.get("position") is not None,
        "no_fix_reason": payload.get("no_fix_reason"),
    }


# --- 1. in-process limit ------------------------------------------------------------------------------


def _runner(name: str) -> Callable[[Any], object]:
    runners: dict[str, Callable[[Any], object]] = {
        "pd": _pd_call,
        "camera": _camera_call,
        "route": _route_call,
    }
    return runners[name]


def time_pipeline(fixtures: Fixtures, name: str, n: int) -> dict[str, Any]:
    """Summary (ms) of ``n`` in-process calls of one pipeline, after one untimed call."""
    runner, calls = _runner(name), fixtures.calls[name]
    runner(calls[0])  # first-call costs (imports, caches) are not the steady state
    times_ms = []
    for k in range(n):
        start = time.perf_counter()
        runner(calls[k % len(calls)])
        times_ms.append((time.perf_counter() - start) * 1000.0)
    return summarize(times_ms)


def bench_in_process(config: HttpBenchConfig, fixtures: Fixtures) -> dict[str, Any]:
    """Median time per call of each pure pipeline on the bodies' inputs, one compute thread (docstring, 1)."""
    from app.main import limit_compute_threads

    limit_compute_threads(1)
    counts = {"pd": config.pd_calls, "camera": config.camera_calls, "route": config.route_calls}
    cores = os.cpu_count() or 1
    worker_counts = sorted({*config.workers, config.storm_workers})
    section: dict[str, Any] = {}
    for name, n in counts.items():
        ms = time_pipeline(fixtures, name, n)
        median_s = float(ms["median"]) / 1000.0
        section[name] = {
            "calls": n, "ms": ms,
            "limit_req_s": {str(w): min(w, cores) / median_s for w in worker_counts},
        }  # fmt: skip
    return section


#: in-process calls timed right after each HTTP cell, for the cell's own limit (this machine's speed drifts)
CELL_CALLS = {"pd": 64, "camera": 5, "route": 64}


def cell_limit(fixtures: Fixtures, endpoint: str, workers: int) -> dict[str, Any]:
    """The in-process limit re-measured right after a cell (server idle), and so at the cell's machine speed."""
    ms = time_pipeline(fixtures, endpoint, CELL_CALLS[endpoint])
    median_s = float(ms["median"]) / 1000.0
    return {"median_ms": ms["median"], "limit_req_s": min(workers, os.cpu_count() or 1) / median_s}


def _pd_call(call: tuple[Any, Any]) -> Fix:
    """The photodiode fix service's pipeline call: ``(venue snapshot, PdFixParams)``."""
    from app.algorithms.photodiode.pipeline import locate_from_powers

    venue, params = call
    return locate_from_powers(venue, params.options, readings=params.readings, stream=params.stream)


def _camera_call(call: tuple[bytes, Any, Any, Any]) -> Fix:
    """The camera fix service's pipeline calls: ``(JPEG, CameraSpec, venue snapshot, CameraFixParams)``."""
    from app.algorithms.camera.frames import decode_frame
    from app.algorithms.camera.pipeline import locate_from_frame

    jpeg, spec, venue, params = call
    grey = decode_frame(jpeg, max_pixels=10**9).grey
    return locate_from_frame(
        grey, spec, venue, params.imu, decoder=params.decoder, solver=params.solver, centre=params.centre,
        accuracy=params.accuracy, rotation_deg=params.rotation_deg,
    )  # fmt: skip


def _route_call(call: tuple[Any, tuple[float, float], tuple[float, float], float]) -> Route:
    """The route service's planner call: ``(GraphIndex, start, goal point, venue y-axis azimuth)``."""
    from app.algorithms.navigation import plan_graph

    index, start, goal, azimuth = call
    return plan_graph(index, start, goal, y_axis_azimuth_deg=azimuth)


def _against_limit(cell: dict[str, Any], limit: dict[str, Any]) -> dict[str, Any]:
    """The cell's ratio to the in-process limit measured right after it (:func:`cell_limit`)."""
    ratio = cell["req_s"] / limit["limit_req_s"] if cell["req_s"] is not None else None
    return {"limit_req_s": limit["limit_req_s"], "limit_median_ms": limit["median_ms"], "ratio": ratio}


# --- the server -----------------------------------------------------------------------------------


class Server:
    """``vlp serve`` in a subprocess (its own process group, killed on exit, also on error)."""

    def __init__(
        self,
        workers: int,
        database_url: str,
        workdir: Path,
        max_heavy_requests: int | None,
        extra_env: dict[str, str] | None = None,
    ) -> None:
        self.extra_env = dict(extra_env or {})
        self.workers = workers
        self.database_url = database_url
        self.workdir = workdir
        self.max_heavy_requests = max_heavy_requests
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            self.port = int(probe.getsockname()[1])
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.log_path = workdir / f"serve-{workers}w-{self.port}.log"
        self.process: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Self:
        env = dict(os.environ, VLP_LOG_LEVEL="WARNING", VLP_RATE_LIMIT_PER_MINUTE="0")
        env.pop("VLP_MAX_HEAVY_REQUESTS", None)  # the default, unless this server says otherwise
        if self.max_heavy_requests is not None:
            env["VLP_MAX_HEAVY_REQUESTS"] = str(self.max_heavy_requests)
        env.update(self.extra_env)
        if self.workers > 1:
            metrics = self.workdir / f"metrics-{self.port}"
            metrics.mkdir(parents=True, exist_ok=True)
            env["PROMETHEUS_MULTIPROC_DIR"] = str(metrics)
        command = [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port), "--workers",
                   str(self.workers), "--database-url", self.database_url]  # fmt: skip
        with self.log_path.open("wb") as log:
            self.process = subprocess.Popen(
                command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                cwd=Path(__file__).resolve().parents[2],
            )  # fmt: skip
        try:
            self._wait_ready(timeout_s=60.0)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def _wait_ready(self, timeout_s: float) -> None:
        assert self.process is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"vlp serve exited with {self.process.returncode}: {self._log_tail()}")
            try:
                connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=2)
                connection.request("GET", "/readyz")
                if connection.getresponse().status == 200:
                    connection.close()
                    return
                connection.close()
            except OSError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"vlp serve was not ready within {timeout_s:g} s: {self._log_tail()}")

    def connections_per_worker(self) -> list[int] | None:
        """Established client connections held by each worker process, most first (None without ``ss``)."""
        ss = shutil.which("ss")
        if ss is None or self.process is None:
            return None
        listing = subprocess.run(
            [ss, "-tnpH", "state", "established", f"( sport = :{self.port} )"],
            capture_output=True, text=True, check=False, timeout=10,
        ).stdout  # fmt: skip
        held = Counter(re.findall(r"pid=(\d+)", listing))
        counts = sorted(held.values(), reverse=True)
        return counts + [0] * max(0, self.workers - len(counts))

    def _log_tail(self) -> str:
        return self.log_path.read_text(errors="replace")[-2000:] if self.log_path.exists() else ""

    def stop(self) -> None:
        process, self.process = self.process, None
        if process is None or process.poll() is not None:
            return
        for sig, wait_s in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                return
            try:
                process.wait(timeout=wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
        try:  # workers the supervisor left behind
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# --- load generators --------------------------------------------------------------------------------


def _client_name(config: HttpBenchConfig) -> str:
    wrk = shutil.which("wrk")
    if config.client == "wrk" and wrk is None:
        raise RuntimeError("client 'wrk' asked for, but wrk is not installed")
    if config.client == "python" or wrk is None:
        return "python http.client (one thread per connection)"
    version = subprocess.run([wrk, "-v"], capture_output=True, text=True, check=False).stdout.split("\n")[0]
    return "wrk " + (version.split()[1] if len(version.split()) > 1 else "")


def _lua_string(text: str) -> str:
    """A Lua string literal of ``text`` (every byte outside plain printable ASCII as a decimal escape)."""
    out = []
    for byte in text.encode():
        char = chr(byte)
        out.append(char if 32 <= byte < 127 and char not in '"\\' else f"\\{byte}")
    return '"' + "".join(out) + '"'


#: the wrk script: cycle through request bodies read from files; count statuses and 503s with Retry-After
WRK_SCRIPT = """
statuses = {}
retry_after_503 = 0
local threads = {}
local requests = {}
local counter = 1

function setup(thread)
  table.insert(threads, thread)
end

function init(args)
  for i, path in ipairs(BODY_FILES) do
    local file = assert(io.open(path, "rb"))
    local body = file:read("*a")
    file:close()
    requests[i] = wrk.format("POST", TARGET, {["Content-Type"] = CONTENT_TYPE, ["X-API-Key"] = API_KEY}, body)
  end
end

function request()
  local r = requests[counter]
  counter = counter % #requests + 1
  return r
end

function response(status, headers, body)
  statuses[status] = (statuses[status] or 0) + 1
  if status == 503 and (headers["retry-after"] or headers["Retry-After"]) then
    retry_after_503 = retry_after_503 + 1
  end
end

function done(summary, latency, requests)
  for _, thread in ipairs(threads) do
    for status, n in pairs(thread:get("statuses")) do
      io.write(string.format("STATUS %d %d\\n", status, n))
    end
    io.write(string.format("RETRY_AFTER_503 %d\\n", thread:get("retry_after_503")))
  end
end
"""


def _write_wrk_script(workdir: Path, name: str, target: LoadTarget, key: str) -> Path:
    folder = workdir / f"wrk-{name}"
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i, body in enumerate(target.bodies):
        path = folder / f"body-{i}.bin"
        path.write_bytes(body)
        files.append(_lua_string(str(path)))
    header = (
        f"BODY_FILES = {{{', '.join(files)}}}\nTARGET = {_lua_string(target.path)}\n"
        f"CONTENT_TYPE = {_lua_string(target.content_type)}\nAPI_KEY = {_lua_string(key)}\n"
    )
    script = folder / "load.lua"
    script.write_text(header + WRK_SCRIPT)
    return script


_TIME_UNITS_MS = {"us": 1e-3, "ms": 1.0, "s": 1e3, "m": 60e3, "h": 3600e3}


def parse_wrk(text: str) -> dict[str, Any]:
    """Requests, duration, req/s, p50/p99 (ms), socket errors and status counts from ``wrk --latency``
    output with :data:`WRK_SCRIPT`'s ``done`` lines."""
    done = re.search(r"(\d+) requests in ([\d.]+)(us|ms|s|m|h),", text)
    rate = re.search(r"Requests/sec:\s+([\d.]+)", text)
    percentiles = {
        int(p): float(v) * _TIME_UNITS_MS[u]
        for p, v, u in re.findall(r"^\s+(\d+(?:\.\d+)?)%\s+([\d.]+)(us|ms|s|m|h)\s*$", text, re.MULTILINE)
        if float(p).is_integer()
    }
    errors = re.search(r"Socket errors: connect (\d+), read (\d+), write (\d+), timeout (\d+)", text)
    statuses: Counter[str] = Counter()
    for status, n in re.findall(r"^STATUS (\d+) (\d+)$", text, re.MULTILINE):
        statuses[status] += int(n)
    retry = sum(int(n) for n in re.findall(r"^RETRY_AFTER_503 (\d+)$", text, re.MULTILINE))
    names = ("connect", "read", "write", "timeout")
    return {
        "requests": int(done.group(1)) if done else 0,
        "duration_s": float(done.group(2)) * _TIME_UNITS_MS[done.group(3)] / 1000.0 if done else None,
        "req_s": float(rate.group(1)) if rate else None,
        "p50_ms": percentiles.get(50),
        "p99_ms": percentiles.get(99),
        "socket_errors": dict(zip(names, (int(g) for g in errors.groups()), strict=True))
        if errors
        else dict.fromkeys(names, 0),
        "statuses": dict(sorted(statuses.items())),
        "retry_after_503": retry,
    }


def _run_wrk(
    script: Path, url: str, concurrency: int, duration_s: int, threads: int, timeout_s: float
) -> dict[str, Any]:
    command = [
        "wrk", "-t", str(max(1, min(threads, concurrency))), "-c", str(concurrency), "-d", f"{duration_s}s",
        "--timeout", f"{math.ceil(timeout_s)}s", "--latency", "-s", str(script), url,
    ]  # fmt: skip
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=duration_s + timeout_s + 60, check=False
    )
    if done.returncode != 0 or "requests in" not in done.stdout:
        raise RuntimeError(f"wrk failed ({done.returncode}): {done.stdout[-1000:]} {done.stderr[-1000:]}")
    return parse_wrk(done.stdout)


def _run_python(
    base_url: str, target: LoadTarget, key: str, concurrency: int, duration_s: float, timeout_s: float
) -> dict[str, Any]:
    """The wrk measurement in Python: ``concurrency`` threads, one keep-alive connection each (reopened
    when the server closes it, as after a 503).

    Plain ``http.client`` (the body goes out in one ``sendall``, without the interpreter lock) keeps the
    client's own cost low. No request starts after ``duration_s``; the one in flight then is still
    awaited (up to ``timeout_s``), so a request left hanging counts as a timeout rather than vanishing at
    the end of the run.
    """
    host, port = base_url.removeprefix("http://").rsplit(":", 1)
    latencies_ms: list[float] = []
    statuses: Counter[str] = Counter()
    errors: Counter[str] = Counter()
    retry = [0]
    lock = threading.Lock()
    headers = {"Content-Type": target.content_type, "X-API-Key": key}
    deadline = time.perf_counter() + duration_s

    def worker(index: int) -> None:
        connection: http.client.HTTPConnection | None = None
        k = index
        while time.perf_counter() < deadline:
            body = target.bodies[k % len(target.bodies)]
            k += 1
            start = time.perf_counter()
            stage = "connect"
            try:
                if connection is None:
                    connection = http.client.HTTPConnection(host, int(port), timeout=timeout_s)
                    connection.connect()
                stage = "write"
                connection.request("POST", target.path, body=body, headers=headers)
                stage = "read"
                response = connection.getresponse()
                response.read()
            except (OSError, http.client.HTTPException) as error:  # refused, reset, timed out, no answer
                kind = "timeout" if isinstance(error, TimeoutError) else stage
                with lock:
                    errors["read" if isinstance(error, http.client.HTTPException) else kind] += 1
                if connection is not None:
                    connection.close()
                connection = None
                continue
            elapsed_ms = (time.perf_counter() - start) * 1000.0
            with lock:
                latencies_ms.append(elapsed_ms)
                statuses[str(response.status)] += 1
                retry[0] += int(response.status == 503 and response.getheader("Retry-After") is not None)
            if response.will_close:
                connection.close()
                connection = None
        if connection is not None:
            connection.close()

    started = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - started
    return {
        "requests": len(latencies_ms), "duration_s": elapsed,
        "req_s": len(latencies_ms) / elapsed if elapsed > 0 else None,
        "p50_ms": float(np.percentile(latencies_ms, 50)) if latencies_ms else None,
        "p99_ms": float(np.percentile(latencies_ms, 99)) if latencies_ms else None,
        "socket_errors": {name: errors[name] for name in ("connect", "read", "write", "timeout")},
        "statuses": dict(sorted(statuses.items())), "retry_after_503": retry[0],
    }  # fmt: skip


def _load(
    config: HttpBenchConfig, use_wrk: bool, base_url: str, fixtures: Fixtures, name: str, target: LoadTarget,
    concurrency: int, duration_s: int, workdir: Path, timeout_s: float,
) -> dict[str, Any]:  # fmt: skip
    """One load run of ``concurrency`` connections for ``duration_s``, by wrk or the Python client."""
    if use_wrk:
        script = _write_wrk_script(workdir, name, target, fixtures.key)
        return _run_wrk(script, base_url + "/", concurrency, duration_s, config.wrk_threads, timeout_s)
    return _run_python(base_url, target, fixtures.key, concurrency, float(duration_s), timeout_s)


# --- 2. throughput ----------------------------------------------------------------------------------

#: the client timeout of the throughput phases (s): far above any latency they see
THROUGHPUT_TIMEOUT_S = 30.0


def bench_cell(
    config: HttpBenchConfig, server: Server, fixtures: Fixtures, endpoint: str, concurrency: int,
    workdir: Path, use_wrk: bool,
) -> dict[str, Any]:  # fmt: skip
    """One endpoint at one concurrency against ``server``: a warm-up run, then the measured one.

    Halfway through the measured run the client's connections are counted per worker process: the
    workers share one listening socket and a keep-alive connection stays with the worker that accepted
    it, so the split (which the kernel decides) bounds what several workers can serve.
    """
    target = fixtures.targets[endpoint]
    if config.warmup_s > 0:
        _load(
            config, use_wrk, server.base_url, fixtures, endpoint, target, concurrency, config.warmup_s, workdir,
            THROUGHPUT_TIMEOUT_S,
        )  # fmt: skip
    split: list[list[int] | None] = [None]
    sampler = threading.Timer(
        config.duration_s / 2, lambda: split.__setitem__(0, server.connections_per_worker())
    )
    sampler.start()
    try:
        measured = _load(
            config, use_wrk, server.base_url, fixtures, endpoint, target, concurrency, config.duration_s,
            workdir, THROUGHPUT_TIMEOUT_S,
        )  # fmt: skip
    finally:
        sampler.cancel()
        sampler.join()
    answered = sum(measured["statuses"].values())
    attempts = answered + sum(measured["socket_errors"].values())
    ok = sum(n for status, n in measured["statuses"].items() if status.startswith("2"))
    return {
        "endpoint": endpoint, "workers": server.workers, "concurrency": concurrency, **measured,
        "ok_share": ok / attempts if attempts else None, "connections_per_worker": split[0],
    }  # fmt: skip


def render_in_process(section: dict[str, Any]) -> str:
    workers = sorted({w for s in section.values() for w in s["limit_req_s"]}, key=int)
    rows = [
        [name, s["calls"], fmt(s["ms"]["median"], 1, 3), fmt(s["ms"]["p95"], 1, 3),
         *(fmt(s["limit_req_s"][w], 1, 0) for w in workers)]
        for name, s in section.items()
    ]  # fmt: skip
    return table(
        "In-process pipeline time per call, one compute thread, and the request rate it allows "
        "(min(workers, cores) ÷ median)",
        ["pipeline", "calls", "median ms", "p95 ms", *(f"limit req/s, {w} worker(s)" for w in workers)],
        rows,
    )


def render_cells(result: dict[str, Any]) -> str:
    rows = []
    for c in result["cells"]:
        rows.append([
            c["endpoint"], c["workers"], c["concurrency"], c["requests"], fmt(c["req_s"], 1, 0),
            fmt(c["p50_ms"], 1, 2), fmt(c["p99_ms"], 1, 2), fmt(c["ok_share"], 100, 1) + " %",
            sum(c["socket_errors"].values()), _split(c.get("connections_per_worker")), fmt(c["limit_req_s"], 1, 0),
            fmt(c["ratio"], 1, 2),
        ])  # fmt: skip
    client = result["client"]
    threads = f", {client['threads']} thread(s)" if client["threads"] else ""
    return table(
        f"HTTP throughput ({result['database']}; client {client['name']}{threads}, on the same cores as the "
        "server; connections per worker: the kernel's split of the keep-alive connections, sampled mid-run; "
        "ratio = req/s ÷ the in-process limit at the same worker count, re-measured right after the cell)",
        ["endpoint", "workers", "concurrency", "requests", "req/s", "p50 ms", "p99 ms", "2xx", "socket errors",
         "connections per worker", "limit req/s", "ratio"],
        rows,
    )  # fmt: skip


def _split(counts: list[int] | None) -> str:
    return "—" if counts is None else "/".join(str(n) for n in counts)


# --- 3. upload storm --------------------------------------------------------------------------------


class HealthProber:
    """GET /healthz every ``interval_s`` (at once when the previous probe took longer: probes never overlap).

    ``keep_alive`` False opens a new connection per probe, as a load balancer's or kubelet's check does,
    so a probe also waits for the server to accept it; True reuses one connection (reopened after an
    error), which measures the event loop alone.
    """

    def __init__(self, port: int, interval_s: float, *, keep_alive: bool, timeout_s: float = 5.0) -> None:
        self.port = port
        self.interval_s = interval_s
        self.keep_alive = keep_alive
        self.timeout_s = timeout_s
        self.latencies_ms: list[float] = []
        self.outcomes: Counter[str] = Counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._probe, daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=self.timeout_s + 5)

    def _probe(self) -> None:
        connection: http.client.HTTPConnection | None = None
        due = time.perf_counter()
        while not self._stop.is_set():
            start = time.perf_counter()
            try:
                if connection is None:
                    connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=self.timeout_s)
                connection.request("GET", "/healthz")
                response = connection.getresponse()
                response.read()
                self.outcomes[str(response.status)] += 1
                if response.status == 200:
                    self.latencies_ms.append((time.perf_counter() - start) * 1000.0)
            except OSError as error:  # refused, reset or timed out: a probe that did not answer
                self.outcomes[type(error).__name__] += 1
                if connection is not None:
                    connection.close()
                connection = None
            if not self.keep_alive and connection is not None:
                connection.close()
                connection = None
            due += self.interval_s
            time.sleep(max(0.0, due - time.perf_counter()))
        if connection is not None:
            connection.close()

    def summary(self) -> dict[str, Any]:
        probes = self.latencies_ms
        return {
            "keep_alive": self.keep_alive, "probes": sum(self.outcomes.values()),
            "answered": self.outcomes.get("200", 0), "outcomes": dict(self.outcomes), "ms": summarize(probes),
            "p50_ms": float(np.percentile(probes, 50)) if probes else None,
            "p99_ms": float(np.percentile(probes, 99)) if probes else None,
        }  # fmt: skip


def probe_healthz_main() -> None:
    """The probers' process (:func:`bench_storm`): both probers from start until a line arrives on stdin.

    Arguments: ``port interval_s``. Prints ``ready`` once probing, then the summaries as one JSON line.
    """
    port, interval_s = int(sys.argv[1]), float(sys.argv[2])
    with (
        HealthProber(port, interval_s, keep_alive=False) as fresh,
        HealthProber(port, interval_s, keep_alive=True) as kept,
    ):
        print("ready", flush=True)
        sys.stdin.readline()
    print(json.dumps({"healthz": fresh.summary(), "healthz_keep_alive": kept.summary()}), flush=True)


def bench_storm(config: HttpBenchConfig, fixtures: Fixtures, workdir: Path) -> dict[str, Any]:
    """Clients uploading 8 MP frames back to back while two probers check /healthz (module docstring, 3).

    The uploaders are Python threads (:func:`_run_python`): each sends its next frame as soon as the last was answered, stops
    sending at the end of the run, and waits for the answer to the one in flight up to the client
    timeout, so a request the server leaves hanging shows as a timeout. The probers run in a process of
    their own (:func:`probe_healthz_main`), so they share no interpreter lock with the uploaders.
    """
    with Server(config.storm_workers, fixtures.database_url, workdir, max_heavy_requests=None) as server:
        command = [sys.executable, "-c", "from app.bench.http import probe_healthz_main; probe_healthz_main()",
                   str(server.port), str(config.storm_probe_interval_s)]  # fmt: skip
        probers = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            cwd=Path(__file__).resolve().parents[2],
        )  # fmt: skip
        assert probers.stdin is not None and probers.stdout is not None
        try:
            if probers.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the /healthz probers did not start ({probers.wait(10)})")
            uploads = _run_python(
                server.base_url, fixtures.storm, fixtures.key, config.storm_clients,
                float(config.storm_duration_s), config.storm_timeout_s,
            )  # fmt: skip
            answer, _ = probers.communicate("stop\n", timeout=60)
            probes = json.loads(answer)
        finally:
            if probers.poll() is None:
                probers.kill()
                probers.wait()
    statuses, errors = uploads["statuses"], uploads["socket_errors"]
    refused = statuses.get("503", 0)
    return {
        "workers": config.storm_workers, "clients": config.storm_clients, "duration_s": uploads["duration_s"],
        "frame_bytes": len(fixtures.storm.bodies[0]), "client_timeout_s": config.storm_timeout_s,
        "max_heavy_requests": "default (VLP_MAX_HEAVY_REQUESTS unset)",
        "uploads": {
            "200": statuses.get("200", 0), "503": refused,
            "other_status": sum(n for s, n in statuses.items() if s not in ("200", "503")),
            "connection_errors": errors["connect"] + errors["read"] + errors["write"],
            "timeouts": errors["timeout"], "statuses": statuses,
            "p50_ms": uploads["p50_ms"], "p99_ms": uploads["p99_ms"],
        },
        "retry_after_503": uploads["retry_after_503"],
        "retry_after_on_every_503": uploads["retry_after_503"] == refused,
        **probes,
    }  # fmt: skip


def render_storm(section: dict[str, Any]) -> str:
    u = section["uploads"]
    rows = []
    for key, connection in (("healthz", "new"), ("healthz_keep_alive", "kept alive")):
        h = section[key]
        rows.append([
            section["workers"], section["clients"], fmt(section["duration_s"], 1, 1), u["200"], u["503"],
            "yes" if section["retry_after_on_every_503"] else "no", u["other_status"], u["connection_errors"],
            u["timeouts"], connection, f"{h['answered']}/{h['probes']}", fmt(h["p50_ms"], 1, 1),
            fmt(h["p99_ms"], 1, 1), fmt(h["ms"]["max"], 1, 1),
        ])  # fmt: skip
    return table(
        f"Upload storm: Python clients POSTing an 8 MP JPEG frame ({section['frame_bytes'] / 1e6:.2f} MB body) "
        f"back to back (timeout {section['client_timeout_s']:g} s), default heavy-request budget; GET /healthz "
        "every 20 ms (at once when the previous probe took longer) on a new connection per probe, and on one "
        "kept-alive connection, from another process",
        ["workers", "clients", "s", "200", "503", "Retry-After on every 503", "other status", "connection errors",
         "timeouts", "probe connection", "healthz answered", "healthz p50 ms", "healthz p99 ms", "healthz max ms"],
        rows,
    )  # fmt: skip


# --- targets ---------------------------------------------------------------------------------------


def _target(target: str, measured: str | None, met: bool | None) -> dict[str, Any]:
    return {"target": target, "measured": measured, "met": met}


def evaluate_targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets against this run (met: True/False; None when the run has no cell for it).

    The req/s targets take the endpoint's best concurrency at :data:`TARGET_WORKERS` workers; the route
    latency target is read at concurrency 1 (at higher concurrency p50 is mostly queueing).
    """
    cells = result["cells"]
    targets: list[dict[str, Any]] = []
    for endpoint, goal in (("pd", TARGET_PD_REQ_S), ("camera", TARGET_CAMERA_REQ_S)):
        chosen = [
            c for c in cells if c["endpoint"] == endpoint and c["workers"] == TARGET_WORKERS and c["req_s"]
        ]
        best = max(chosen, key=lambda c: c["req_s"]) if chosen else None
        at = f"at {TARGET_WORKERS} workers"
        if best is None:
            targets.append(_target(f"{endpoint} ≥ {goal:g} req/s {at}", None, None))
            targets.append(_target(f"{endpoint} ≥ {TARGET_RATIO:g} × in-process limit {at}", None, None))
            continue
        where = f" (concurrency {best['concurrency']})"
        targets.append(_target(f"{endpoint} ≥ {goal:g} req/s {at}", f"{best['req_s']:.0f} req/s{where}",
                               best["req_s"] >= goal))  # fmt: skip
        ratio = best["ratio"]
        targets.append(_target(f"{endpoint} ≥ {TARGET_RATIO:g} × in-process limit {at}",
                               None if ratio is None else f"{ratio:.2f}{where}",
                               None if ratio is None else ratio >= TARGET_RATIO))  # fmt: skip
    for c in cells:
        if c["endpoint"] == "route" and c["concurrency"] == 1 and c["p50_ms"] is not None:
            label = f"route p50 ≤ {TARGET_ROUTE_P50_MS:g} ms ({c['workers']} worker(s), concurrency 1)"
            targets.append(_target(label, f"{c['p50_ms']:.2f} ms", c["p50_ms"] <= TARGET_ROUTE_P50_MS))
    storm = result["storm"]
    during = f"during {storm['clients']} concurrent 8 MP uploads ({storm['workers']} worker(s))"
    p99 = storm["healthz"]["p99_ms"]
    answered_all = storm["healthz"]["answered"] == storm["healthz"]["probes"]
    answered = f"{storm['healthz']['answered']}/{storm['healthz']['probes']} answered"
    kept = fmt(storm["healthz_keep_alive"]["p99_ms"], 1, 1)
    targets.append(
        _target(
            f"{during}: /healthz p99 < {TARGET_HEALTHZ_P99_MS:g} ms (a new connection per probe)",
            None if p99 is None else f"{p99:.1f} ms, {answered}; kept-alive connection: {kept} ms",
            None if p99 is None else p99 < TARGET_HEALTHZ_P99_MS and answered_all,
        )
    )
    u = storm["uploads"]
    clean = u["timeouts"] == 0 and u["other_status"] == 0 and u["connection_errors"] == 0
    targets.append(_target(f"{during}: excess work gets 503 with Retry-After, never a timeout",
                           f"{u['503']} × 503, {u['timeouts']} timeouts, {u['other_status']} other statuses, "
                           f"{u['connection_errors']} connection errors",
                           clean and storm["retry_after_on_every_503"]))  # fmt: skip
    return targets


def render_targets(targets: list[dict[str, Any]]) -> str:
    status = {True: "met", False: "NOT met", None: "—"}
    rows = [[t["target"], t["measured"] or "—", status[t["met"]]] for t in targets]
    return table("Targets (reported, not asserted)", ["target", "measured", "status"], rows)
