"""Live positioning through the API: batch tracks, SSE and WebSocket watchers, device streams, devices' trails,
and the Redis broker shared by two app instances (simulate → fix → watch → compare)."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.config import Settings
from app.main import create_app
from app.persistence.session import make_session_factory, session_scope
from app.services.broker import LOCAL_REDIS_URL, redis_answers
from app.services.demo import load_demo
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, robot_trajectory, simulate_powers
from tests.helpers.database import Database, Keys

TRUTH = (1.0, 2.0, 0.75)


def _measurements(room: dict, position: tuple[float, float, float], seed: int) -> list[dict]:
    s = simulate_powers(
        np.array([position]), paper_c_leds(), paper_c_receiver(), np.random.default_rng(seed), snr_db=40.0
    )
    return [
        {"led_id": led["id"], "power": float(p), "sigma": float(g)}
        for led, p, g in zip(room["leds"], s.measured[0], s.sigmas[0], strict=True)
    ]


def _post_fix(client: TestClient, keys: Keys, room: dict, device: str, seed: int = 3) -> dict:
    body = {"measurements": _measurements(room, TRUTH, seed), "device_id": device, "known_height_m": TRUTH[2]}
    response = client.post(f"/v1/venues/{room['venue']['id']}/fixes/pd", json=body, headers=keys.device)
    assert response.status_code == 200, response.text
    return response.json()


def test_a_posted_trajectory_is_filtered_and_smoothed(client: TestClient, keys: Keys, room_c: dict) -> None:
    # 10 cm fixes of a robot at 5 Hz with every 4th epoch missing: the smoothed track must be closer to the
    # truth than the raw fixes (measured ~55 % less mean error) and its 95 % radius must hold it (≥ 90 %)
    rng = np.random.default_rng(5)
    truth, _ = robot_trajectory(rng, (3.0, 3.0, 4.0), 200, 0.75, dt_s=0.2)
    sigma = 0.10
    points = []
    for k, p in enumerate(truth):
        fix = None if k % 4 == 3 else p + [*rng.normal(0, sigma, 2), 0.0]
        points.append({"t_s": 0.2 * k, "position": None if fix is None else dict(zip(("x_m", "y_m", "z_m"), map(float, fix))),
                       "covariance_m2": None if fix is None else [[sigma**2, 0, 0], [0, sigma**2, 0], [0, 0, 0]]})  # fmt: skip
    response = client.post(
        f"/v1/venues/{room_c['venue']['id']}/tracks", json={"points": points}, headers=keys.device
    )
    assert response.status_code == 200, response.text
    out = response.json()["points"]
    assert len(out) == 200
    smoothed = np.array([[p["smoothed"]["x_m"], p["smoothed"]["y_m"]] for p in out])
    errors = np.linalg.norm(smoothed - truth[:, :2], axis=1)
    raw = [
        np.hypot(*(np.array([q["position"]["x_m"], q["position"]["y_m"]]) - t[:2]))
        for q, t in zip(points, truth)
        if q["position"]
    ]
    assert errors.mean() < 0.7 * np.mean(raw)
    assert np.mean(errors <= [p["accuracy_m"] for p in out]) >= 0.9
    # time going backwards is a clear 422
    bad = [{"t_s": 1.0}, {"t_s": 0.5}]
    assert (
        client.post(
            f"/v1/venues/{room_c['venue']['id']}/tracks", json={"points": bad}, headers=keys.device
        ).status_code
        == 422
    )


def test_a_websocket_watcher_sees_a_rest_fix_tracked(client: TestClient, keys: Keys, room_c: dict) -> None:
    venue_id = room_c["venue"]["id"]
    with client.websocket_connect("/v1/ws", headers=keys.viewer) as ws:
        ws.send_json(
            {
                "event": "subscribe",
                "topic": "location_updates",
                "params": {"venue_id": venue_id, "device_id": "cart-7"},
            }
        )
        assert ws.receive_json()["event"] == "subscribed"
        _post_fix(client, keys, room_c, "someone-else")  # filtered out by device_id
        _post_fix(client, keys, room_c, "cart-7")
        message = ws.receive_json()
        assert message["event"] == "message" and message["topic"] == "location_updates"
        location = message["payload"][0]
        assert location["provider_id"] == "cart-7" and location["crs"] == "local"
        assert location["properties"]["tracked"] and location["properties"]["used_fix"]
        x, y, z = location["position"]["coordinates"]
        assert np.hypot(x - TRUTH[0], y - TRUTH[1]) < 0.05 and z == pytest.approx(TRUTH[2])
        assert message["params"]["dropped"] == 0
    devices = client.get(f"/v1/venues/{venue_id}/devices", headers=keys.viewer).json()["devices"]
    assert {d["device_id"] for d in devices} == {"cart-7", "someone-else"}


def test_websocket_keys_come_from_headers_or_the_first_message(
    client: TestClient, keys: Keys, room_c: dict
) -> None:
    with client.websocket_connect("/v1/ws") as ws:
        ws.send_json({"event": "auth", "api_key": keys.viewer["X-API-Key"]})
        ws.send_json({"event": "subscribe", "topic": "location_updates", "params": {"venue_id": 1}})
        assert ws.receive_json()["event"] == "subscribed"
    with client.websocket_connect("/v1/ws") as ws:
        ws.send_json({"event": "auth", "api_key": "not a key"})
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 4401
    # bytes where JSON text belongs: as the first message, the 4401 close with its hint; later, an error
    # reply on a socket that stays open (they once raised inside the handler)
    with client.websocket_connect("/v1/ws") as ws:
        ws.send_bytes(b"\x00\xff")
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 4401
    with client.websocket_connect("/v1/ws", headers=keys.viewer) as ws:
        ws.send_bytes(b"\x00\xff")
        assert ws.receive_json() == {"event": "error", "detail": "messages must be JSON objects (text)"}
        ws.send_json({"event": "subscribe", "topic": "location_updates", "params": {"venue_id": 1}})
        assert ws.receive_json()["event"] == "subscribed"
    # a viewer may watch but not stream measurements
    with client.websocket_connect(
        f"/v1/venues/{room_c['venue']['id']}/stream?device_id=x", headers=keys.viewer
    ) as ws:
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 4403


def test_a_device_stream_gets_its_fixes_back_in_order(client: TestClient, keys: Keys, room_c: dict) -> None:
    venue_id = room_c["venue"]["id"]
    with client.websocket_connect(
        f"/v1/venues/{venue_id}/stream?device_id=robot-1", headers=keys.device
    ) as ws:
        for seed in (11, 12, 13):
            ws.send_json(
                {"type": "pd", "measurements": _measurements(room_c, TRUTH, seed), "known_height_m": TRUTH[2]}
            )
        replies = [ws.receive_json() for _ in range(3)]
        assert [r["seq"] for r in replies] == [1, 2, 3] and all(r["type"] == "fix" for r in replies)
        for r in replies:
            assert r["fix"]["position"] is not None and r["location"]["provider_id"] == "robot-1"
        # the tracked estimate averages three fixes: at least as close as the last raw one (within noise)
        last = replies[-1]
        tracked = np.array(last["location"]["position"]["coordinates"][:2])
        assert np.linalg.norm(tracked - TRUTH[:2]) < 0.05
        # a bad message is answered with an error and the stream stays open
        ws.send_json({"type": "pd", "measurements": [{"led_id": 1, "power": "lots"}]})
        error = ws.receive_json()
        assert error["type"] == "error" and error["status"] == 422 and error["seq"] == 4
        ws.send_json({"type": "imu", "heading_deg": 90.0, "speed_m_s": 0.3})
        assert ws.receive_json() == {"type": "state", "seq": 5, "tracked": True}
        ws.send_json({"type": "teleport"})
        assert ws.receive_json()["type"] == "error"


def test_server_sent_events_carry_the_same_updates(client: TestClient, keys: Keys, room_c: dict) -> None:
    venue_id = room_c["venue"]["id"]
    received: list[dict] = []

    def post_later() -> None:
        time.sleep(0.5)
        _post_fix(client, keys, room_c, "sse-device")

    poster = threading.Thread(target=post_later)
    with client.stream(
        "GET", f"/v1/venues/{venue_id}/events?device_id=sse-device", headers=keys.viewer
    ) as response:
        assert response.status_code == 200 and response.headers["content-type"].startswith(
            "text/event-stream"
        )
        poster.start()
        event = None
        for line in response.iter_lines():
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:") and event == "location_updates":
                received.append(json.loads(line.split(":", 1)[1]))
                break
    poster.join()
    assert received and received[0]["provider_id"] == "sse-device"
    bad = client.get(f"/v1/venues/{venue_id}/events?bbox=1,2,3", headers=keys.viewer)
    assert bad.status_code == 422


@pytest.mark.skipif(
    not redis_answers(), reason="no Redis on 127.0.0.1:6379 (the embedded broker is tested above)"
)
def test_two_app_instances_share_updates_through_redis(
    settings: Settings, keys: Keys, database: Database
) -> None:
    # two workers with one database and one Redis: a watcher connected to A sees a fix posted to B, and
    # B's GET /devices lists a device that only A's stream reported (the shared Redis stream)
    shared = settings.model_copy(update={"broker_url": LOCAL_REDIS_URL})
    with session_scope(make_session_factory(database.engine)) as session:
        load_demo(session, make_keys=False)
    with TestClient(create_app(shared)) as a, TestClient(create_app(shared)) as b:
        venue = next(
            v for v in a.get("/v1/venues", headers=keys.viewer).json()["items"] if v["name"] == "Paper C room"
        )
        leds = a.get(f"/v1/venues/{venue['id']}/leds", headers=keys.viewer).json()["leds"]
        room = {"venue": venue, "leds": leds}
        device = f"redis-{time.time_ns()}"
        with a.websocket_connect("/v1/ws", headers=keys.viewer) as ws:
            ws.send_json(
                {
                    "event": "subscribe",
                    "topic": "location_updates",
                    "params": {"venue_id": venue["id"], "device_id": device},
                }
            )
            assert ws.receive_json()["event"] == "subscribed"
            time.sleep(0.2)  # the pub/sub reader of A is listening
            _post_fix(b, keys, room, device)
            message = ws.receive_json()
        assert message["payload"][0]["provider_id"] == device
        listed = {
            d["device_id"]
            for d in a.get(f"/v1/venues/{venue['id']}/devices", headers=keys.viewer).json()["devices"]
        }
        assert device in listed


def test_the_dashboard_page_is_served_without_a_key_and_puts_none_in_a_url(client: TestClient) -> None:
    # the page itself is public (it holds no data); its calls send the viewer key as a header and as the
    # WebSocket's first message — a key in a URL would end up in logs and browser history
    response = client.get("/dashboard")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/html")
    page = response.text
    assert "/v1/ws" in page and "event:'auth'" in page and "'X-API-Key'" in page
    assert "api_key=" not in page and "?key=" not in page
    assert "connect-src 'self'" in response.headers["content-security-policy"]
