"""Venue CRUD through the API."""

from __future__ import annotations

from fastapi.testclient import TestClient

from tests.helpers.api import assert_problem, led, snapshot
from tests.helpers.database import Keys


def test_create_read_update_delete_venue(client: TestClient, keys: Keys) -> None:
    created = client.post(
        "/v1/venues",
        json={"name": "hall", "size_x_m": 10, "size_y_m": 8, "size_z_m": 4, "y_axis_azimuth_deg": 90},
        headers=keys.admin,
    )
    assert created.status_code == 201
    venue = created.json()
    assert venue["map_version"] == 1 and venue["led_count"] == 0 and venue["y_axis_azimuth_deg"] == 90

    listed = client.get("/v1/venues", headers=keys.viewer).json()
    assert listed["total"] == 1 and listed["items"][0]["name"] == "hall"

    patched = client.patch(f"/v1/venues/{venue['id']}", json={"description": "main hall"}, headers=keys.admin)
    assert patched.status_code == 200 and patched.json()["description"] == "main hall"
    assert patched.json()["name"] == "hall"

    assert client.delete(f"/v1/venues/{venue['id']}", headers=keys.admin).status_code == 204
    assert_problem(client.get(f"/v1/venues/{venue['id']}", headers=keys.viewer), 404)


def test_list_venues_pages(client: TestClient, keys: Keys) -> None:
    for i in range(5):
        client.post(
            "/v1/venues",
            json={"name": f"v{i}", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1},
            headers=keys.admin,
        )
    page = client.get("/v1/venues?limit=2&offset=2", headers=keys.viewer).json()
    assert [v["name"] for v in page["items"]] == ["v2", "v3"] and page["total"] == 5
    assert_problem(client.get("/v1/venues?limit=0", headers=keys.viewer), 422)


def test_duplicate_venue_name_is_409(client: TestClient, keys: Keys, venue: dict) -> None:
    response = client.post(
        "/v1/venues", json={"name": "lab", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1}, headers=keys.admin
    )
    assert_problem(response, 409, "already exists")
    assert client.get("/v1/venues", headers=keys.viewer).json()["total"] == 1


def test_wrong_types_are_422_and_store_nothing(client: TestClient, keys: Keys) -> None:
    bad_bodies = [
        {"name": "x", "size_x_m": "wide", "size_y_m": 1, "size_z_m": 1},
        {"name": "x", "size_x_m": -1, "size_y_m": 1, "size_z_m": 1},
        {"name": "", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1},
        {"name": "x", "size_x_m": 1, "size_y_m": 1},
        {"name": "x", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1, "colour": "red"},
        [1, 2, 3],
    ]
    for body in bad_bodies:
        problem = assert_problem(client.post("/v1/venues", json=body, headers=keys.admin), 422)
        assert problem["errors"], body
    # NaN is not JSON, but Python clients can send it: refuse it explicitly
    raw = b'{"name": "x", "size_x_m": NaN, "size_y_m": 1, "size_z_m": 1}'
    assert_problem(
        client.post("/v1/venues", content=raw, headers={**keys.admin, "content-type": "application/json"}),
        422,
    )
    assert_problem(
        client.post(
            "/v1/venues",
            content=b"\xff\xfe garbage",
            headers={**keys.admin, "content-type": "application/json"},
        ),
        422,
    )
    assert client.get("/v1/venues", headers=keys.viewer).json()["total"] == 0


def test_unknown_venue_is_404_everywhere(client: TestClient, keys: Keys) -> None:
    assert_problem(client.get("/v1/venues/999", headers=keys.viewer), 404, "venue 999")
    assert_problem(client.patch("/v1/venues/999", json={"description": "x"}, headers=keys.admin), 404)
    assert_problem(client.delete("/v1/venues/999", headers=keys.admin), 404)
    assert_problem(client.get("/v1/venues/999/leds", headers=keys.viewer), 404)
    assert_problem(client.get("/v1/venues/not-a-number", headers=keys.viewer), 404)  # no such route


def test_shrinking_a_venue_below_its_leds_is_refused(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    response = client.patch(f"/v1/venues/{venue['id']}", json={"size_x_m": 1.0}, headers=keys.admin)
    assert_problem(response, 409, "outside the venue")
    assert snapshot(client, keys, venue["id"]) == before


def test_null_for_a_required_field_is_422(client: TestClient, keys: Keys, venue: dict) -> None:
    assert_problem(client.patch(f"/v1/venues/{venue['id']}", json={"name": None}, headers=keys.admin), 422)


def test_delete_venue_cascades_to_leds(client: TestClient, keys: Keys, venue: dict, database) -> None:
    from sqlalchemy import func, select

    from app.persistence.models import Led

    assert client.get(f"/v1/venues/{venue['id']}", headers=keys.viewer).json()["led_count"] == 2
    assert client.delete(f"/v1/venues/{venue['id']}", headers=keys.admin).status_code == 204
    with database.engine.connect() as connection:
        assert connection.scalar(select(func.count(Led.id))) == 0
    # the same name can be used again
    again = client.post(
        "/v1/venues", json={"name": "lab", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1}, headers=keys.admin
    )
    assert again.status_code == 201
    assert (
        client.put(
            f"/v1/venues/{again.json()['id']}/leds",
            json=[led(0.5, 0.5, 1, z_m=1.0)],
            headers={**keys.admin, "If-Match": "*"},
        ).status_code
        == 200
    )


def test_delete_venue_cascades_to_its_path_graph(
    client: TestClient, keys: Keys, venue: dict, database
) -> None:
    from sqlalchemy import func, select

    from app.persistence.models import PathEdge, PathGraph, PathNode
    from app.persistence.session import make_session_factory, session_scope

    with session_scope(make_session_factory(database.engine)) as session:
        graph = PathGraph(venue_id=venue["id"], source="uploaded")
        graph.nodes = [PathNode(key="a", x_m=0.5, y_m=0.5), PathNode(key="b", x_m=1.5, y_m=0.5)]
        graph.edges = [PathEdge(from_key="a", to_key="b", one_way=False)]
        session.add(graph)
        session.commit()
    assert client.delete(f"/v1/venues/{venue['id']}", headers=keys.admin).status_code == 204
    with database.engine.connect() as connection:
        counts = [
            connection.scalar(select(func.count()).select_from(t)) for t in (PathGraph, PathNode, PathEdge)
        ]
    assert counts == [0, 0, 0]
