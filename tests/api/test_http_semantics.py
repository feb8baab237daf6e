"""RFC 9110 semantics of the map's ETags, conditional reads, HEAD, and id path segments.

* JSON and CSV of a map carry distinct strong ETags (``"m<version>-json"`` / ``"m<version>-csv"``); a
  read compares with the exact representation, a write accepts either (both name one map version).
* HEAD answers wherever GET does, with GET's status and headers and no body — on TestClient and on a
  real server.
* An id path segment matches digits only: ``/leds/calibrate`` is not an LED id (405 with ``Allow``),
  ``/venues/abc`` is no route (404); out-of-range numbers stay 422.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any

import httpx
import pytest
from fastapi import APIRouter
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

import app.api.routes as package
from app.api.http_semantics import IdConvertor
from app.api.routes import cameras, controllers, leds, navigation, venues
from app.config import Settings
from tests.helpers.api import PIXEL_FRONT, assert_problem, led
from tests.helpers.database import Keys
from tests.helpers.live_server import live_server


def _leds_url(venue: dict[str, Any]) -> str:
    return f"/v1/venues/{venue['id']}/leds"


def _etag_version(etag: str) -> tuple[int, str]:
    """``"m7-json"`` → (7, "json"); fails the test for anything else."""
    assert etag.startswith('"m') and etag.endswith('"') and not etag.startswith("W/"), etag
    version, representation = etag.strip('"').removeprefix("m").split("-")
    return int(version), representation


# --- ETags per representation ------------------------------------------------------------------------


def test_json_and_csv_of_a_map_have_distinct_strong_etags_of_one_version(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    as_json = client.get(_leds_url(venue), headers=keys.viewer)
    as_csv = client.get(_leds_url(venue) + "?format=csv", headers=keys.viewer)
    version = as_json.json()["map_version"]
    assert _etag_version(as_json.headers["etag"]) == (version, "json")
    assert _etag_version(as_csv.headers["etag"]) == (version, "csv")
    assert as_csv.headers["content-type"].startswith("text/csv")


def test_a_read_is_not_modified_only_for_its_own_representations_etag(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    json_url, csv_url = _leds_url(venue), _leds_url(venue) + "?format=csv"
    json_tag = client.get(json_url, headers=keys.viewer).headers["etag"]
    csv_tag = client.get(csv_url, headers=keys.viewer).headers["etag"]

    def get(url: str, **headers: str) -> httpx.Response:
        return client.get(url, headers={**keys.viewer, **headers})

    # If-None-Match compares weakly, but with the representation about to be sent
    assert get(json_url, **{"If-None-Match": json_tag}).status_code == 304
    assert get(csv_url, **{"If-None-Match": "W/" + csv_tag}).status_code == 304
    cross = get(json_url, **{"If-None-Match": csv_tag})  # a CSV in cache is no copy of the JSON
    assert cross.status_code == 200 and cross.headers["etag"] == json_tag and cross.json()["leds"]
    assert get(csv_url, **{"If-None-Match": f"{json_tag}, {csv_tag}"}).status_code == 304
    # If-Match on a read compares strongly with the same representation
    assert get(csv_url, **{"If-Match": csv_tag}).status_code == 200
    assert_problem(get(csv_url, **{"If-Match": json_tag}), 412, "is at version")
    assert_problem(get(csv_url, **{"If-Match": "W/" + csv_tag}), 412)
    # a 304 carries the ETag it confirms
    assert get(csv_url, **{"If-None-Match": csv_tag}).headers["etag"] == csv_tag


def test_either_representations_etag_works_in_a_writes_if_match(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    url = _leds_url(venue)
    exported = client.get(url + "?format=csv", headers=keys.viewer)
    led_id = client.get(url, headers=keys.viewer).json()["leds"][0]["id"]
    patched = client.patch(
        f"{url}/{led_id}",
        json={"label": "via CSV tag"},
        headers={**keys.admin, "If-Match": exported.headers["etag"]},
    )
    assert patched.status_code == 200, patched.text
    version = _etag_version(patched.headers["etag"])[0]
    # the CSV's ETag is stale now, for the CSV PUT and for every other write
    csv_headers = {**keys.admin, "content-type": "text/csv"}
    stale = client.put(
        url, content=exported.text, headers={**csv_headers, "If-Match": exported.headers["etag"]}
    )
    assert_problem(stale, 412, f"is at version {version}")
    # the JSON ETag of the current version admits the CSV upload
    current_json = client.get(url, headers=keys.viewer).headers["etag"]
    replaced = client.put(url, content=exported.text, headers={**csv_headers, "If-Match": current_json})
    assert replaced.status_code == 200, replaced.text
    assert _etag_version(replaced.headers["etag"]) == (version + 1, "json")
    assert [l["label"] for l in replaced.json()["leds"]] == ["LED 1", "LED 5"]


@pytest.mark.parametrize(
    "tag",
    ['"2"', '"abc"', '"m2-xml"', '"m02-json"', '"m99999999999999999999999-json"', 'W/"m2-json"', '""'],
    ids=["bare-version", "foreign", "unknown-media", "leading-zero", "huge", "weak", "empty"],
)
def test_a_well_formed_etag_that_is_not_a_current_strong_one_is_412_not_an_error(
    client: TestClient, keys: Keys, venue: dict, tag: str
) -> None:
    """Syntactically fine entity-tags that are not the map's current strong ETag never match (RFC 9110)."""
    current = client.get(_leds_url(venue), headers=keys.viewer)
    assert _etag_version(current.headers["etag"])[0] == 2  # the venue fixture made one write
    problem = assert_problem(
        client.post(_leds_url(venue), json=led(2, 2, 70), headers={**keys.admin, "If-Match": tag}), 412
    )
    assert problem["current_version"] == 2
    # If-None-Match with such a tag holds: the write goes through
    applied = client.post(_leds_url(venue), json=led(2, 2, 70), headers={**keys.admin, "If-None-Match": tag})
    assert applied.status_code == (412 if tag == 'W/"m2-json"' else 201), applied.text  # weak compare


