"""The ``vlp`` command: serve, migrate, manage keys, write the OpenAPI file, load demo venues."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from app.config import Settings

if TYPE_CHECKING:
    from sqlalchemy import Engine

app = typer.Typer(
    help="Indoor visible-light positioning service.", no_args_is_help=True, add_completion=False
)
db_app = typer.Typer(help="Database migrations (Alembic).", no_args_is_help=True)
keys_app = typer.Typer(help="API keys.", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks: print a table and write JSON.", no_args_is_help=True)
calibrate_app = typer.Typer(help="Calibrate stereo rigs and store them.", no_args_is_help=True)
app.add_typer(db_app, name="db")
app.add_typer(keys_app, name="keys")
app.add_typer(bench_app, name="bench")
app.add_typer(calibrate_app, name="calibrate")

DEFAULT_OPENAPI_PATH = Path(__file__).resolve().parents[1] / "openapi" / "openapi.json"


def _settings(database_url: str | None = None) -> Settings:
    return Settings(database_url=database_url) if database_url else Settings()


def _engine(settings: Settings) -> Engine:
    from app.persistence.session import DatabaseTimeouts, make_engine

    return make_engine(settings.database_url, timeouts=DatabaseTimeouts.from_settings(settings))


DatabaseOption = Annotated[
    str | None, typer.Option("--database-url", help="Override VLP_DATABASE_URL.", show_default=False)
]


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Bind address (VLP_HOST).")] = None,
    port: Annotated[int | None, typer.Option(help="Port (VLP_PORT).")] = None,
    workers: Annotated[
        int | None,
        typer.Option(min=1, max=64, help="Worker processes (VLP_WORKERS); one per core is typical."),
    ] = None,
    migrate_first: Annotated[
        bool,
        typer.Option(
            "--migrate", help="Migrate the database first (single-box use; replicas: `vlp db upgrade`)."
        ),
    ] = False,
    demo: Annotated[
        bool, typer.Option("--demo", help="Migrate, load the demo venues and print keys first.")
    ] = False,
    database_url: DatabaseOption = None,
) -> None:
    """Serve the API. The database must be migrated (`vlp db upgrade`, or `--migrate` / `--demo` here)."""
    import os
    import tempfile

    from app.main import run
    from app.persistence import migrate

    settings = _settings(database_url)
    overrides = {k: v for k, v in {"host": host, "port": port, "workers": workers}.items() if v is not None}
    if overrides:
        settings = settings.model_copy(update=overrides)
    engine = _engine(settings)
    try:
        if migrate_first or demo:
            migrate.upgrade(engine)
        state = migrate.schema_state(engine)
        if not state.may_serve:
            typer.echo(f"error: not serving: {state.explain()}", err=True)
            raise typer.Exit(2)
        if state.status == "ahead":
            typer.echo(f"warning: {state.explain()}; serving anyway", err=True)
        if demo:
            _load_demo(engine, settings)
    finally:
        engine.dispose()
    # worker processes read their settings from the environment: export what the options changed, and
    # keep OpenMP/BLAS pools at one thread per process before any worker loads numpy
    os.environ["VLP_DATABASE_URL"] = settings.database_url
    os.environ["VLP_HOST"], os.environ["VLP_PORT"] = settings.host, str(settings.port)
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, str(settings.compute_threads))
    if settings.workers > 1 and not os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        # every worker writes its metrics here; /metrics sums them (app/observability.py)
        os.environ["PROMETHEUS_MULTIPROC_DIR"] = tempfile.mkdtemp(prefix="vlp-metrics-")
    typer.echo(
        f"serving on http://{settings.host}:{settings.port} with {settings.workers} worker(s)  "
        f"(docs: /docs, database: {engine.dialect.name})"
    )
    run(settings, workers=settings.workers)


@app.command("demo")
def demo_command(database_url: DatabaseOption = None) -> None:
    """Load the three papers' rooms as demo venues (idempotent) and print one key per role."""
    from app.persistence import migrate

    settings = _settings(database_url)
    engine = _engine(settings)
    migrate.upgrade(engine)
    _load_demo(engine, settings)
    engine.dispose()


