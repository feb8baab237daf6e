"""The README's error rules ("Errors", "Concurrent edits"), each sent as a client would send it.

Every refused write must leave the stored data unchanged, so most tests compare a snapshot.
"""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.helpers.api import PIXEL_FRONT, assert_problem, led, snapshot
from tests.helpers.database import Keys


def _leds_url(venue: dict) -> str:
    return f"/v1/venues/{venue['id']}/leds"


# --- 409: duplicates ------------------------------------------------------------------------------------


def test_duplicate_cdma_code_in_one_venue_is_409_and_changes_nothing(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    url = _leds_url(venue)
    coded = client.post(url, json=led(2.0, 2.0, 30, cdma_code_index=4), headers=keys.admin)
    assert coded.status_code == 201, coded.text
    before = snapshot(client, keys, venue["id"])
    assert_problem(
        client.post(url, json=led(2.5, 2.0, 31, cdma_code_index=4), headers=keys.admin), 409, "CDMA code 4"
    )
    other = before[2]["leds"][0]["id"]
    assert_problem(client.patch(f"{url}/{other}", json={"cdma_code_index": 4}, headers=keys.admin), 409)
    bulk = [led(1, 1, 1, cdma_code_index=0), led(2, 2, 2, cdma_code_index=0)]
    assert_problem(client.put(url, json=bulk, headers={**keys.admin, "If-Match": "*"}), 409, "LED #2")
    assert snapshot(client, keys, venue["id"]) == before
    # the same code in another venue is fine
    hall = client.post(
        "/v1/venues", json={"name": "hall", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}, headers=keys.admin
    ).json()
    again = client.post(
        f"/v1/venues/{hall['id']}/leds", json=led(1, 1, 30, cdma_code_index=4), headers=keys.admin
    )
    assert again.status_code == 201, again.text


def test_duplicate_names_are_409_for_every_named_record(client: TestClient, keys: Keys, venue: dict) -> None:
    profile = client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin)
    assert profile.status_code == 201
    assert_problem(
        client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin), 409, "already exists"
    )
    other = client.post(
        "/v1/camera-profiles", json={**PIXEL_FRONT, "name": "other"}, headers=keys.admin
    ).json()
    rig = {"name": "rig", "left_camera_id": profile.json()["id"], "right_camera_id": other["id"],
           "t_right_left_m": [-0.1, 0, 0]}  # fmt: skip
    assert client.post("/v1/stereo-rigs", json=rig, headers=keys.admin).status_code == 201
    assert_problem(client.post("/v1/stereo-rigs", json=rig, headers=keys.admin), 409, "already exists")
    # renaming onto a taken name is the same 409, and changes nothing
    assert_problem(
        client.patch(
            f"/v1/camera-profiles/{other['id']}", json={"name": PIXEL_FRONT["name"]}, headers=keys.admin
        ),
        409,
    )
    hall = client.post(
        "/v1/venues", json={"name": "hall", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}, headers=keys.admin
    ).json()
    assert_problem(client.patch(f"/v1/venues/{hall['id']}", json={"name": "lab"}, headers=keys.admin), 409)
    assert client.get(f"/v1/venues/{hall['id']}", headers=keys.viewer).json()["name"] == "hall"
    assert client.get(f"/v1/camera-profiles/{other['id']}", headers=keys.viewer).json()["name"] == "other"


# --- 404: unknown ids ---------------------------------------------------------------------------------------


def test_unknown_ids_are_404_with_a_clear_message(client: TestClient, keys: Keys, venue: dict) -> None:
    for url, what in (
        ("/v1/camera-profiles/999", "camera profile 999 does not exist"),
        ("/v1/stereo-rigs/999", "stereo rig 999 does not exist"),
        ("/v1/controllers/999", "controller 999 does not exist"),
        (f"{_leds_url(venue)}/999", f"LED 999 does not exist in venue {venue['id']}"),
    ):
        assert_problem(client.get(url, headers=keys.admin), 404, what)
        assert_problem(client.patch(url, json={}, headers=keys.admin), 404, what)
        assert_problem(client.delete(url, headers=keys.admin), 404, what)
    # an LED exists, but in another venue: not found from this one
    led_id = client.get(_leds_url(venue), headers=keys.viewer).json()["leds"][0]["id"]
    hall = client.post(
        "/v1/venues", json={"name": "hall", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}, headers=keys.admin
    ).json()
    problem = assert_problem(
        client.get(f"/v1/venues/{hall['id']}/leds/{led_id}", headers=keys.viewer),
        404,
        f"in venue {hall['id']}",
    )
    assert problem["led_id"] == led_id and problem["venue_id"] == hall["id"]
    assert_problem(client.get("/v1/venues/999", headers=keys.viewer), 404, "venue 999 does not exist")


# --- 422: types, unknown fields, numeric strings ------------------------------------------------------------


