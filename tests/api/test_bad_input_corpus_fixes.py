"""A corpus of hostile but well-formed requests to the fix side: no input gives a 500 or silent nonsense.

Each row of the tables below is one request to ``POST /fixes/camera`` (multipart), ``POST /fixes/pd`` or
``POST /leds/calibrate`` on the demo venues (Paper A's room for camera frames, Paper C's room for
photodiode powers). Every response must be either a 200 fix / no-fix whose every number is finite (a
fix has three numeric coordinates; a no-fix a reason) or a 4xx ``application/problem+json`` — never a
status ≥ 500. Rows that reproduce a reported bug also pin the exact answer. A calibration that is
refused, or does not fit, leaves the stored LED map exactly as it was (read before and after).

The service (database, demo venues, keys) is built once per module and backend, so the ~200 rows run in
seconds; rows that store something (none should) would show up in the before/after snapshots.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.algorithms import geometry
from app.config import Settings
from app.main import create_app
from app.persistence.base import Base
from app.persistence.session import make_engine, make_session_factory, session_scope
from app.services import api_keys
from app.services.demo import load_demo
from app.simulation.camera import SimOptions, hd_camera, simulate_frame
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_cdma_stream, simulate_powers
from app.simulation.scenes import paper_a_room, scene_leds
from tests.helpers.api import PROBLEM_JSON, snapshot
from tests.helpers.database import Database, Keys

CAMERA = hd_camera()
NAN, INF = math.nan, math.inf
#: values no numeric field may take (JSON NaN / Infinity literals) and extreme finite ones
NON_FINITE = (NAN, INF, -INF)
EXTREME = (1e308, -1e308, 1e-300, -1e-300)


@dataclass
class Service:
    client: TestClient
    keys: Keys
    venue_a: int  #: Paper A's room (camera)
    venue_c: int  #: Paper C's room (photodiode)
    profile_id: int  #: the simulator's 1080p camera as a stored profile
    leds_c: list[dict[str, Any]]


@pytest.fixture(scope="module")
def service(database_template: Database, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """One database (per backend) with the demo venues, keys and a camera profile, for the whole module."""
    if database_template.backend == "sqlite":
        path = tmp_path_factory.mktemp("corpus") / "corpus.sqlite3"
        shutil.copyfile(Path(database_template.url.removeprefix("sqlite:///")), path)
        url, engine = f"sqlite:///{path}", make_engine(f"sqlite:///{path}")
    else:  # the next test's `database` fixture truncates again before it runs
        url, engine = database_template.url, database_template.engine
        tables = ", ".join(f'"{t.name}"' for t in Base.metadata.sorted_tables)
        with engine.begin() as connection:
            connection.execute(text(f"TRUNCATE {tables} RESTART IDENTITY CASCADE"))
    headers = {}
    with session_scope(make_session_factory(engine)) as session:
        load_demo(session, make_keys=False)
        for role in api_keys.ROLES:
            headers[role] = {"X-API-Key": api_keys.create_key(session, name=f"corpus {role}", role=role)[1]}
    keys = Keys(**headers)
    settings = Settings(database_url=url, log_json=False, bootstrap_admin_key=None, auth_enabled=True)
    with TestClient(create_app(settings)) as client:
        venues = {v["name"]: v["id"] for v in client.get("/v1/venues", headers=keys.viewer).json()["items"]}
        profile = client.post(
            "/v1/camera-profiles", json={"name": "corpus hd", **camera_body()}, headers=keys.admin
        )
        assert profile.status_code == 201, profile.text
        leds_c = client.get(f"/v1/venues/{venues['Paper C room']}/leds", headers=keys.viewer).json()["leds"]
        yield Service(
            client, keys, venues["Paper A room"], venues["Paper C room"], profile.json()["id"], leds_c
        )
    if database_template.backend == "sqlite":
        engine.dispose()


# --- what every answer must look like -------------------------------------------------------------------


def _no_constant(name: str) -> float:
    raise AssertionError(f"the response carries the JSON constant {name}")


def _numbers(value: Any) -> Iterator[float]:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        yield float(value)
    elif isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, list):
        for v in value:
            yield from _numbers(v)


def assert_sane(response: Any, expect: int | None = None) -> dict[str, Any]:
    """A 200 fix/no-fix with finite numbers, or a 4xx problem+json (``expect``: the exact status)."""
    assert response.status_code < 500, response.text
    if expect is not None:
        assert response.status_code == expect, response.text
    body = json.loads(response.text, parse_constant=_no_constant)
    if response.status_code != 200:
        assert 400 <= response.status_code < 500, response.text
        assert response.headers["content-type"].startswith(PROBLEM_JSON)
        assert body["status"] == response.status_code and body["detail"]
        return body
    assert all(math.isfinite(v) for v in _numbers(body)), body
    return body


def assert_sane_fix(response: Any, expect: int | None = None) -> dict[str, Any]:
    body = assert_sane(response, expect)
    if response.status_code == 200:
        position = body["position"]
        if position is None:
            assert body["no_fix_reason"] and body["uncertainty"] is None and body["heading_deg"] is None, body
            assert not any(led["used"] for led in body["leds"]), body
        else:
            assert all(isinstance(position[k], (int, float)) for k in ("x_m", "y_m", "z_m")), position
            assert body["no_fix_reason"] is None
    return body


# --- camera ---------------------------------------------------------------------------------------------


def camera_body(**changes: Any) -> dict[str, Any]:
    return {
        "width_px": CAMERA.width_px, "height_px": CAMERA.height_px, "fx_px": float(CAMERA.K[0, 0]),
        "fy_px": float(CAMERA.K[1, 1]), "cx_px": float(CAMERA.K[0, 2]), "cy_px": float(CAMERA.K[1, 2]),
        "distortion": [0.0, 0.0, 0.0, 0.0], "row_time_us": CAMERA.row_time_s * 1e6,
        "exposure_us": CAMERA.exposure_s * 1e6, "R_device_cam": geometry.R_DEVICE_FRONT_CAMERA.tolist(), **changes,
    }  # fmt: skip


HEADING_DEG = 30.0
TRUTH_A = (1.9, 1.9, 1.0)


@cache
def frame() -> np.ndarray:
    """A 1080p frame of Paper A's room from (1.9, 1.9, 1.0) m, heading 30°: LEDs 5, 6 and 8 in view."""
    sim_leds, _ = scene_leds(paper_a_room())
    R = geometry.R_world_device_from_attitude(HEADING_DEG, 0.0, 0.0) @ geometry.R_DEVICE_FRONT_CAMERA
    return simulate_frame(
        CAMERA, sim_leds, R, np.array(TRUTH_A), options=SimOptions(), rng=np.random.default_rng(7)
    ).image