def test_an_led_and_the_path_graph_carry_the_map_etag_and_answer_conditional_reads(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    url = _leds_url(venue)
    led_id = client.get(url, headers=keys.viewer).json()["leds"][0]["id"]
    one = client.get(f"{url}/{led_id}", headers=keys.viewer)
    assert _etag_version(one.headers["etag"]) == (2, "json") and one.json()["id"] == led_id
    patched = client.patch(
        f"{url}/{led_id}", json={"label": "new"}, headers={**keys.admin, "If-Match": one.headers["etag"]}
    )
    again = client.get(f"{url}/{led_id}", headers={**keys.viewer, "If-None-Match": one.headers["etag"]})
    assert (
        again.status_code == 200 and again.headers["etag"] == patched.headers["etag"] != one.headers["etag"]
    )
    assert (
        client.get(
            f"{url}/{led_id}", headers={**keys.viewer, "If-None-Match": patched.headers["etag"]}
        ).status_code
        == 304
    )
    assert_problem(
        client.get(f"{url}/{led_id}", headers={**keys.viewer, "If-Match": one.headers["etag"]}), 412
    )

    paths_url = f"/v1/venues/{venue['id']}/paths"
    graph = {"nodes": [{"key": "a", "x_m": 0.5, "y_m": 0.5}, {"key": "b", "x_m": 2.5, "y_m": 0.5}],
             "edges": [{"from_key": "a", "to_key": "b"}]}  # fmt: skip
    put = client.put(paths_url, json=graph, headers={**keys.admin, "If-Match": patched.headers["etag"]})
    assert put.status_code == 200 and _etag_version(put.headers["etag"]) == (4, "json")
    read = client.get(paths_url, headers=keys.viewer)
    assert read.headers["etag"] == put.headers["etag"] and read.json()["map_version"] == 4
    assert (
        client.get(paths_url, headers={**keys.viewer, "If-None-Match": read.headers["etag"]}).status_code
        == 304
    )
    assert_problem(client.get(paths_url, headers={**keys.viewer, "If-Match": patched.headers["etag"]}), 412)


def test_every_write_without_if_match_is_applied(client: TestClient, keys: Keys, venue: dict) -> None:
    """One of each map write, none with If-Match (the whole-map PUTs with ``*``): each bumps the version once."""
    url = _leds_url(venue)
    start = client.get(url, headers=keys.viewer).json()["map_version"]
    csv_text = client.get(url + "?format=csv", headers=keys.viewer).text
    grid = [led(x, y, 10 + i, cdma_code_index=i, tx_power_w=1.0, lambertian_order=1.0)
            for i, (x, y) in enumerate([(0.5, 0.5), (2.5, 0.5), (0.5, 2.5), (2.5, 2.5)])]  # fmt: skip
    created = client.post(url, json=led(1, 2, 40), headers=keys.admin)
    responses = [
        created,
        client.patch(f"{url}/{created.json()['id']}", json={"label": "x"}, headers=keys.admin),
        client.delete(f"{url}/{created.json()['id']}", headers=keys.admin),
        client.put(
            url, content=csv_text, headers={**keys.admin, "content-type": "text/csv", "If-Match": "*"}
        ),
        client.put(url, json=grid, headers={**keys.admin, "If-Match": "*"}),
        client.put(f"/v1/venues/{venue['id']}/paths", json={"nodes": [], "edges": []}, headers=keys.admin),
        client.post(f"/v1/venues/{venue['id']}/paths/generate", headers=keys.admin),
    ]
    assert [r.status_code for r in responses] == [201, 200, 204, 200, 200, 200, 200], [
        r.text for r in responses
    ]
    assert client.get(url, headers=keys.viewer).json()["map_version"] == start + len(responses)


# --- HEAD --------------------------------------------------------------------------------------------


def _get_urls(client: TestClient, keys: Keys, venue: dict) -> list[str]:
    """One URL per GET route of the API (plus the CSV export), for a venue with LEDs, paths and records."""
    led_id = client.get(_leds_url(venue), headers=keys.viewer).json()["leds"][0]["id"]
    graph = {"nodes": [{"key": "a", "x_m": 1, "y_m": 1}], "edges": []}
    assert client.put(f"/v1/venues/{venue['id']}/paths", json=graph, headers=keys.admin).status_code == 200
    controller = client.post("/v1/controllers", json={"name": "c", "address": "loop://"}, headers=keys.admin)
    camera = client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin).json()
    other = client.post(
        "/v1/camera-profiles", json={**PIXEL_FRONT, "name": "other"}, headers=keys.admin
    ).json()
    rig = client.post(
        "/v1/stereo-rigs",
        json={"name": "rig", "left_camera_id": camera["id"], "right_camera_id": other["id"], "t_right_left_m": [0.1, 0, 0]},
        headers=keys.admin,
    ).json()  # fmt: skip
    v = venue["id"]
    return [
        "/v1/venues", f"/v1/venues/{v}", f"/v1/venues/{v}/leds", f"/v1/venues/{v}/leds?format=csv",
        f"/v1/venues/{v}/leds/{led_id}", f"/v1/venues/{v}/paths", "/v1/controllers",
        f"/v1/controllers/{controller.json()['id']}", "/v1/camera-profiles", f"/v1/camera-profiles/{camera['id']}",
        "/v1/stereo-rigs", f"/v1/stereo-rigs/{rig['id']}",
    ]  # fmt: skip