def _load_demo(engine: Engine, settings: Settings) -> None:
    from app.persistence.session import make_session_factory, session_scope
    from app.services.demo import load_demo

    with session_scope(make_session_factory(engine)) as session:
        result = load_demo(session)
    for name in result.venues_created:
        typer.echo(f"created demo venue: {name}")
    for name in result.venues_present:
        typer.echo(f"demo venue already present: {name}")
    typer.echo("API keys for the demo (shown once; send as the X-API-Key header):")
    for role, key in result.keys.items():
        typer.echo(f"  {role:<7} {key}")
    viewer = result.keys.get("viewer")
    if viewer:
        typer.echo(f"try: curl -H 'X-API-Key: {viewer}' http://{settings.host}:{settings.port}/v1/venues")


@db_app.command("upgrade")
def db_upgrade(
    revision: str = "head",
    database_url: DatabaseOption = None,
    lock_wait_s: Annotated[
        float, typer.Option(help="PostgreSQL: wait this long for another migration holding the lock (s).")
    ] = 600.0,
) -> None:
    """Migrate the database (the deploy step; safe to run from several replicas at once on PostgreSQL)."""
    from app.persistence import migrate

    engine = _engine(_settings(database_url))
    try:
        migrate.upgrade(engine, revision, lock_wait_s=lock_wait_s)
        typer.echo(f"database at revision {migrate.current_revision(engine)}")
    except TimeoutError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(3) from error
    finally:
        engine.dispose()


@db_app.command("downgrade")
def db_downgrade(revision: str, database_url: DatabaseOption = None) -> None:
    """Revert migrations down to REVISION ('base' removes every table)."""
    from app.persistence import migrate

    engine = _engine(_settings(database_url))
    migrate.downgrade(engine, revision)
    typer.echo(f"database at revision {migrate.current_revision(engine) or 'base'}")


@keys_app.command("create")
def keys_create(
    name: Annotated[str, typer.Option(help="Who or what uses the key.")],
    role: Annotated[str, typer.Option(help="admin, device or viewer.")],
    database_url: DatabaseOption = None,
) -> None:
    """Create an API key and print it (it is stored hashed and cannot be shown again)."""
    from app.errors import VlpError
    from app.persistence.session import make_session_factory, session_scope
    from app.services import api_keys

    engine = _engine(_settings(database_url))
    with session_scope(make_session_factory(engine)) as session:
        try:
            row, key = api_keys.create_key(session, name=name, role=role)
        except VlpError as error:
            typer.echo(f"error: {error.detail}", err=True)
            raise typer.Exit(2) from error
        typer.echo(f"created key {row.id} ({row.role}, {row.name}):")
        typer.echo(key)


@keys_app.command("list")
def keys_list(database_url: DatabaseOption = None) -> None:
    """List keys (prefix, role, name, state) — never the keys themselves."""
    from app.persistence.session import make_session_factory, session_scope
    from app.services import api_keys

    engine = _engine(_settings(database_url))
    with session_scope(make_session_factory(engine)) as session:
        for row in api_keys.list_keys(session):
            state = f"revoked {row.revoked_at:%Y-%m-%d %H:%M}" if row.revoked_at else "active"
            typer.echo(f"{row.id:>4}  {row.prefix}…  {row.role:<7} {state:<24} {row.name}")


@keys_app.command("revoke")
def keys_revoke(
    key: Annotated[str, typer.Argument(help="Key id or its shown prefix.")],
    database_url: DatabaseOption = None,
) -> None:
    """Revoke a key by id or prefix; requests with it get 401 from then on."""
    from app.errors import VlpError
    from app.persistence.session import make_session_factory, session_scope
    from app.services import api_keys

    engine = _engine(_settings(database_url))
    with session_scope(make_session_factory(engine)) as session:
        try:
            row = api_keys.revoke_key(session, key)
        except VlpError as error:
            typer.echo(f"error: {error.detail}", err=True)
            raise typer.Exit(2) from error
        typer.echo(f"revoked key {row.id} ({row.role}, {row.name})")


@app.command("openapi")
def openapi_command(
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Where to write the spec.")
    ] = DEFAULT_OPENAPI_PATH,
) -> None:
    """Write the OpenAPI document (the committed openapi/openapi.json is checked against it by a test)."""
    from app.main import create_app

    spec = create_app(Settings()).openapi()
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(render_openapi(spec))
    typer.echo(f"wrote {output}")


