"""LED maps: single-LED CRUD, whole-map replacement, ETag / If-Match, JSON and CSV import/export."""

from __future__ import annotations

from fastapi.testclient import TestClient

from tests.helpers.api import assert_problem, led, snapshot
from tests.helpers.database import Keys


def _leds_url(venue: dict) -> str:
    return f"/v1/venues/{venue['id']}/leds"


def test_led_map_carries_an_etag_that_every_change_bumps(client: TestClient, keys: Keys, venue: dict) -> None:
    first = client.get(_leds_url(venue), headers=keys.viewer)
    assert first.status_code == 200
    etag = first.headers["etag"]
    assert etag == f'"m{first.json()["map_version"]}-json"'
    assert [l["label"] for l in first.json()["leds"]] == ["LED 1", "LED 5"]

    created = client.post(_leds_url(venue), json=led(2.503, 2.578, 9, label="LED 9"), headers=keys.admin)
    assert created.status_code == 201
    assert created.json()["facing"] == [0.0, 0.0, -1.0]
    assert created.headers["etag"] != etag
    second = client.get(_leds_url(venue), headers=keys.viewer)
    assert second.headers["etag"] == created.headers["etag"]
    assert (
        client.get(f"/v1/venues/{venue['id']}", headers=keys.viewer).json()["map_version"]
        == second.json()["map_version"]
    )

    not_modified = client.get(
        _leds_url(venue), headers={**keys.viewer, "If-None-Match": second.headers["etag"]}
    )
    assert not_modified.status_code == 304


def test_patch_and_delete_one_led(client: TestClient, keys: Keys, venue: dict) -> None:
    led_id = client.get(_leds_url(venue), headers=keys.viewer).json()["leds"][0]["id"]
    patched = client.patch(
        f"{_leds_url(venue)}/{led_id}", json={"x_m": 0.5, "tx_power_w": 5.0}, headers=keys.admin
    )
    assert patched.status_code == 200, patched.text
    assert patched.json()["x_m"] == 0.5 and patched.json()["tx_power_w"] == 5.0
    cleared = client.patch(f"{_leds_url(venue)}/{led_id}", json={"tx_power_w": None}, headers=keys.admin)
    assert cleared.json()["tx_power_w"] is None
    assert client.delete(f"{_leds_url(venue)}/{led_id}", headers=keys.admin).status_code == 204
    assert_problem(client.get(f"{_leds_url(venue)}/{led_id}", headers=keys.viewer), 404)
    assert len(client.get(_leds_url(venue), headers=keys.viewer).json()["leds"]) == 1