#: headers that describe the representation: HEAD must send GET's (RFC 9110 §9.3.2)
_SAME_HEADERS = ("etag", "content-type", "content-length", "content-disposition")


def test_head_answers_like_get_without_a_body(client: TestClient, keys: Keys, venue: dict) -> None:
    for url in _get_urls(client, keys, venue):
        got, head = client.get(url, headers=keys.admin), client.head(url, headers=keys.admin)
        assert (head.status_code, got.status_code) == (200, 200), url
        assert head.content == b"" and got.content, url
        assert {h: head.headers.get(h) for h in _SAME_HEADERS} == {
            h: got.headers.get(h) for h in _SAME_HEADERS
        }, url
    # conditional, failing and unauthenticated HEADs answer as GET does
    leds_url = _leds_url(venue)
    etag = client.get(leds_url, headers=keys.viewer).headers["etag"]
    assert client.head(leds_url, headers={**keys.viewer, "If-None-Match": etag}).status_code == 304
    assert client.head(leds_url, headers={**keys.viewer, "If-Match": '"m1-json"'}).status_code == 412
    missing = client.head("/v1/venues/999", headers=keys.viewer)
    assert missing.status_code == 404 and missing.headers["content-type"].startswith(
        "application/problem+json"
    )
    assert client.head(leds_url).status_code == 401


