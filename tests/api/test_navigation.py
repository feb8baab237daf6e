"""Path graphs and routes through the API, on Paper A's room and on uploaded corridors."""

from __future__ import annotations

import math
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.persistence.session import make_session_factory, session_scope
from app.services.demo import load_demo
from tests.helpers.api import assert_problem, snapshot
from tests.helpers.database import Keys


@pytest.fixture
def room_a(client: TestClient, keys: Keys, database) -> dict[str, Any]:
    with session_scope(make_session_factory(database.engine)) as session:
        load_demo(session, make_keys=False)
    venues = client.get("/v1/venues", headers=keys.viewer).json()["items"]
    return next(v for v in venues if v["name"] == "Paper A room")


def _route(client: TestClient, keys: Keys, venue_id: int, body: dict[str, Any]) -> Any:
    return client.post(f"/v1/venues/{venue_id}/routes", json=body, headers=keys.viewer)


def test_paper_a_worked_example_with_the_grid_planner(client: TestClient, keys: Keys, room_a: dict) -> None:
    body = {
        "from": {"x_m": 0.304, "y_m": 2.478},
        "to": {"beacon": {"scheme": "manchester", "value": 5}},
        "planner": "grid",
    }
    route = _route(client, keys, room_a["id"], body)
    assert route.status_code == 200, route.text
    data = route.json()
    assert data["success"] and data["target"]["x_m"] == 1.484
    expected = [[0.304, 2.478], [0.465, 2.478], [0.465, 1.578], [1.484, 1.578]]
    assert all(math.dist(a, b) < 1e-9 for a, b in zip(data["waypoints"], expected, strict=True))
    assert data["length_m"] == pytest.approx(0.161 + 0.9 + 1.019)


def test_generated_safe_paths_and_graph_routes(client: TestClient, keys: Keys, room_a: dict) -> None:
    venue_id = room_a["id"]
    assert_problem(client.get(f"/v1/venues/{venue_id}/paths", headers=keys.viewer), 404, "generate")
    generated = client.post(f"/v1/venues/{venue_id}/paths/generate", headers=keys.admin)
    assert generated.status_code == 200, generated.text
    graph = generated.json()
    assert graph["source"] == "led_grid" and len(graph["nodes"]) == 9 and len(graph["edges"]) == 12
    assert client.get(f"/v1/venues/{venue_id}/paths", headers=keys.viewer).json()["nodes"] == graph["nodes"]
    body = {
        "from": {"x_m": 0.304, "y_m": 2.478},
        "to": {"beacon": {"scheme": "manchester", "value": 5}},
        "geojson": True,
    }
    ours = _route(client, keys, venue_id, body).json()
    paper = _route(client, keys, venue_id, {**body, "planner": "grid"}).json()
    assert ours["success"] and ours["length_m"] <= paper["length_m"] + 1e-9
    assert ours["geojson"]["type"] == "LineString" and ours["steps"][-1]["action"] == "arrive"
    # from a fix object, to a node
    fix = {"position": {"x_m": 2.0, "y_m": 0.6, "z_m": 1.0}, "heading_deg": 10}
    to_node = _route(
        client, keys, venue_id, {"from_fix": fix, "to": {"node": graph["nodes"][0]["key"]}}
    ).json()
    assert to_node["success"] and to_node["waypoints"][-1] == [
        graph["nodes"][0]["x_m"],
        graph["nodes"][0]["y_m"],
    ]


def test_uploaded_corridors_with_one_way_edges(client: TestClient, keys: Keys) -> None:
    venue = client.post(
        "/v1/venues", json={"name": "hall", "size_x_m": 20, "size_y_m": 10, "size_z_m": 4}, headers=keys.admin
    ).json()
    graph = {
        "nodes": [
            {"key": "a", "x_m": 1, "y_m": 1},
            {"key": "b", "x_m": 10, "y_m": 1},
            {"key": "c", "x_m": 10, "y_m": 8},
        ],
        "edges": [{"from_key": "a", "to_key": "b"}, {"from_key": "b", "to_key": "c", "one_way": True}],
    }
    stored = client.put(f"/v1/venues/{venue['id']}/paths", json=graph, headers=keys.admin)
    assert stored.status_code == 200, stored.text
    forward = _route(client, keys, venue["id"], {"from": {"x_m": 2, "y_m": 2}, "to": {"node": "c"}}).json()
    assert forward["success"] and forward["length_m"] == pytest.approx(1 + 8 + 7)
    backward = _route(client, keys, venue["id"], {"from": {"x_m": 10.5, "y_m": 7}, "to": {"node": "a"}})
    assert backward.status_code == 200 and backward.json()["success"] is False and backward.json()["reason"]


def test_bad_graphs_and_routes(client: TestClient, keys: Keys, room_a: dict) -> None:
    venue_id = room_a["id"]
    before = snapshot(client, keys, venue_id)
    dangling = {"nodes": [{"key": "a", "x_m": 1, "y_m": 1}], "edges": [{"from_key": "a", "to_key": "zz"}]}
    assert_problem(client.put(f"/v1/venues/{venue_id}/paths", json=dangling, headers=keys.admin), 422, "zz")
    outside = {
        "nodes": [{"key": "a", "x_m": 1, "y_m": 1}, {"key": "b", "x_m": 9, "y_m": 1}],
        "edges": [{"from_key": "a", "to_key": "b"}],
    }
    assert_problem(client.put(f"/v1/venues/{venue_id}/paths", json=outside, headers=keys.admin), 422)
    duplicate_keys = {
        "nodes": [{"key": "a", "x_m": 1, "y_m": 1}, {"key": "a", "x_m": 2, "y_m": 1}],
        "edges": [],
    }
    assert_problem(
        client.put(f"/v1/venues/{venue_id}/paths", json=duplicate_keys, headers=keys.admin), 422, "unique"
    )
    assert_problem(client.put(f"/v1/venues/{venue_id}/paths", json=dangling, headers=keys.viewer), 403)
    assert snapshot(client, keys, venue_id) == before
    to_led5 = {"beacon": {"scheme": "manchester", "value": 5}}
    assert_problem(
        _route(client, keys, venue_id, {"from": {"x_m": 9, "y_m": 1}, "to": to_led5, "planner": "grid"}),
        422,
        "outside",
    )
    assert_problem(
        _route(client, keys, venue_id, {"from": {"x_m": 1, "y_m": 1}, "to": {"led_id": 9999}}), 404
    )
    assert_problem(
        _route(client, keys, venue_id, {"from": {"x_m": 1, "y_m": 1}, "to": {"led_id": 1, "node": "x"}}), 422
    )
    assert_problem(_route(client, keys, venue_id, {"to": to_led5}), 422)
    assert_problem(_route(client, keys, venue_id, {"from_fix": {"position": None}, "to": to_led5}), 422)
    # the graph planner needs a stored graph
    assert_problem(
        _route(client, keys, venue_id, {"from": {"x_m": 1, "y_m": 1}, "to": to_led5}), 404, "path graph"
    )