def test_led_outside_the_venue_is_422_and_changes_nothing(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    before = snapshot(client, keys, venue["id"])
    assert_problem(
        client.post(_leds_url(venue), json=led(3.5, 1.0, 7), headers=keys.admin), 422, "outside venue"
    )
    assert_problem(client.post(_leds_url(venue), json=led(1.0, 1.0, 7, z_m=2.7), headers=keys.admin), 422)
    led_id = before[2]["leds"][0]["id"]
    assert_problem(client.patch(f"{_leds_url(venue)}/{led_id}", json={"y_m": -0.1}, headers=keys.admin), 422)
    bulk = client.put(
        _leds_url(venue),
        json={"leds": [led(1, 1, 1), led(9, 1, 2)]},
        headers={**keys.admin, "If-Match": before[0]},
    )
    problem = assert_problem(bulk, 422, "LED #2")
    assert problem["errors"][0]["index"] == 1
    assert snapshot(client, keys, venue["id"]) == before


def test_duplicate_beacon_is_409_and_changes_nothing(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    assert_problem(
        client.post(_leds_url(venue), json=led(2.0, 2.0, 5), headers=keys.admin), 409, "beacon manchester 5"
    )
    led_id = before[2]["leds"][0]["id"]
    assert_problem(
        client.patch(
            f"{_leds_url(venue)}/{led_id}",
            json={"beacon": {"scheme": "manchester", "value": 5}},
            headers=keys.admin,
        ),
        409,
    )
    bulk = client.put(
        _leds_url(venue),
        json={"leds": [led(1, 1, 3), led(2, 2, 3)]},
        headers={**keys.admin, "If-Match": before[0]},
    )
    assert_problem(bulk, 409, "LED #2")
    assert snapshot(client, keys, venue["id"]) == before
    # the same value under another scheme is a different beacon
    tone = client.post(
        _leds_url(venue),
        json={**led(2.0, 2.0, 0), "beacon": {"scheme": "tone", "value": 2000}},
        headers=keys.admin,
    )
    assert tone.status_code == 201


def test_beacon_values_are_checked_per_scheme(client: TestClient, keys: Keys, venue: dict) -> None:
    for beacon in (
        {"scheme": "manchester", "value": 256},
        {"scheme": "tone", "value": 5},
        {"scheme": "morse", "value": 1},
    ):
        assert_problem(
            client.post(_leds_url(venue), json={**led(1, 1, 0), "beacon": beacon}, headers=keys.admin), 422
        )


def test_stale_if_match_is_412_and_changes_nothing(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    # admin A and admin B both read version v; A writes first
    first = client.put(_leds_url(venue), json=[led(1, 1, 1)], headers={**keys.admin, "If-Match": before[0]})
    assert first.status_code == 200
    after_first = snapshot(client, keys, venue["id"])
    second = client.put(_leds_url(venue), json=[led(2, 2, 2)], headers={**keys.admin, "If-Match": before[0]})
    problem = assert_problem(second, 412, "GET it again")
    assert problem["current_version"] == after_first[2]["map_version"]
    assert_problem(
        client.post(_leds_url(venue), json=led(2, 2, 2), headers={**keys.admin, "If-Match": before[0]}), 412
    )
    assert_problem(
        client.delete(
            f"{_leds_url(venue)}/{after_first[2]['leds'][0]['id']}",
            headers={**keys.admin, "If-Match": before[0]},
        ),
        412,
    )
    assert snapshot(client, keys, venue["id"]) == after_first


def test_whole_map_replacement_needs_if_match(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    assert_problem(client.put(_leds_url(venue), json=[led(1, 1, 1)], headers=keys.admin), 428, "If-Match")
    assert_problem(
        client.put(_leds_url(venue), json=[led(1, 1, 1)], headers={**keys.admin, "If-Match": "v7"}), 422
    )
    assert snapshot(client, keys, venue["id"]) == before


def test_replace_map_is_atomic(client: TestClient, keys: Keys, venue: dict) -> None:
    etag = snapshot(client, keys, venue["id"])[0]
    new_map = [led(0.1 * i + 0.1, 1.0, i) for i in range(20)]
    response = client.put(_leds_url(venue), json={"leds": new_map}, headers={**keys.admin, "If-Match": etag})
    assert response.status_code == 200
    assert [l["beacon"]["value"] for l in response.json()["leds"]] == list(range(20))
    assert response.headers["etag"] == f'"m{response.json()["map_version"]}-json"'


def test_csv_export_import_round_trip(client: TestClient, keys: Keys, venue: dict) -> None:
    exported = client.get(_leds_url(venue) + "?format=csv", headers=keys.viewer)
    assert exported.status_code == 200 and exported.headers["content-type"].startswith("text/csv")
    lines = exported.text.strip().splitlines()
    assert lines[0].startswith("label,x_m,y_m,z_m,diameter_m,beacon_scheme,beacon_value")
    assert len(lines) == 3
    before = client.get(_leds_url(venue), headers=keys.viewer).json()["leds"]
    reimported = client.put(
        _leds_url(venue),
        content=exported.text,
        headers={**keys.admin, "content-type": "text/csv", "If-Match": exported.headers["etag"]},
    )
    assert reimported.status_code == 200, reimported.text
    after = reimported.json()["leds"]
    strip = lambda rows: [
        {k: v for k, v in r.items() if k not in ("id", "created_at", "updated_at")} for r in rows
    ]
    assert strip(after) == strip(before)


def test_csv_with_defaults_and_semicolons(client: TestClient, keys: Keys, venue: dict) -> None:
    body = "x_m;y_m;z_m;diameter_m;beacon_value\n0.5;0.5;2.65;0.2;11\n1.5;0.5;2.65;0.2;12\n"
    response = client.put(
        _leds_url(venue), content=body, headers={**keys.admin, "content-type": "text/csv", "If-Match": "*"}
    )
    assert response.status_code == 200, response.text
    assert [l["beacon"] for l in response.json()["leds"]] == [
        {"scheme": "manchester", "value": 11},
        {"scheme": "manchester", "value": 12},
    ]


def test_broken_csv_is_422_with_line_numbers_and_changes_nothing(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    before = snapshot(client, keys, venue["id"])
    headers = {**keys.admin, "content-type": "text/csv", "If-Match": before[0]}
    cases = {
        "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,2.65,0.2,1\n0.5,abc,2.65,0.2,2\n": "line 3, y_m",
        # an empty diameter is an unknown lampshade (allowed); an empty height is not
        "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,,0.2,1\n": "line 2, z_m",
        # a scheme without a value; and no beacon with no photodiode parameter either
        "x_m,y_m,z_m,diameter_m,beacon_scheme,beacon_value\n0.5,0.5,2.65,0.2,tone,\n": "line 2, beacon_value",
        "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,2.65,0.2,\n": "needs a camera beacon or a photodiode",
        "x_m,y_m,z_m,diameter_m,colour\n": "unknown column",
        "x_m,y_m\n1,1\n": "missing required",
        "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,2.65,0.2,1,99\n": "more cells",
        "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,2.65,-0.2,1\n": "line 2, diameter_m",
        "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,2.65,0.2,nan\n": "line 2, beacon_value",
        "": "empty",
    }
    for body, expected in cases.items():
        problem = assert_problem(client.put(_leds_url(venue), content=body, headers=headers), 422, expected)
        assert "errors" in problem or expected == "empty"
    assert_problem(
        client.put(_leds_url(venue), content=b"\x89PNG\r\n\x1a\n\x00\xff", headers=headers), 422, "UTF-8"
    )
    assert_problem(
        client.put(
            _leds_url(venue), content=b"<xml/>", headers={**headers, "content-type": "application/xml"}
        ),
        415,
    )
    assert snapshot(client, keys, venue["id"]) == before


def test_huge_body_is_413_and_changes_nothing(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    huge = b'{"leds": [' + b" " * (50 * 1024 * 1024) + b"]}"
    headers = {**keys.admin, "content-type": "application/json", "If-Match": before[0]}
    assert_problem(client.put(_leds_url(venue), content=huge, headers=headers), 413, "limit")

    # without Content-Length (chunked upload) the limit holds while streaming
    def chunks():
        for _ in range(60):
            yield b" " * (1024 * 1024)

    assert_problem(client.put(_leds_url(venue), content=chunks(), headers=headers), 413)
    assert snapshot(client, keys, venue["id"]) == before


def test_wrong_led_fields_are_422(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    bad = [
        {**led(1, 1, 30), "x_m": "one"},
        {**led(1, 1, 30), "diameter_m": 0},
        {**led(1, 1, 30), "facing": [0, 0, 0]},
        {**led(1, 1, 30), "lambertian_order": 1, "half_power_angle_deg": 60},
        {**led(1, 1, 30), "channel": 3},
        {**led(1, 1, 30), "controller_id": 12345},
        {k: v for k, v in led(1, 1, 30).items() if k != "beacon"},
    ]
    for body in bad:
        response = client.post(_leds_url(venue), json=body, headers=keys.admin)
        assert response.status_code == 422, (body, response.text)
    assert snapshot(client, keys, venue["id"]) == before


def test_facing_is_normalised(client: TestClient, keys: Keys, venue: dict) -> None:
    response = client.post(_leds_url(venue), json={**led(1, 1, 40), "facing": [0, 0, -2]}, headers=keys.admin)
    assert response.json()["facing"] == [0.0, 0.0, -1.0]