def test_head_on_a_real_server_sends_the_headers_and_no_body(settings: Settings, keys: Keys) -> None:
    """uvicorn, not the test transport, must drop the body and keep Content-Length (a raw socket read)."""
    with live_server(settings) as base, httpx.Client(base_url=base, headers=keys.admin) as http:
        venue = http.post(
            "/v1/venues", json={"name": "v", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}
        ).json()
        http.post(f"/v1/venues/{venue['id']}/leds", json=led(1, 1, 1))
        url = f"/v1/venues/{venue['id']}/leds?format=csv"
        got = http.get(url)
        head = http.head(url)
    assert head.status_code == 200 and head.content == b""
    assert head.headers["content-length"] == got.headers["content-length"] == str(len(got.content))
    assert (
        head.headers["etag"] == got.headers["etag"]
        and head.headers["content-type"] == got.headers["content-type"]
    )


_OWN_ROUTERS = [
    venues.router,
    leds.router,
    controllers.router,
    cameras.profiles,
    cameras.rigs,
    navigation.router,
]


def test_every_get_route_has_a_head_twin() -> None:
    """The routers of venues, LEDs, controllers, cameras and navigation."""
    for router in _OWN_ROUTERS:
        routes = [r for r in router.routes if isinstance(r, APIRoute)]
        gets = {r.path for r in routes if "GET" in r.methods}
        heads = {r.path for r in routes if "HEAD" in r.methods}
        assert gets and gets == heads, router.prefix


def test_every_id_segment_of_the_api_is_numeric() -> None:
    """Every path parameter of every route module's routes is an ``{…:id}`` segment (digits only)."""
    modules = [
        importlib.import_module(f"{package.__name__}.{m.name}")
        for m in pkgutil.iter_modules(package.__path__)
    ]
    routers = [value for module in modules for value in vars(module).values() if isinstance(value, APIRouter)]
    routes = [route for router in routers for route in router.routes if isinstance(route, APIRoute)]
    assert len(routes) > 30 and any(route.path.endswith("/fixes/camera") for route in routes)
    for route in routes:
        for name, convertor in route.param_convertors.items():
            assert isinstance(convertor, IdConvertor), f"{route.path}: {name} is not an {{…:id}} segment"


def test_head_twins_stay_out_of_the_openapi_document(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert not [path for path, operations in paths.items() if "head" in operations]
    assert "/v1/venues/{venue_id}/leds/{led_id}" in paths  # the convertor is not part of the documented path


# --- id path segments --------------------------------------------------------------------------------


def test_calibrate_is_not_an_led_id(client: TestClient, keys: Keys, venue: dict) -> None:
    url = _leds_url(venue) + "/calibrate"
    for method in ("GET", "PATCH", "DELETE", "PUT"):
        response = client.request(method, url, json={"label": "x"}, headers=keys.admin)
        assert_problem(response, 405)
        allowed = {m.strip() for m in response.headers["allow"].split(",")}
        assert "POST" in allowed and method not in allowed, (method, allowed)


@pytest.mark.parametrize("segment", ["abc", "1.5", "-1", "1e3", "%201", "0x10", "calibrate"])
def test_a_non_numeric_id_segment_matches_no_route(
    client: TestClient, keys: Keys, venue: dict, segment: str
) -> None:
    led_id = client.get(_leds_url(venue), headers=keys.viewer).json()["leds"][0]["id"]
    v = venue["id"]
    targets = [
        ("GET", f"/v1/venues/{segment}"), ("PATCH", f"/v1/venues/{segment}"), ("DELETE", f"/v1/venues/{segment}"),
        ("GET", f"/v1/venues/{segment}/leds"), ("GET", f"/v1/venues/{segment}/leds/{led_id}"),
        ("GET", f"/v1/venues/{segment}/paths"), ("POST", f"/v1/venues/{segment}/routes"),
        ("GET", f"/v1/controllers/{segment}"), ("DELETE", f"/v1/camera-profiles/{segment}"),
        ("PATCH", f"/v1/stereo-rigs/{segment}"),
    ]  # fmt: skip
    if segment != "calibrate":  # …/leds/calibrate is a route of its own (405 above)
        targets += [("GET", f"/v1/venues/{v}/leds/{segment}"), ("PATCH", f"/v1/venues/{v}/leds/{segment}")]
    for method, url in targets:
        response = client.request(method, url, json={}, headers=keys.admin)
        assert_problem(response, 404)


def test_numeric_ids_out_of_range_are_still_422(client: TestClient, keys: Keys) -> None:
    for url in ("/v1/venues/0", f"/v1/venues/{2**63}", "/v1/venues/" + "9" * 5000, "/v1/controllers/00"):
        assert_problem(client.get(url, headers=keys.admin), 422)
    assert client.get("/v1/venues/0001", headers=keys.admin).status_code == 404  # id 1, which does not exist