@bench_app.command("camera")
def bench_camera(
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    frames_per_distance: Annotated[int, typer.Option(help="Frames per distance (decode rate).")] = 50,
    poses: Annotated[int, typer.Option(help="Random poses (positioning error).")] = 300,
    timing_frames: Annotated[int, typer.Option(help="Frames per timing row.")] = 20,
    http: Annotated[bool, typer.Option(help="Also measure end-to-end HTTP latency.")] = True,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 20221019,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/camera.json"),
    scene_set: Annotated[
        str,
        typer.Option(
            "--set",
            help="current (our plain simulator), realistic (frames as hard as real optics) or all.",
        ),
    ] = "all",
    realistic_frames: Annotated[int, typer.Option(help="Realistic frames per scene.")] = 150,
) -> None:
    """Camera VLP: decode rate vs distance, positioning error, time per frame, HTTP latency, realistic set."""
    from app.bench import camera, camera_realistic

    if scene_set not in ("current", "realistic", "all"):
        raise typer.BadParameter("--set must be current, realistic or all")
    sets = camera.SETS if scene_set == "all" else (scene_set,)

    if smoke:
        config = camera.SMOKE
        if not http:
            config = camera.BenchConfig(**{**config.__dict__, "http": False})
    else:
        config = camera.BenchConfig(
            frames_per_distance=frames_per_distance,
            poses=poses,
            timing_frames=timing_frames,
            seed=seed,
            http=http,
        )
    realistic = (
        camera_realistic.REALISTIC_SMOKE
        if smoke
        else camera_realistic.RealisticConfig(frames_per_scene=realistic_frames)
    )
    camera.run(config, out, sets=sets, realistic=realistic)


@bench_app.command("navigation")
def bench_navigation(
    routes: Annotated[int, typer.Option(help="Routes per network.")] = 500,
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/navigation.json"),
) -> None:
    """Navigation: Paper A's grid planner vs our graph planner, and a 1,000-node corridor network."""
    from app.bench import navigation

    navigation.run(5 if smoke else routes, out)


@bench_app.command("pd")
def bench_pd(
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    snr_db: Annotated[
        list[float] | None, typer.Option("--snr-db", help="Electrical SNR per LED (repeatable).")
    ] = None,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/pd.json"),
    scene: Annotated[
        str,
        typer.Option(
            "--scene",
            help="paper-c (Paper C's grid), realistic (robot runs as hard as real RSS logs) or all.",
        ),
    ] = "all",
    runs: Annotated[int, typer.Option(help="Realistic robot runs per venue.")] = 6,
) -> None:
    """Photodiode: Paper C's 200-point experiment (immune vs lsq vs trilateration, with the CRLB) and the
    realistic robot runs (model error, drift, tilt, blocked LEDs)."""
    from app.bench import pd, pd_realistic

    if scene not in ("paper-c", "realistic", "all"):
        raise typer.BadParameter("--scene must be paper-c, realistic or all")
    config = pd.SMOKE if smoke else pd.PdBenchConfig()
    if snr_db:
        config = pd.PdBenchConfig(**{**config.__dict__, "snrs_db": tuple(snr_db)})
    realistic = (
        pd_realistic.REALISTIC_PD_SMOKE if smoke else pd_realistic.RealisticPdConfig(runs_per_scene=runs)
    )
    pd.run(config if scene != "realistic" else None, out, realistic=realistic if scene != "paper-c" else None)


@bench_app.command("stream")
def bench_stream(
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    devices: Annotated[int, typer.Option(help="Simulated devices streaming photodiode fixes.")] = 200,
    rate_hz: Annotated[float, typer.Option(help="Fixes per second per device.")] = 10.0,
    duration_s: Annotated[float, typer.Option(help="Seconds of streaming.")] = 10.0,
    dashboards: Annotated[int, typer.Option(help="Dashboards watching the venue.")] = 10,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/stream.json"),
) -> None:
    """Live positioning: device streams and dashboards under load, and the tracking gain on a moving robot."""
    from app.bench import stream

    config = (
        stream.STREAM_SMOKE
        if smoke
        else stream.StreamBenchConfig(
            devices=devices, rate_hz=rate_hz, duration_s=duration_s, dashboards=dashboards
        )
    )
    stream.run(config, out, out.parent / "work")


@bench_app.command("http")
def bench_http(
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    duration_s: Annotated[int, typer.Option(help="Seconds per throughput cell.")] = 5,
    database_url: Annotated[
        str | None,
        typer.Option(
            help="Serve this (migrated here) database instead of a fresh SQLite file.", show_default=False
        ),
    ] = None,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/http.json"),
) -> None:
    """The service over HTTP: PD fix, camera fix (1080p JPEG) and route at 1 and 2 workers, an upload storm."""
    import dataclasses

    from app.bench import http

    config = (
        http.SMOKE
        if smoke
        else dataclasses.replace(http.HttpBenchConfig(), duration_s=duration_s, database_url=database_url)
    )
    http.run(config, out, out.parent / "work-http")


