"""A Python client generated from the committed openapi/openapi.json works against the live service.

``openapi-python-client`` generates the client without a warning (only ``text/csv`` is mapped to raw
bytes, the generator's documented setting for media types it has no serializer of); the test imports it
and calls a uvicorn server on a free port (SQLite, the demo venues, one key per role) through it: lists,
reads, a PATCH that leaves fields out, the LED map as CSV with If-Match and ETag, a photodiode fix and a
camera-frame upload checked against the simulator's truth, and a 404 read as the client's ``Problem``.
"""

from __future__ import annotations

import importlib
import io
import json
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import cv2
import numpy as np
import pytest

from app.algorithms import geometry
from app.cli import DEFAULT_OPENAPI_PATH
from app.config import Settings
from app.persistence.session import make_session_factory, session_scope
from app.services.demo import load_demo
from app.simulation.camera import SimOptions, hd_camera, simulate_frame
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers
from app.simulation.scenes import paper_a_room, scene_leds
from tests.helpers.database import Database
from tests.helpers.live_server import live_server

GENERATOR = Path(sys.executable).parent / "openapi-python-client"
PACKAGE = "vlp_generated_client"
#: the one generator setting: it has no serializer for text/csv bodies, so it sends them as raw bytes
GENERATOR_CONFIG = {"content_type_overrides": {"text/csv": "application/octet-stream"}, "post_hooks": []}
#: the camera fixes of these frames are sub-centimetre (tests/api/test_camera_fixes.py); a wrong LED is ≥ 1 m off
CAMERA_TOLERANCE_M = 0.015