def test_numeric_strings_are_read_as_numbers(client: TestClient, keys: Keys) -> None:
    created = client.post(
        "/v1/venues",
        json={
            "name": "hall",
            "size_x_m": "3.2",
            "size_y_m": "3",
            "size_z_m": " 2.65 ",
            "y_axis_azimuth_deg": "90",
        },
        headers=keys.admin,
    )
    assert created.status_code == 201, created.text
    venue = created.json()
    assert (venue["size_x_m"], venue["size_y_m"], venue["size_z_m"], venue["y_axis_azimuth_deg"]) == (
        3.2,
        3,
        2.65,
        90,
    )
    body = {**led(1, 1, 0), "x_m": "1.5", "z_m": "2", "beacon": {"scheme": "manchester", "value": "7"},
            "cdma_code_index": "3", "facing": ["0", "0", "-1"]}  # fmt: skip
    stored = client.post(_leds_url(venue), json=body, headers=keys.admin)
    assert stored.status_code == 201, stored.text
    read = stored.json()
    assert (read["x_m"], read["z_m"], read["beacon"]["value"], read["cdma_code_index"]) == (1.5, 2.0, 7, 3)
    patched = client.patch(f"{_leds_url(venue)}/{read['id']}", json={"diameter_m": "0.3"}, headers=keys.admin)
    assert patched.status_code == 200 and patched.json()["diameter_m"] == 0.3
    assert (
        client.patch(f"/v1/venues/{venue['id']}", json={"size_y_m": "4"}, headers=keys.admin).json()[
            "size_y_m"
        ]
        == 4
    )


@pytest.mark.parametrize("value", ["wide", "NaN", "nan", "inf", "-Infinity", ""])
def test_strings_that_are_not_finite_numbers_are_422(client: TestClient, keys: Keys, value: str) -> None:
    body = {"name": "hall", "size_x_m": value, "size_y_m": 3, "size_z_m": 3}
    problem = assert_problem(client.post("/v1/venues", json=body, headers=keys.admin), 422, "size_x_m")
    assert problem["errors"][0]["location"] == ["body", "size_x_m"]
    assert client.get("/v1/venues", headers=keys.viewer).json()["total"] == 0