@bench_app.command("provision")
def bench_provision(
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    leds: Annotated[int, typer.Option(help="LEDs in the venue.")] = 200,
    controllers: Annotated[int, typer.Option(help="Emulated controllers the LEDs are wired to.")] = 10,
    loss: Annotated[
        list[float] | None, typer.Option(help="Frame loss per direction (repeatable; default 0 and 0.05).")
    ] = None,
    repeats: Annotated[int, typer.Option(help="Runs per loss (medians are reported).")] = 3,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/provision.json"),
) -> None:
    """Provisioning: push a venue's map to emulated TCP controllers with injected loss; time and verify."""
    from app.bench import provision

    if smoke:
        config = provision.PROVISION_SMOKE
    else:
        config = provision.ProvisionBenchConfig(
            leds=leds, controllers=controllers, losses=tuple(loss or (0.0, 0.05)), repeats=repeats
        )
    provision.run(config, out)


@bench_app.command("stereo")
def bench_stereo(
    smoke: Annotated[bool, typer.Option("--smoke", help="A tiny run (CI smoke test).")] = False,
    out: Annotated[Path, typer.Option(help="JSON output file.")] = Path("bench-results/stereo.json"),
) -> None:
    """Stereo: Paper B's grid, magnet and ranging tests in simulation, Paper B's method against ours."""
    from app.bench import stereo

    stereo.run(stereo.STEREO_SMOKE if smoke else stereo.StereoBenchConfig(), out)


@bench_app.command("report")
def bench_report(
    results: Annotated[
        Path | None, typer.Option(help="Directory of the committed benchmark JSON (default docs/benchmarks).")
    ] = None,
    readme: Annotated[
        Path | None, typer.Option(help="The README to render into (default README.md).")
    ] = None,
    check: Annotated[
        bool, typer.Option("--check", help="Only check; exit 1 when the README is stale.")
    ] = False,
) -> None:
    """Render the README's benchmark tables from the committed benchmark JSON."""
    from app.bench import report

    results_dir = results or report.DEFAULT_RESULTS_DIR
    readme_path = readme or report.DEFAULT_README
    current = readme_path.read_text()
    rendered = report.render_readme(current, results_dir)
    regions = ", ".join(report.readme_regions(current)) or "none"
    if check:
        if rendered != current:
            typer.echo(f"{readme_path} is stale: run `vlp bench report` (regions: {regions})", err=True)
            raise typer.Exit(1)
        typer.echo(f"{readme_path} matches {results_dir} (regions: {regions})")
        return
    readme_path.write_text(rendered)
    typer.echo(f"rendered {readme_path} from {results_dir} (regions: {regions})")


@app.command("controller-sim")
def controller_sim(
    tcp: Annotated[
        str | None, typer.Option(help="Serve on HOST:PORT (with --count N: N controllers on PORT, PORT+1 …).")
    ] = "127.0.0.1:4001",
    pty: Annotated[
        bool, typer.Option("--pty", help="Also serve each controller on a pseudo-terminal.")
    ] = False,
    count: Annotated[int, typer.Option(min=1, max=256, help="How many controllers to emulate.")] = 1,
    channels: Annotated[int, typer.Option(min=1, max=4096, help="LED channels per controller.")] = 16,
    model: Annotated[str, typer.Option(help="Model name the controllers identify as.")] = "VLP-EMU",
    firmware: Annotated[str, typer.Option(help="Firmware version they report.")] = "1.0.0",
    faults: Annotated[
        str,
        typer.Option(
            help="Injected faults, e.g. 'drop_request=0.05,drop_reply=0.05,delay=0.1,delay_s=0.3,corrupt_reply=0.02,"
            "disconnect_mid_frame=0.01,reboot=0.005,ack_without_apply=0.01' (probabilities per frame)."
        ),
    ] = "",
    seed: Annotated[int | None, typer.Option(help="Seed of the fault draws.")] = None,
) -> None:
    """Emulate LED transmitter controllers speaking the controller protocol (README, "Controller protocol")."""
    import time

    from app.provisioning.emulator import EmulatedController, Faults, PtyEndpoint, TcpEndpoint

    try:
        fault_plan = Faults.parse(faults)
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--faults") from None
    endpoints: list[TcpEndpoint | PtyEndpoint] = []
    host, port = (tcp.rsplit(":", 1) + ["0"])[:2] if tcp else ("", "0")
    for index in range(count):
        controller = EmulatedController(
            channels,
            model=model,
            firmware=firmware,
            faults=fault_plan,
            seed=None if seed is None else seed + index,
        )
        if tcp:
            endpoint = TcpEndpoint(controller, host, int(port) + index if int(port) else 0).start()
            endpoints.append(endpoint)
            typer.echo(f"controller {index + 1}: {endpoint.address}")
        if pty:
            device = PtyEndpoint(controller).start()
            endpoints.append(device)
            typer.echo(f"controller {index + 1}: {device.device}")
    if not endpoints:
        raise typer.BadParameter("give --tcp HOST:PORT and/or --pty")
    typer.echo("serving; Ctrl-C stops")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        for running in endpoints:
            running.stop()