@cache
def png() -> bytes:
    return cv2.imencode(".png", frame())[1].tobytes()


def imu() -> dict[str, float]:
    compass = geometry.compass_from_venue_heading(HEADING_DEG, paper_a_room().y_axis_azimuth_deg)
    return {"heading_deg": compass, "pitch_deg": 0.0, "roll_deg": 0.0}


def post_frame(svc: Service, data: bytes, params: Any, venue_id: int | None = None) -> Any:
    text_params = params if isinstance(params, str) else json.dumps(params)  # NaN → the JSON literal NaN
    return svc.client.post(
        f"/v1/venues/{venue_id or svc.venue_a}/fixes/camera",
        files={"frame": ("frame.bin", data, "application/octet-stream")},
        data={"params": text_params},
        headers=svc.keys.device,
    )


def _png_claiming(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims width × height pixels (and carries nothing else)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk


def inline(**changes: Any) -> dict[str, Any]:
    return {"camera": camera_body(**changes), "imu": imu()}


@dataclass(frozen=True)
class Case:
    name: str
    send: Callable[[Service], Any]
    expect: int | None = None  #: the exact status when the row pins it; else any 200 or 4xx


def _camera_cases() -> list[Case]:
    cases = [
        Case("control: the simulated frame", lambda s: post_frame(s, png(), inline()), 200),
        Case("empty frame", lambda s: post_frame(s, b"", inline()), 422),
        Case("truncated PNG", lambda s: post_frame(s, png()[:200], inline()), 422),
        Case("PNG magic only", lambda s: post_frame(s, b"\x89PNG\r\n\x1a\n", inline()), 422),
        Case("PNG claiming 100000 × 100000 px", lambda s: post_frame(s, _png_claiming(100_000, 100_000), inline()), 413),
        Case("PNG claiming 0 × 0 px", lambda s: post_frame(s, _png_claiming(0, 0), inline()), 422),
        Case("JPEG magic then garbage", lambda s: post_frame(s, b"\xff\xd8\xff" + b"\x00" * 64, inline()), 422),
        Case("random bytes", lambda s: post_frame(s, np.random.default_rng(1).bytes(4096), inline()), 422),
        Case("raw frame one byte short", lambda s: post_frame(s, frame().tobytes()[:-1], {**inline(), "width_px": 1920, "height_px": 1080}), 422),
        Case("raw frame with only width_px", lambda s: post_frame(s, frame().tobytes(), {**inline(), "width_px": 1920}), 422),
        Case("raw frame over the pixel limit", lambda s: post_frame(s, b"\x00" * 16, {**inline(), "width_px": 20_000, "height_px": 20_000}), 413),
        Case("raw frame, right size", lambda s: post_frame(s, frame().tobytes(), {**inline(), "width_px": 1920, "height_px": 1080}), 200),
        Case("frame rotated 90° (a portrait upload: turned back)", lambda s: post_frame(s, cv2.imencode(".png", cv2.rotate(frame(), cv2.ROTATE_90_CLOCKWISE))[1].tobytes(), inline()), 200),
        Case("frame cropped (wrong aspect)", lambda s: post_frame(s, cv2.imencode(".png", frame()[:, :1500])[1].tobytes(), inline()), 422),
        Case("1 × 1 px frame", lambda s: post_frame(s, cv2.imencode(".png", np.zeros((1, 1), np.uint8))[1].tobytes(), inline()), 422),
        Case("all-white frame", lambda s: post_frame(s, cv2.imencode(".png", np.full((1080, 1920), 255, np.uint8))[1].tobytes(), inline()), 200),
        Case("noise frame", lambda s: post_frame(s, cv2.imencode(".png", np.random.default_rng(2).integers(0, 256, (1080, 1920), dtype=np.uint8))[1].tobytes(), inline()), 200),
        Case("frame downscaled 16×", lambda s: post_frame(s, cv2.imencode(".png", cv2.resize(frame(), (120, 68)))[1].tobytes(), inline()), None),
    ]  # fmt: skip
    for params in ("{", "[]", "null", '"x"', "NaN", "1e308", '{"camera": 1}', '{"camera_profile_id": "NaN"}',
                   '{"camera_profile_id": 1e308}', '{"camera_profile_id": 1, "camera": {}}', "{}", '{"imu": {}}',
                   '{"camera_profile_id": 999999}', '{"camera_profile_id": 1, "solver": "oracle"}'):  # fmt: skip
        expect = 404 if "999999" in params else 422
        cases.append(Case(f"params {params}", lambda s, p=params: post_frame(s, png(), p), expect))
    camera_fields = (
        "width_px",
        "height_px",
        "fx_px",
        "fy_px",
        "cx_px",
        "cy_px",
        "row_time_us",
        "exposure_us",
    )
    for field in camera_fields:
        for value in NON_FINITE:
            cases.append(
                Case(
                    f"camera.{field} = {value}",
                    lambda s, f=field, v=value: post_frame(s, png(), inline(**{f: v})),
                    422,
                )
            )
        for value in EXTREME:
            cases.append(
                Case(
                    f"camera.{field} = {value:g}",
                    lambda s, f=field, v=value: post_frame(s, png(), inline(**{f: v})),
                    None,
                )
            )
    for value in (*NON_FINITE, *EXTREME, 1e300, 1e4):
        cases.append(
            Case(
                f"camera.distortion[0] = {value:g}",
                lambda s, v=value: post_frame(s, png(), inline(distortion=[v, 0.0, 0.0, 0.0])),
                422 if not abs(value) <= 1e4 else None,
            )
        )
    for field in ("heading_deg", "pitch_deg", "roll_deg"):
        for value in NON_FINITE:
            cases.append(
                Case(
                    f"imu.{field} = {value}",
                    lambda s, f=field, v=value: post_frame(s, png(), {**inline(), "imu": {**imu(), f: v}}),
                    422,
                )
            )
        for value in EXTREME:
            cases.append(
                Case(
                    f"imu.{field} = {value:g}",
                    lambda s, f=field, v=value: post_frame(s, png(), {**inline(), "imu": {**imu(), f: v}}),
                    None,
                )
            )
    gravity = lambda g: {"heading_deg": imu()["heading_deg"], "gravity": g}
    for g in (
        [NAN, 0, 9.81],
        [INF, 0, 9.81],
        [1e200, 0, 1e200],
        [1e308, 1e308, 1e308],
        [0, 0, 0],
        [1e-300, 0, 0],
        [0, 0, -9.81],
        [0, 9.81, 0],
        [0, 0, 1e-3],
        [0, 0, 1],
    ):
        expect = (
            422 if not all(math.isfinite(v) and abs(v) <= 1000 for v in g) or math.hypot(*g) < 1e-3 else None
        )
        cases.append(
            Case(
                f"imu.gravity = {g}",
                lambda s, g=g: post_frame(s, png(), {**inline(), "imu": gravity(g)}),
                expect,
            )
        )
    for field in ("width_px", "height_px"):
        for value in (*NON_FINITE, 1e308, -1, 0, 2**63):
            cases.append(
                Case(
                    f"raw {field} = {value}",
                    lambda s, f=field, v=value: post_frame(s, frame().tobytes(), {**inline(), f: v}),
                    422,
                )
            )
    # the reported 500s and flat-phone fix, pinned
    cases += [
        Case("bug: row_time_us = 1e-300", lambda s: post_frame(s, png(), inline(row_time_us=1e-300)), 422),
        Case("bug: row_time_us = 1e-9", lambda s: post_frame(s, png(), inline(row_time_us=1e-9)), 422),
        Case("bug: distortion 1e300 with the classic decoder", lambda s: post_frame(s, png(), {**inline(distortion=[1e300, 0, 0, 0]), "decoder": "classic"}), 422),
        Case("bug: gravity 1e200 (was a flat-phone fix)", lambda s: post_frame(s, png(), {**inline(), "imu": gravity([1e200, 0, 1e200])}), 422),
        Case("fx_px = 1e-3 (a 179.9° lens)", lambda s: post_frame(s, png(), inline(fx_px=1e-3)), 422),
        Case("fx_px = 1e6 (a 0.1° lens)", lambda s: post_frame(s, png(), inline(fx_px=1e6)), 422),
    ]  # fmt: skip
    for decoder in ("robust", "fwr", "classic"):
        for solver in ("pose", "dual", "dual_legacy", "single"):
            cases.append(
                Case(
                    f"{decoder}/{solver} on the frame",
                    lambda s, d=decoder, v=solver: post_frame(
                        s, png(), {**inline(), "decoder": d, "solver": v}
                    ),
                    200,
                )
            )
    return cases


CAMERA_CASES = _camera_cases()


@pytest.mark.parametrize("case", CAMERA_CASES, ids=[c.name for c in CAMERA_CASES])
def test_camera_fix_corpus(service: Service, case: Case) -> None:
    assert_sane_fix(case.send(service), case.expect)


def test_the_camera_control_is_a_real_fix(service: Service) -> None:
    """The corpus's base frame does give the true position, so its hostile variants test something."""
    fix = assert_sane_fix(post_frame(service, png(), inline()), 200)
    assert fix["position"] is not None, fix["no_fix_reason"]
    position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
    assert (
        np.linalg.norm(position - np.array(TRUTH_A)) < 0.015
    )  # as test_camera_fixes: a wrong LED is ≥ 1 m off


def test_a_stored_profile_patched_into_an_absurd_lens_is_refused_at_fix_time(service: Service) -> None:
    """PATCH checks each field alone (fx ≤ 1e6 px): the fix checks the whole camera, 422 not 500."""
    client, keys = service.client, service.keys
    created = client.post(
        "/v1/camera-profiles", json={"name": "to be broken", **camera_body()}, headers=keys.admin
    )
    assert created.status_code == 201, created.text
    profile_id = created.json()["id"]
    params = {"camera_profile_id": profile_id, "imu": imu()}
    assert assert_sane_fix(post_frame(service, png(), params), 200)["position"] is not None
    patched = client.patch(f"/v1/camera-profiles/{profile_id}", json={"fx_px": 1e6}, headers=keys.admin)
    if patched.status_code == 422:  # the profile service checks the merged profile itself: also fine
        assert_sane(patched, 422)
        return
    assert patched.status_code == 200, patched.text
    body = assert_sane_fix(post_frame(service, png(), params), 422)
    assert "fx_px" in body["detail"] and "field of view" in body["detail"]


# --- photodiode -----------------------------------------------------------------------------------------

TRUTH_C = (1.0, 2.0, 0.75)


def post_pd(svc: Service, body: dict[str, Any]) -> Any:
    return svc.client.post(
        f"/v1/venues/{svc.venue_c}/fixes/pd",
        content=json.dumps(body),  # NaN/Infinity as the JSON literals a broken client sends
        headers={**svc.keys.device, "content-type": "application/json"},
    )


def measurements(svc: Service, seed: int = 3) -> list[dict[str, Any]]:
    samples = simulate_powers(
        np.array([TRUTH_C]), paper_c_leds(), paper_c_receiver(), np.random.default_rng(seed), snr_db=40.0
    )
    return [
        {"led_id": led["id"], "power": float(p), "sigma": float(s)}
        for led, p, s in zip(svc.leds_c, samples.measured[0], samples.sigmas[0], strict=True)
    ]  # fmt: skip


def with_powers(svc: Service, power: float, sigma: float | None = None) -> list[dict[str, Any]]:
    return [
        {"led_id": led["id"], "power": power, **({} if sigma is None else {"sigma": sigma})}
        for led in svc.leds_c
    ]


@cache
def stream() -> dict[str, Any]:
    sim = simulate_cdma_stream(np.array([1.2, 1.7, 0.5]), paper_c_leds(), paper_c_receiver(), np.random.default_rng(8),
                               ambient_w=2e-6, sigma_sample_w=2e-9, n_periods=20)  # fmt: skip
    return {"sample_rate_hz": sim.sample_rate_hz, "chip_rate_hz": sim.chip_rate_hz, "values": sim.samples.tolist(),
            "code_scheme": "walsh", "code_length": 8}  # fmt: skip


def _pd_cases() -> list[Case]:
    def body(svc: Service, **changes: Any) -> dict[str, Any]:
        return {"measurements": measurements(svc), **changes}

    def first(svc: Service, **changes: Any) -> dict[str, Any]:
        m = measurements(svc)
        return {"measurements": [{**m[0], **changes}, *m[1:]]}

    cases = [
        Case("control: simulated powers", lambda s: post_pd(s, body(s)), 200),
        Case("control: raw stream", lambda s: post_pd(s, {"samples": stream()}), 200),
        Case("no body fields", lambda s: post_pd(s, {}), 422),
        Case("measurements and samples", lambda s: post_pd(s, {**body(s), "samples": stream()}), 422),
        Case("empty measurements", lambda s: post_pd(s, {"measurements": []}), 422),
        Case("duplicate LED", lambda s: post_pd(s, {"measurements": [measurements(s)[0]] * 2 + measurements(s)[1:]}), 422),
        Case("unknown LED id", lambda s: post_pd(s, first(s, led_id=999_999)), 404),
        Case("unknown beacon", lambda s: post_pd(s, {"measurements": [{"beacon": {"scheme": "manchester", "value": 200}, "power": 1e-6}] + measurements(s)[1:]}), 404),
        Case("led_id 0", lambda s: post_pd(s, first(s, led_id=0)), 422),
        Case("led_id 2^63", lambda s: post_pd(s, first(s, led_id=2**63)), 422),
        Case("led_id and beacon", lambda s: post_pd(s, first(s, beacon={"scheme": "manchester", "value": 1})), 422),
        Case("sigma on one reading only", lambda s: post_pd(s, {"measurements": [measurements(s)[0], *({k: v for k, v in m.items() if k != "sigma"} for m in measurements(s)[1:])]}), 422),
        Case("two LEDs only", lambda s: post_pd(s, {"measurements": measurements(s)[:2]}), 200),
        Case("every power zero", lambda s: post_pd(s, {"measurements": with_powers(s, 0.0)}), 200),
        Case("known_height_m above the ceiling", lambda s: post_pd(s, body(s, known_height_m=9.0)), 422),
        Case("max_height_m = 1e-300", lambda s: post_pd(s, body(s, max_height_m=1e-300)), 200),
        Case("max_height_m = 1e308", lambda s: post_pd(s, body(s, max_height_m=1e308)), 200),
        Case("solver oracle", lambda s: post_pd(s, body(s, solver="oracle")), 422),
    ]  # fmt: skip
    for solver in ("lsq", "trilateration", "immune"):
        extra = {"solver": solver, **({"seed": 1} if solver == "immune" else {})}  # seed: immune's alone
        cases += [
            Case(f"bug: powers 1e308 ({solver})", lambda s, e=extra: post_pd(s, {"measurements": with_powers(s, 1e308), **e}), 422),
            Case(f"powers at the ceiling 1e12 ({solver})", lambda s, e=extra: post_pd(s, {"measurements": with_powers(s, 1e12), **e}), 200),
            Case(f"powers 1e-320 ({solver})", lambda s, e=extra: post_pd(s, {"measurements": with_powers(s, 1e-320), **e}), 200),
            Case(f"powers 1e-320, sigma 1e-300 ({solver})", lambda s, e=extra: post_pd(s, {"measurements": with_powers(s, 1e-320, 1e-300), **e}), 200),
            Case(f"powers 1e-6, sigma 1e12 ({solver})", lambda s, e=extra: post_pd(s, {"measurements": with_powers(s, 1e-6, 1e12), **e}), 200),
            Case(f"bug: concentrator_index 1e154 ({solver})", lambda s, e=extra: post_pd(s, body(s, receiver={"concentrator_index": 1e154}, **e)), 422),
            Case(f"concentrator_index 3 ({solver})", lambda s, e=extra: post_pd(s, body(s, receiver={"concentrator_index": 3.0}, **e)), 200),
        ]  # fmt: skip
    for field in ("power", "sigma", "led_id"):
        for value in (*NON_FINITE, *EXTREME):
            expect = (
                422 if not math.isfinite(value) or field == "led_id" or value < 0 or value > 1e12 else None
            )
            cases.append(
                Case(
                    f"measurements[0].{field} = {value:g}",
                    lambda s, f=field, v=value: post_pd(s, first(s, **{f: v})),
                    expect,
                )
            )
    for field in ("area_m2", "fov_deg", "filter_gain", "concentrator_index", "responsivity_a_per_w"):
        for value in (*NON_FINITE, *EXTREME, 1e154, 0.0):
            cases.append(
                Case(
                    f"receiver.{field} = {value:g}",
                    lambda s, f=field, v=value: post_pd(s, body(s, receiver={f: v})),
                    422,
                )
            )
    for field, value in (("known_height_m", v) for v in (*NON_FINITE, *EXTREME)):
        cases.append(
            Case(
                f"{field} = {value:g}",
                lambda s, f=field, v=value: post_pd(s, body(s, **{f: v})),
                422 if not (math.isfinite(value) and 0 <= value < 4) else None,
            )
        )
    for field in ("max_height_m", "seed"):
        for value in (*NON_FINITE, *EXTREME):
            cases.append(
                Case(
                    f"{field} = {value:g}",
                    lambda s, f=field, v=value: post_pd(s, body(s, **{f: v})),
                    422 if not math.isfinite(value) or value <= 0 or field == "seed" else None,
                )
            )
    for field in ("pitch_deg", "roll_deg"):
        for value in (*NON_FINITE, 1e308, 1e-300):
            cases.append(
                Case(
                    f"imu.{field} = {value:g}",
                    lambda s, f=field, v=value: post_pd(s, body(s, imu={f: v})),
                    422 if not (math.isfinite(value) and abs(value) <= 90) else 200,
                )
            )
    # raw sample streams
    n = len(stream()["values"])
    values = {
        "constant": [1e-6] * n, "zeros": [0.0] * n, "ceiling constant": [1e12] * n, "alternating ±1e12": [1e12, -1e12] * (n // 2),
        "subnormal": [1e-320] * n, "1e308": [1e308] * n, "NaN": [NAN] * n, "one NaN": [NAN] + stream()["values"][1:],
        "one Infinity": [INF] + stream()["values"][1:], "two samples": [1e-6, 2e-6], "one sample": [1e-6],
    }  # fmt: skip
    refused = ("1e308", "NaN", "one NaN", "one Infinity", "two samples", "one sample")  # schema, too short
    for name, vals in values.items():
        # a constant stream is refused (no noise estimate) or, when round-off leaves a residual, a no-fix
        expect = 422 if name in refused else None
        cases.append(
            Case(
                f"stream of {name}",
                lambda s, v=vals: post_pd(s, {"samples": {**stream(), "values": v}}),
                expect,
            )
        )
    for changes in ({"chip_rate_hz": 1e-300}, {"sample_rate_hz": 1e308}, {"chip_rate_hz": 1e9, "sample_rate_hz": 1e3}, {"chip_rate_hz": 3000.0},
                    {"code_length": 3}, {"code_length": 4096}, {"code_scheme": "gold", "code_length": 31, "asynchronous": True},
                    {"sample_rate_hz": NAN}, {"code_length": 1e308}, {"asynchronous": True}):  # fmt: skip
        cases.append(
            Case(
                f"stream with {changes}",
                lambda s, c=changes: post_pd(s, {"samples": {**stream(), **c}}),
                None,
            )
        )
    return cases


PD_CASES = _pd_cases()


@pytest.mark.parametrize("case", PD_CASES, ids=[c.name for c in PD_CASES])
def test_pd_fix_corpus(service: Service, case: Case) -> None:
    assert_sane_fix(case.send(service), case.expect)


def test_pd_powers_that_overflow_the_model_are_no_fixes_with_reasons(service: Service) -> None:
    """The algorithmic side of the bugs: within the schema's bounds, each solver says why it has no fix."""
    for solver, power, words in (("trilateration", 1e-320, "numerical failure"), ("immune", 1e-320, "numerical failure"),
                                 ("trilateration", 1e12, "no position fits"), ("lsq", 1e12, "inconsistent")):  # fmt: skip
        seed = {"seed": 1} if solver == "immune" else {}  # seed: the immune algorithm's alone
        fix = assert_sane_fix(
            post_pd(service, {"measurements": with_powers(service, power), "solver": solver, **seed}), 200
        )
        assert fix["position"] is None and words in fix["no_fix_reason"], (
            solver,
            power,
            fix["no_fix_reason"],
        )


def test_a_stored_led_that_cannot_be_used_does_not_break_the_venue(service: Service) -> None:
    """An LED without tx_power_w (or with an absurd half-power angle) is set aside; the rest still fix."""
    client, keys = service.client, service.keys
    venue = client.post("/v1/venues", json={"name": "corpus pd", "size_x_m": 3.0, "size_y_m": 3.0, "size_z_m": 4.0},
                        headers=keys.admin).json()  # fmt: skip
    corners = [(0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0), (1.5, 1.5)]
    leds = [{"x_m": x, "y_m": y, "z_m": 4.0, "diameter_m": 0.1, "beacon": {"scheme": "manchester", "value": i + 1},
             "tx_power_w": 5.0, "half_power_angle_deg": 60.0, "cdma_code_index": i} for i, (x, y) in enumerate(corners)]  # fmt: skip
    leds[4] = {
        **leds[4],
        "tx_power_w": None,
        "half_power_angle_deg": None,
    }  # the centre LED: no power, no gain
    leds[1] = {**leds[1], "half_power_angle_deg": 1e-10}  # m = −ln 2 / ln cos(1e-10°) is infinite
    put = client.put(
        f"/v1/venues/{venue['id']}/leds", json={"leds": leds}, headers={**keys.admin, "If-Match": "*"}
    )
    assert put.status_code == 200, put.text
    stored = put.json()["leds"]
    from app.algorithms.photodiode.channel import LedEmitter

    truth = np.array([1.0, 2.0, 0.75])
    true_leds = [LedEmitter.from_half_power_angle((x, y, 4.0), 5.0, 60.0) for x, y in corners]
    sim = simulate_powers(
        truth[None, :], tuple(true_leds), paper_c_receiver(), np.random.default_rng(11), snr_db=50.0
    )
    readings = [{"led_id": led["id"], "power": float(p), "sigma": float(s)}
                for led, p, s in zip(stored, sim.measured[0], sim.sigmas[0], strict=True)]  # fmt: skip
    url = f"/v1/venues/{venue['id']}/fixes/pd"
    fix = assert_sane_fix(client.post(url, json={"measurements": readings}, headers=keys.device), 200)
    by_id = {led["led_id"]: led for led in fix["leds"]}
    for broken, word in ((stored[4]["id"], "neither tx_power_w nor"), (stored[1]["id"], "too small")):
        assert not by_id[broken]["used"] and "reading set aside" in by_id[broken]["rejected_reason"]
        assert word in by_id[broken]["rejected_reason"]
    # three usable corners remain: a fix, or an honest no-fix (three LEDs leave a mirror height)
    if fix["position"] is not None:
        position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
        assert np.linalg.norm(position - truth) < 0.05
    # readings of the usable LEDs only: exactly the fix of a venue without the broken ones
    usable = [r for r in readings if r["led_id"] not in (stored[1]["id"], stored[4]["id"])]
    known = assert_sane_fix(
        client.post(url, json={"measurements": readings, "known_height_m": 0.75}, headers=keys.device), 200
    )
    assert known["position"] is not None, known["no_fix_reason"]
    assert np.hypot(known["position"]["x_m"] - 1.0, known["position"]["y_m"] - 2.0) < 0.05
    assert len(usable) == 3 and sum(led["used"] for led in known["leds"]) == 3
    # a raw stream despreads all five codes and solves from the usable ones
    sim_stream = simulate_cdma_stream(truth, tuple(LedEmitter.from_half_power_angle((x, y, 4.0), 5.0, 60.0, code_index=i)
                                                  for i, (x, y) in enumerate(corners)), paper_c_receiver(),
                                      np.random.default_rng(12), sigma_sample_w=1e-9)  # fmt: skip
    samples = {"sample_rate_hz": sim_stream.sample_rate_hz, "chip_rate_hz": sim_stream.chip_rate_hz,
               "values": sim_stream.samples.tolist(), "code_length": 8}  # fmt: skip
    streamed = assert_sane_fix(
        client.post(url, json={"samples": samples, "known_height_m": 0.75}, headers=keys.device), 200
    )
    reasons = {led["led_id"]: led["rejected_reason"] for led in streamed["leds"]}
    assert "not solved from" in reasons[stored[4]["id"]] and "not solved from" in reasons[stored[1]["id"]]
    assert streamed["position"] is not None, streamed["no_fix_reason"]


# --- calibration ----------------------------------------------------------------------------------------


def survey(svc: Service, **point_changes: Any) -> list[dict[str, Any]]:
    positions = np.array([[x, y, z] for x in (0.5, 1.5, 2.5) for y in (0.5, 1.5, 2.5) for z in (0.5, 1.5)])
    samples = simulate_powers(
        positions, paper_c_leds(), paper_c_receiver(), np.random.default_rng(21), snr_db=40.0
    )
    return [
        {"x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]),
         "measurements": [{"led_id": led["id"], "power": float(w)} for led, w in zip(svc.leds_c, row, strict=True)],
         **point_changes}
        for p, row in zip(positions, samples.measured, strict=True)
    ]  # fmt: skip


def calibrate(svc: Service, body: dict[str, Any]) -> Any:
    return svc.client.post(
        f"/v1/venues/{svc.venue_c}/leds/calibrate",
        content=json.dumps(body),
        headers={**svc.keys.admin, "content-type": "application/json"},
    )


def _calibration_cases() -> list[Case]:
    def scaled(svc: Service, factor: float) -> list[dict[str, Any]]:
        points = survey(svc)
        for point in points:
            point["measurements"] = [{**m, "power": m["power"] * factor} for m in point["measurements"]]
        return points

    def arc(svc: Service) -> list[dict[str, Any]]:
        """Points on a quarter circle around the corner LED at (0, 0), all 1 m high: one angle for it."""
        points = survey(svc)[:8]
        for point, t in zip(points, np.linspace(0.0, math.pi / 2, len(points)), strict=True):
            point["x_m"], point["y_m"], point["z_m"] = 1.5 * math.cos(t), 1.5 * math.sin(t), 1.0
        return points

    def one_point(svc: Service, n: int) -> list[dict[str, Any]]:
        return [survey(svc)[0]] * n

    cases = [
        Case("bug: powers 1e308", lambda s: calibrate(s, {"survey": [{**p, "measurements": with_powers(s, 1e308)} for p in survey(s)]}), 422),
        Case("powers at the ceiling 1e12", lambda s: calibrate(s, {"survey": [{**p, "measurements": with_powers(s, 1e12)} for p in survey(s)]}), 200),
        Case("powers × 1e-320 (subnormal)", lambda s: calibrate(s, {"survey": scaled(s, 1e-320)}), 200),
        Case("powers 1e-320", lambda s: calibrate(s, {"survey": [{**p, "measurements": with_powers(s, 1e-320)} for p in survey(s)]}), 200),
        Case("every power zero", lambda s: calibrate(s, {"survey": [{**p, "measurements": with_powers(s, 0.0)} for p in survey(s)]}), 200),
        Case("one point repeated 5 times", lambda s: calibrate(s, {"survey": one_point(s, 5)}), 200),
        Case("LED 1 seen at one angle only", lambda s: calibrate(s, {"survey": arc(s)}), 200),
        Case("points at an LED", lambda s: calibrate(s, {"survey": [{**p, "x_m": 0.0, "y_m": 0.0, "z_m": 4.0} for p in survey(s)]}), 200),
        Case("a point outside the venue", lambda s: calibrate(s, {"survey": [{**survey(s)[0], "x_m": 1e300}, *survey(s)[1:]]}), 422),
        Case("a point below the floor", lambda s: calibrate(s, {"survey": [{**survey(s)[0], "z_m": -0.5}, *survey(s)[1:]]}), 422),
        Case("x_m NaN", lambda s: calibrate(s, {"survey": [{**survey(s)[0], "x_m": NAN}, *survey(s)[1:]]}), 422),
        Case("power Infinity", lambda s: calibrate(s, {"survey": [{**p, "measurements": with_powers(s, INF)} for p in survey(s)]}), 422),
        Case("an LED measured twice at a point", lambda s: calibrate(s, {"survey": [{**survey(s)[0], "measurements": survey(s)[0]["measurements"] * 2}, *survey(s)[1:]]}), 422),
        Case("an unknown LED", lambda s: calibrate(s, {"survey": [{**survey(s)[0], "measurements": [{"led_id": 999_999, "power": 1e-6}]}, *survey(s)[1:]]}), 404),
        Case("two points", lambda s: calibrate(s, {"survey": survey(s)[:2]}), 422),
        Case("fov_deg 1e-300", lambda s: calibrate(s, {"survey": survey(s), "fov_deg": 1e-300}), 422),
        Case("fov_deg 1 (nothing in view)", lambda s: calibrate(s, {"survey": survey(s), "fov_deg": 1.0}), 200),
        Case("one LED never measured", lambda s: calibrate(s, {"survey": [{**p, "measurements": p["measurements"][:3]} for p in survey(s)]}), 200),
    ]  # fmt: skip
    return cases


CALIBRATION_CASES = _calibration_cases()


@pytest.mark.parametrize("case", CALIBRATION_CASES, ids=[c.name for c in CALIBRATION_CASES])
def test_calibration_corpus_changes_nothing_stored(service: Service, case: Case) -> None:
    before = snapshot(service.client, service.keys, service.venue_c)
    response = case.send(service)
    body = assert_sane(response, case.expect)
    if response.status_code == 200:
        assert body["success"] is False and body["stored"] is False and body["reason"], body
        for led in body["leds"]:
            if not led["calibrated"]:
                assert led["reason"] and led["gain_k"] is None and led["order_m"] is None
    assert snapshot(service.client, service.keys, service.venue_c) == before


def test_the_calibration_control_fits_so_the_corpus_tests_something(service: Service) -> None:
    """The corpus's base survey does fit (dry run: nothing stored), so its failures are the provocations'."""
    before = snapshot(service.client, service.keys, service.venue_c)
    body = assert_sane(calibrate(service, {"survey": survey(service), "apply": False}), 200)
    assert body["success"] and not body["stored"] and all(led["calibrated"] for led in body["leds"])
    assert snapshot(service.client, service.keys, service.venue_c) == before