def test_unknown_fields_are_422_on_create_and_patch(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    led_id = before[2]["leds"][0]["id"]
    for method, url, body in (
        ("post", _leds_url(venue), {**led(2, 2, 40), "colour": "red"}),
        ("patch", f"{_leds_url(venue)}/{led_id}", {"colour": "red"}),
        ("patch", f"/v1/venues/{venue['id']}", {"colour": "red"}),
        ("post", "/v1/controllers", {"name": "c", "address": "loop://", "colour": "red"}),
    ):
        problem = assert_problem(client.request(method, url, json=body, headers=keys.admin), 422, "colour")
        assert problem["errors"][0]["type"] == "extra_forbidden"
    assert snapshot(client, keys, venue["id"]) == before


# --- 413: bodies over the limits ----------------------------------------------------------------------------


def test_camera_frame_over_the_upload_limit_is_413(settings: Settings, keys: Keys) -> None:
    limits = {"max_upload_bytes": 50_000, "max_body_bytes": 10_000}
    with TestClient(create_app(settings.model_copy(update=limits))) as small:
        venue = small.post(
            "/v1/venues", json={"name": "v", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}, headers=keys.admin
        ).json()
        url = f"/v1/venues/{venue['id']}/fixes/camera"
        frame = b"\x89PNG\r\n\x1a\n" + b"\x00" * 80_000
        response = small.post(
            url, files={"frame": ("frame.png", frame, "image/png")}, data={"params": json.dumps({})},
            headers=keys.device,
        )  # fmt: skip
        problem = assert_problem(response, 413, "limit of 50000 bytes")
        assert problem["type"].endswith("/payload-too-large") and problem["instance"] == url
        # a non-multipart body to the same route gets the (smaller) JSON body limit
        assert_problem(
            small.post(url, content=b"{" + b" " * 20_000 + b"}",
                       headers={**keys.device, "content-type": "application/json"}),
            413, "limit of 10000 bytes",
        )  # fmt: skip


def test_413_problems_look_the_same_however_the_limit_is_detected(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    """Content-Length over the limit (middleware) and a chunked body over it (handler): one problem type."""
    headers = {**keys.admin, "content-type": "application/json", "If-Match": "*"}
    declared = client.put(_leds_url(venue), content=b" " * (5 * 1024 * 1024), headers=headers)

    def chunks():
        for _ in range(6):
            yield b" " * (1024 * 1024)

    streamed = client.put(_leds_url(venue), content=chunks(), headers=headers)
    bodies = [assert_problem(r, 413) for r in (declared, streamed)]
    assert {b["type"] for b in bodies} == {"https://vlp.dev/problems/payload-too-large"}
    assert {b["title"] for b in bodies} == {"Payload too large"}
    assert all(b["request_id"] and b["instance"] == _leds_url(venue) for b in bodies)


# --- 412 / 428: concurrent edits ------------------------------------------------------------------------------


def test_stale_if_match_is_412_on_every_map_write(client: TestClient, keys: Keys, venue: dict) -> None:
    url = _leds_url(venue)
    stale = snapshot(client, keys, venue["id"])[0]
    assert client.post(url, json=led(2, 2, 60), headers=keys.admin).status_code == 201  # someone else writes
    before = snapshot(client, keys, venue["id"])
    led_id = before[2]["leds"][0]["id"]
    graph = {"nodes": [{"key": "a", "x_m": 1, "y_m": 1}], "edges": []}
    for method, target, body in (
        ("patch", f"{url}/{led_id}", {"label": "x"}),
        ("put", f"/v1/venues/{venue['id']}/paths", graph),
        ("delete", f"{url}/{led_id}", None),
    ):
        problem = assert_problem(
            client.request(method, target, json=body, headers={**keys.admin, "If-Match": stale}), 412
        )
        assert problem["current_version"] == before[2]["map_version"]
    # a reader holding a stale ETag who asks for If-Match on a GET is told too
    assert_problem(client.get(url, headers={**keys.viewer, "If-Match": stale}), 412, "is at version")
    assert client.get(url, headers={**keys.viewer, "If-Match": before[0]}).status_code == 200
    assert snapshot(client, keys, venue["id"]) == before


def test_if_match_may_list_several_etags(client: TestClient, keys: Keys, venue: dict) -> None:
    etag = snapshot(client, keys, venue["id"])[0]
    listed = f'"999", {etag}, W/"998"'
    response = client.post(_leds_url(venue), json=led(2, 2, 61), headers={**keys.admin, "If-Match": listed})
    assert response.status_code == 201, response.text


def test_missing_if_match_on_a_whole_map_put_is_428_json_and_csv(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    before = snapshot(client, keys, venue["id"])
    csv_body = "x_m,y_m,z_m,diameter_m,beacon_value\n0.5,0.5,2.65,0.2,11\n"
    assert_problem(
        client.put(_leds_url(venue), content=csv_body, headers={**keys.admin, "content-type": "text/csv"}),
        428,
        "If-Match",
    )
    assert_problem(client.put(_leds_url(venue), json={"leds": []}, headers=keys.admin), 428)
    # the single-LED writes do not need one
    assert client.post(_leds_url(venue), json=led(2, 2, 62), headers=keys.admin).status_code == 201
    assert snapshot(client, keys, venue["id"])[2]["map_version"] == before[2]["map_version"] + 1


def test_if_none_match_star_never_holds_for_a_write(client: TestClient, keys: Keys, venue: dict) -> None:
    """RFC 9110 §13.1.2: ``If-None-Match: *`` means "only if there is none"; every venue has a map."""
    before = snapshot(client, keys, venue["id"])
    url = _leds_url(venue)
    led_id = before[2]["leds"][0]["id"]
    star = {**keys.admin, "If-None-Match": "*"}
    for response in (
        client.put(url, json=[led(1, 1, 1)], headers={**star, "If-Match": "*"}),
        client.post(url, json=led(2, 2, 63), headers=star),
        client.patch(f"{url}/{led_id}", json={"label": "x"}, headers=star),
        client.delete(f"{url}/{led_id}", headers=star),
    ):
        assert_problem(response, 412, "If-None-Match")
    # If-None-Match naming the current ETag (weakly) fails too; naming an old one holds
    assert_problem(
        client.post(url, json=led(2, 2, 63), headers={**keys.admin, "If-None-Match": "W/" + before[0]}), 412
    )
    assert snapshot(client, keys, venue["id"]) == before
    applied = client.post(url, json=led(2, 2, 63), headers={**keys.admin, "If-None-Match": '"1"'})
    assert applied.status_code == 201, applied.text
    # and on a GET it is a 304 whatever the version
    assert client.get(url, headers={**keys.viewer, "If-None-Match": "*"}).status_code == 304


def test_a_weak_etag_never_satisfies_if_match(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    weak = {**keys.admin, "If-Match": "W/" + before[0]}
    url = _leds_url(venue)
    led_id = before[2]["leds"][0]["id"]
    for response in (
        client.post(url, json=led(2, 2, 64), headers=weak),
        client.patch(f"{url}/{led_id}", json={"label": "x"}, headers=weak),
        client.delete(f"{url}/{led_id}", headers=weak),
        client.put(f"/v1/venues/{venue['id']}/paths", json={"nodes": [], "edges": []}, headers=weak),
    ):
        assert_problem(response, 412)
    assert snapshot(client, keys, venue["id"]) == before
    # If-None-Match compares weakly: the weak form of the current ETag is "not modified"
    assert client.get(url, headers={**keys.viewer, "If-None-Match": "W/" + before[0]}).status_code == 304


def test_malformed_if_match_is_422_and_malformed_if_none_match_is_ignored(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    before = snapshot(client, keys, venue["id"])
    assert_problem(
        client.post(_leds_url(venue), json=led(2, 2, 65), headers={**keys.admin, "If-Match": "7"}), 422
    )
    assert client.get(_leds_url(venue), headers={**keys.viewer, "If-None-Match": "seven"}).status_code == 200
    assert snapshot(client, keys, venue["id"]) == before