@app.command("provision")
def provision_command(
    venue_id: Annotated[int, typer.Argument(help="The venue whose LED map to push.")],
    led: Annotated[list[int] | None, typer.Option("--led", help="Push only this LED (repeatable).")] = None,
    database_url: DatabaseOption = None,
) -> None:
    """Run a provisioning job from the command line, with a progress bar; exit 1 if any LED failed."""
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from app.errors import VlpError
    from app.persistence.session import make_session_factory, session_scope
    from app.services import provisioning

    settings = _settings(database_url)
    engine = _engine(settings)
    factory = make_session_factory(engine)
    runner = provisioning.ProvisioningRunner(factory, settings)
    try:
        with session_scope(factory) as session:
            job = provisioning.create_job(session, venue_id, led)
            job_id, total = job.id, len(job.items)
    except VlpError as error:
        typer.echo(f"error: {error.detail}", err=True)
        raise typer.Exit(2) from None
    future = runner.submit(job_id)
    columns = (TextColumn("job {task.fields[job]}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn())  # fmt: skip
    with Progress(*columns) as progress:
        task = progress.add_task("provision", total=total, job=job_id, failed=0)
        while True:
            with session_scope(factory) as session:
                job = provisioning.get_job(session, venue_id, job_id)
                counts = {
                    s: sum(item.status == s for item in job.items) for s in ("done", "failed", "skipped")
                }
                finished = job.status in ("succeeded", "failed")
            progress.update(task, completed=sum(counts.values()), failed=counts["failed"])
            if finished or future.done():
                break
            time.sleep(0.2)
    future.result()
    with session_scope(factory) as session:
        job = provisioning.get_job(session, venue_id, job_id)
        typer.echo(f"job {job_id}: {job.status}" + (f" ({job.detail})" if job.detail else ""))
        for item in job.items:
            if item.status != "done":
                typer.echo(
                    f"  LED {item.led_id} ({item.led_label or 'no label'}): {item.status}: {item.reason}"
                )
        failed = job.status == "failed"
    runner.shutdown()
    engine.dispose()
    if failed:
        raise typer.Exit(1)


@calibrate_app.command("stereo")
def calibrate_stereo(
    name: Annotated[
        str, typer.Option(help="The rig's name; its cameras become 'NAME (left)', 'NAME (right)'.")
    ],
    row_time_us: Annotated[
        float,
        typer.Option(
            "--row-time-us",
            help="Both cameras' rolling-shutter row time (µs); chessboards do not measure it (the camera "
            "profile's calibration endpoint does, from frames of a known lamp).",
        ),
    ],
    left: Annotated[
        str | None,
        typer.Option(help="Glob of the left images, quoted: 'dir/left*.png' (paired in sorted order)."),
    ] = None,
    right: Annotated[
        str | None, typer.Option(help="Glob of the right images, quoted: 'dir/right*.png'.")
    ] = None,
    pattern: Annotated[
        str, typer.Option(help="Inner corners COLUMNSxROWS, e.g. 9x6 (squares − 1 each way).")
    ] = "9x6",
    square_mm: Annotated[float | None, typer.Option("--square-mm", help="Side of one square (mm).")] = None,
    fix_k3: Annotated[bool, typer.Option("--fix-k3", help="Keep each lens's k3 at 0 (few images).")] = False,
    from_file: Annotated[
        list[Path] | None,
        typer.Option(
            "--from-file",
            help="An OpenCV stereoCalibrate file (cv2.FileStorage YAML, JSON or XML) instead of images; "
            "repeat it for separate intrinsics and extrinsics files.",
        ),
    ] = None,
    translation_unit: Annotated[
        str, typer.Option("--translation-unit", help="Unit of T in the file: m, or mm (mm squares).")
    ] = "m",
    image_size: Annotated[
        str | None, typer.Option("--image-size", help="WIDTHxHEIGHT (px), for a file that gives none.")
    ] = None,
    imu_rotation: Annotated[
        str | None,
        typer.Option(
            "--imu-rotation",
            help="How the rig sits on the IMU: upward (optical axes up, image top forward) or identity. "
            "Default: the file's R_imu_rig / T_imu_cam if it has one, else upward.",
        ),
    ] = None,
    exposure_us: Annotated[
        float | None, typer.Option("--exposure-us", help="Both cameras' exposure (µs).")
    ] = None,
    readout_axis: Annotated[
        str, typer.Option("--readout-axis", help="rows, or columns (sideways sensor).")
    ] = "rows",
    max_sync_skew_ms: Annotated[
        float | None,
        typer.Option("--max-sync-skew-ms", help="Most a pair's capture times may differ (ms); default 5."),
    ] = None,
    output: Annotated[
        Path | None, typer.Option("--output", help="Also write the calibration as OpenCV YAML (.json: JSON).")
    ] = None,
    database_url: DatabaseOption = None,
) -> None:
    """Calibrate a stereo rig from chessboard image pairs (or read an OpenCV file) and store it.

    T is stored in metres with OpenCV's sign: p_right = R·p_left + T (a right camera on the +x side: T ≈ −x).
    """
    import glob
    import os
    from collections.abc import Iterator

    import cv2
    import numpy as np

    from app.algorithms.stereo import calibration as stereo
    from app.algorithms.stereo.rig import R_IMU_RIG_UPWARD
    from app.errors import VlpError
    from app.persistence.session import make_session_factory, session_scope
    from app.services.stereo_calibration import store_stereo_calibration

    def size_option(value: str, option: str) -> tuple[int, int]:
        parts = value.lower().replace("×", "x").split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() and int(p) > 0 for p in parts):
            raise typer.BadParameter(f"{option} must be two positive whole numbers AxB, got {value!r}")
        return int(parts[0]), int(parts[1])

    if imu_rotation not in (None, "upward", "identity"):
        raise typer.BadParameter("--imu-rotation must be upward or identity")
    if translation_unit not in ("m", "mm"):
        raise typer.BadParameter("--translation-unit must be m or mm")
    if readout_axis not in ("rows", "columns"):
        raise typer.BadParameter("--readout-axis must be rows or columns")
    from_images = left is not None or right is not None or square_mm is not None
    if from_file and from_images:
        raise typer.BadParameter("give either --from-file or --left/--right/--square-mm, not both")
    if not from_file and (left is None or right is None or square_mm is None):
        raise typer.BadParameter("give --left, --right and --square-mm (chessboard pairs), or --from-file")

    calibration: stereo.StereoCalibration
    try:
        if from_file:
            merged: dict[str, object] = {}
            for path in from_file:
                fmt = {".json": "json", ".xml": "xml", ".yaml": "yaml", ".yml": "yaml"}.get(
                    path.suffix.lower()
                )
                try:
                    text = path.read_text(encoding="utf-8-sig")
                except (OSError, UnicodeDecodeError) as error:
                    raise ValueError(f"cannot read {path}: {error}") from error
                try:
                    parsed = stereo.parse_opencv_storage(text, fmt=fmt)  # type: ignore[arg-type]
                except ValueError as error:
                    raise ValueError(f"{path}: {error}") from error
                for key in parsed.keys() & merged.keys():
                    raise ValueError(f"{key} is given in more than one of the files")
                merged.update(parsed)
            calibration = stereo.stereo_calibration_from_mapping(
                merged,
                translation_unit=translation_unit,  # type: ignore[arg-type]
                image_size_px=None if image_size is None else size_option(image_size, "--image-size"),
            )
        else:
            assert left is not None and right is not None and square_mm is not None
            columns, rows = size_option(pattern, "--pattern")
            left_paths = sorted(glob.glob(os.path.expanduser(left)))
            right_paths = sorted(glob.glob(os.path.expanduser(right)))
            for option, paths, given in (("--left", left_paths, left), ("--right", right_paths, right)):
                if not paths:
                    raise typer.BadParameter(f"{option}: no files match {given!r}")
            if len(left_paths) != len(right_paths):
                raise typer.BadParameter(
                    f"{len(left_paths)} left and {len(right_paths)} right images: they are paired in sorted "
                    "order, so there must be as many of each"
                )

            def greys(paths: list[str]) -> Iterator[np.ndarray]:
                for path in paths:
                    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
                    if image is None:
                        raise ValueError(f"cannot read the image {path}")
                    yield image

            typer.echo(
                f"{len(left_paths)} image pairs, board of {columns}×{rows} inner corners, {square_mm:g} mm"
            )
            result = stereo.calibrate_stereo_from_pairs(
                greys(left_paths), greys(right_paths), (columns, rows), square_mm * 1e-3, fix_k3=fix_k3
            )
            for view in result.pairs:
                shown = f"pair {view.index + 1}: {Path(left_paths[view.index]).name} + "
                shown += f"{Path(right_paths[view.index]).name}: "
                if view.used:
                    errors = ""
                    if view.left_rms_px is not None and view.right_rms_px is not None:
                        errors = f" (RMS {view.left_rms_px:.3f} / {view.right_rms_px:.3f} px)"
                    shown += "used" + errors + (f"; {view.reason}" if view.reason else "")
                else:
                    shown += f"not used: {view.reason}"
                typer.echo(shown)
            for role, views, rms in (
                ("left", result.left_views, result.left_rms_px),
                ("right", result.right_views, result.right_rms_px),
            ):
                if rms is not None:
                    typer.echo(f"{role} camera: intrinsics from {views} images, RMS {rms:.3f} px")
            if not result.success or result.calibration is None:
                typer.echo(f"calibration failed: {result.reason}", err=True)
                raise typer.Exit(1)
            typer.echo(f"stereo: {result.pairs_used} pairs used, RMS {result.rms_px:.3f} px")
            calibration = result.calibration
    except ValueError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None

    centre_mm = ", ".join(f"{v * 1e3:.1f}" for v in calibration.right_centre_rig_m)
    typer.echo(
        f"baseline {calibration.baseline_m * 1e3:.1f} mm; the right camera at ({centre_mm}) mm in the left "
        f"camera's frame; R turns {np.degrees(np.linalg.norm(cv2.Rodrigues(calibration.R)[0])):.2f}°"
    )
    if imu_rotation is not None:
        R_imu_rig = R_IMU_RIG_UPWARD if imu_rotation == "upward" else np.eye(3)
        typer.echo(f"IMU rotation: {imu_rotation}")
    elif calibration.R_imu_rig is not None:
        R_imu_rig = calibration.R_imu_rig
        typer.echo("IMU rotation: from the file")
    else:
        R_imu_rig = R_IMU_RIG_UPWARD
        typer.echo("IMU rotation: upward (the default; --imu-rotation sets it)")
    if output is not None:
        fmt_out = "json" if output.suffix.lower() == ".json" else "yaml"
        written = stereo.StereoCalibration(
            calibration.left, calibration.right, calibration.R, calibration.T_m, R_imu_rig=R_imu_rig
        )
        text = stereo.write_opencv_stereo_calibration(written, fmt=fmt_out)  # type: ignore[arg-type]
        output.write_text(text)
        typer.echo(f"wrote {output}")

    engine = _engine(_settings(database_url))
    try:
        with session_scope(make_session_factory(engine)) as session:
            try:
                rig = store_stereo_calibration(
                    session,
                    calibration,
                    name=name,
                    row_time_us=row_time_us,
                    R_imu_rig=R_imu_rig,
                    exposure_us=exposure_us,
                    readout_axis=readout_axis,  # type: ignore[arg-type]
                    max_sync_skew_ms=max_sync_skew_ms,
                )
            except VlpError as error:
                typer.echo(f"error: {error.detail}", err=True)
                raise typer.Exit(2) from error
            typer.echo(
                f"stored stereo rig {rig.id} ({rig.name}) with camera profiles {rig.left_camera_id} (left) "
                f"and {rig.right_camera_id} (right)"
            )
    finally:
        engine.dispose()


def render_openapi(spec: dict[str, object]) -> str:
    return json.dumps(spec, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main() -> None:
    app()


if __name__ == "__main__":
    main()