@pytest.fixture(scope="module")
def client_package(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ModuleType]:
    """The client generated from the committed document, imported (and forgotten afterwards)."""
    root = tmp_path_factory.mktemp("generated")
    config = root / "config.json"
    config.write_text(json.dumps(GENERATOR_CONFIG))
    output = root / PACKAGE
    result = subprocess.run(
        [str(GENERATOR), "generate", "--path", str(DEFAULT_OPENAPI_PATH), "--output-path", str(output),
         "--meta", "none", "--config", str(config)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    printed = (result.stdout + result.stderr).strip().splitlines()
    assert result.returncode == 0, "\n".join(printed)
    # a clean run prints only "Generating <path>"; every warning or error adds lines after it
    assert printed == [f"Generating {output}"], "the generator warned:\n" + "\n".join(printed)
    sys.path.insert(0, str(root))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(root))
        for name in [n for n in sys.modules if n == PACKAGE or n.startswith(PACKAGE + ".")]:
            del sys.modules[name]


@dataclass
class Api:
    """The generated package's modules and one authenticated client per role, against a live server."""

    package: ModuleType
    admin: Any
    device: Any
    viewer: Any

    def module(self, name: str) -> Any:
        """``api.module("api.venues.get_venue")`` → that generated module."""
        return importlib.import_module(f"{PACKAGE}.{name}")

    @property
    def models(self) -> Any:
        return self.module("models")


@pytest.fixture
def api(client_package: ModuleType, database: Database) -> Iterator[Api]:
    with session_scope(make_session_factory(database.engine)) as session:
        keys = load_demo(session, make_keys=True).keys
    settings = Settings(
        database_url=database.url, log_json=False, log_level="ERROR", bootstrap_admin_key=None
    )
    authenticated = importlib.import_module(f"{PACKAGE}.client").AuthenticatedClient
    with live_server(settings) as base_url:
        clients = {
            role: authenticated(base_url=base_url, token=key, timeout=30.0) for role, key in keys.items()
        }
        try:
            yield Api(client_package, clients["admin"], clients["device"], clients["viewer"])
        finally:
            for client in clients.values():
                client.get_httpx_client().close()


def _venue(api: Api, name: str) -> Any:
    page = api.module("api.venues.list_venues").sync(client=api.viewer)
    return next(v for v in page.items if v.name == name)


def test_list_get_and_patch_venues(api: Api) -> None:
    models = api.models
    page = api.module("api.venues.list_venues").sync(client=api.viewer, limit=2)
    assert isinstance(page, models.PageVenueRead) and page.total == 3 and len(page.items) == 2
    everything = api.module("api.venues.list_venues").sync(client=api.viewer)
    assert {v.name for v in everything.items} == {"Paper A room", "Paper B corridor", "Paper C room"}

    room = _venue(api, "Paper A room")
    read = api.module("api.venues.get_venue").sync(room.id, client=api.viewer)
    assert isinstance(read, models.VenueRead)
    assert (read.size_x_m, read.size_y_m, read.size_z_m) == (3.2, 3.0, 2.65) and read.led_count == 9

    # a PATCH with one field set: the client leaves the others out (UNSET), the server keeps them
    changed = api.module("api.venues.update_venue").sync(
        room.id, client=api.admin, body=models.VenueUpdate(description="renovated")
    )
    assert isinstance(changed, models.VenueRead), changed
    assert changed.description == "renovated" and changed.size_x_m == 3.2 and changed.name == "Paper A room"


def test_unknown_venue_is_the_clients_problem_type(api: Api) -> None:
    detailed = api.module("api.venues.get_venue").sync_detailed(987654, client=api.viewer)
    assert detailed.status_code == 404
    assert detailed.headers["content-type"].startswith("application/problem+json")
    problem = detailed.parsed
    assert isinstance(problem, api.models.Problem)
    assert problem.status == 404 and problem.type_.endswith("/not-found") and "987654" in problem.detail
    # a viewer key on an admin operation: 403, the same problem type
    forbidden = api.module("api.venues.delete_venue").sync_detailed(987654, client=api.viewer)
    assert forbidden.status_code == 403 and isinstance(forbidden.parsed, api.models.Problem)


def test_led_map_as_csv_with_if_match_and_etag(api: Api) -> None:
    room = _venue(api, "Paper C room")
    get_map = api.module("api.leds.get_led_map")
    before = get_map.sync_detailed(room.id, client=api.viewer)
    assert before.status_code == 200 and isinstance(before.parsed, api.models.LedMapRead)
    etag = before.headers["etag"]
    assert len(before.parsed.leds) == 4

    csv_text = "label,x_m,y_m,z_m,diameter_m,beacon_scheme,beacon_value\nonly,1.5,1.5,4.0,0.1,manchester,7\n"
    body = api.module("types").File(
        payload=io.BytesIO(csv_text.encode()), file_name="map.csv", mime_type="text/csv"
    )
    replace = api.module("api.leds.replace_led_map")
    stale = replace.sync_detailed(room.id, client=api.admin, body=body, if_match='"999"')
    assert stale.status_code == 412 and isinstance(stale.parsed, api.models.Problem)

    body.payload.seek(0)
    replaced = replace.sync_detailed(room.id, client=api.admin, body=body, if_match=etag)
    assert replaced.status_code == 200, replaced.content
    assert [led.label for led in replaced.parsed.leds] == ["only"]
    assert replaced.parsed.map_version > before.parsed.map_version and replaced.headers["etag"] != etag
    unchanged = get_map.sync_detailed(room.id, client=api.viewer, if_none_match=replaced.headers["etag"])
    assert unchanged.status_code == 304


def test_photodiode_fix(api: Api) -> None:
    models = api.models
    room = _venue(api, "Paper C room")
    leds = api.module("api.leds.get_led_map").sync(room.id, client=api.viewer).leds
    truth = np.array([1.0, 2.0, 0.75])
    samples = simulate_powers(
        truth[None, :], paper_c_leds(), paper_c_receiver(), np.random.default_rng(3), snr_db=40.0
    )
    measurements = [
        models.PowerMeasurement(led_id=led.id, power=float(p), sigma=float(s))
        for led, p, s in zip(leds, samples.measured[0], samples.sigmas[0], strict=True)
    ]
    fix = api.module("api.fixes.create_pd_fix").sync(
        room.id, client=api.device, body=models.PdFixRequest(measurements=measurements)
    )
    assert isinstance(fix, models.FixRead), fix
    assert fix.modality == models.FixReadModality.PD and fix.uncertainty.crlb_m > 0
    position = np.array([fix.position.x_m, fix.position.y_m, fix.position.z_m])
    # lsq is efficient: one draw lies within 4 × its Cramér–Rao bound with ~99.9 % probability
    assert np.linalg.norm(position - truth) < 4 * fix.uncertainty.crlb_m


def test_camera_frame_upload(api: Api) -> None:
    models = api.models
    room = _venue(api, "Paper A room")
    camera = hd_camera()
    heading_deg, truth = 30.0, np.array([1.2, 1.3, 1.1])
    sim_leds, _ = scene_leds(paper_a_room())
    R_world_cam = (
        geometry.R_world_device_from_attitude(heading_deg, 0.0, 0.0) @ geometry.R_DEVICE_FRONT_CAMERA
    )
    frame = simulate_frame(
        camera, sim_leds, R_world_cam, truth, options=SimOptions(), rng=np.random.default_rng(11)
    )
    png = cv2.imencode(".png", frame.image)[1].tobytes()
    inline = models.InlineCamera(
        width_px=camera.width_px, height_px=camera.height_px, fx_px=float(camera.K[0, 0]),
        fy_px=float(camera.K[1, 1]), cx_px=float(camera.K[0, 2]), cy_px=float(camera.K[1, 2]),
        row_time_us=camera.row_time_s * 1e6, exposure_us=camera.exposure_s * 1e6,
        r_device_cam=geometry.R_DEVICE_FRONT_CAMERA.tolist(),
    )  # fmt: skip
    compass_deg = geometry.wrap_deg(heading_deg + paper_a_room().y_axis_azimuth_deg)
    params = models.CameraFixRequest(
        camera=inline, imu=models.ImuReadingIn(heading_deg=compass_deg, pitch_deg=0.0, roll_deg=0.0)
    )
    upload = models.CameraFixUpload(
        frame=api.module("types").File(payload=io.BytesIO(png), file_name="frame.png", mime_type="image/png"),
        params=params,
    )
    fix = api.module("api.fixes.create_camera_fix").sync(room.id, client=api.device, body=upload)
    assert isinstance(fix, models.FixRead), fix
    assert fix.no_fix_reason is None, fix.no_fix_reason
    position = np.array([fix.position.x_m, fix.position.y_m, fix.position.z_m])
    assert np.linalg.norm(position - truth) < CAMERA_TOLERANCE_M, (position, truth)
    assert sum(1 for led in fix.leds if led.used) >= 2
