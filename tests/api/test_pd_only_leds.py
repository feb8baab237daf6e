"""LEDs without a camera beacon or a lampshade diameter, and the photodiode model-error fraction ε.

A photodiode-only LED (no beacon, no diameter) is stored, read, exported and re-imported; an LED that no fix
could use (neither a beacon nor a photodiode parameter) is refused. Camera and photodiode fixes on venues
that mix both kinds of LED are simulated and compared with the simulator's truth.
"""

from __future__ import annotations

import itertools
from typing import Any

import jsonschema_rs
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.algorithms.photodiode.channel import LedEmitter
from app.api.schemas.leds import LedCreate
from app.simulation.photodiode import paper_c_receiver, simulate_powers
from tests.helpers.api import assert_problem, led, snapshot
from tests.helpers.camera_api import TOLERANCE_M, compass, png, post_frame, simulate
from tests.helpers.database import Keys

#: the usability rule's message (app.services.leds.usability_problem), as the API reports it
NEEDS_BEACON_OR_PD = "needs a camera beacon or a photodiode parameter"


def _leds_url(venue_id: int) -> str:
    return f"/v1/venues/{venue_id}/leds"


def _pd_led(x: float, y: float, z: float = 2.65, **extra: Any) -> dict[str, Any]:
    """A photodiode-only LED: no beacon, no diameter; Paper C's 5 W, θ½ = 60° emitter."""
    return {"x_m": x, "y_m": y, "z_m": z, "tx_power_w": 5.0, "half_power_angle_deg": 60.0, **extra}


def _strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in ("id", "created_at", "updated_at")} for r in rows]


def test_a_photodiode_only_led_is_stored_and_read_back(client: TestClient, keys: Keys, venue: dict) -> None:
    created = client.post(
        _leds_url(venue["id"]), json=_pd_led(1.0, 2.0, model_error_rel=0.03), headers=keys.admin
    )
    assert created.status_code == 201, created.text
    body = created.json()
    assert body["beacon"] is None and body["diameter_m"] is None and body["model_error_rel"] == 0.03
    read = client.get(f"{_leds_url(venue['id'])}/{body['id']}", headers=keys.viewer).json()
    assert read == body
    # beacon-less LEDs never clash with each other (NULLs are distinct in UNIQUE(venue, scheme, value))
    second = client.post(_leds_url(venue["id"]), json=_pd_led(2.0, 1.0), headers=keys.admin)
    assert second.status_code == 201, second.text
    assert second.json()["model_error_rel"] is None  # null: the venue's pd_model_error_rel applies
    # an LED with a beacon but no diameter is accepted too (a camera names it, but does not solve from it)
    no_diameter = {k: v for k, v in led(2.5, 2.5, 9).items() if k != "diameter_m"} | {"tx_power_w": 1.0}
    third = client.post(_leds_url(venue["id"]), json=no_diameter, headers=keys.admin)
    assert third.status_code == 201 and third.json()["diameter_m"] is None, third.text


def test_an_led_no_fix_could_use_is_422_and_changes_nothing(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    before = snapshot(client, keys, venue["id"])
    useless = {"x_m": 1.0, "y_m": 1.0, "z_m": 2.65, "diameter_m": 0.2, "lambertian_order": 1.0}
    assert_problem(
        client.post(_leds_url(venue["id"]), json=useless, headers=keys.admin), 422, NEEDS_BEACON_OR_PD
    )
    put = client.put(
        _leds_url(venue["id"]),
        json={"leds": [led(1, 1, 3), useless]},
        headers={**keys.admin, "If-Match": before[0]},
    )
    problem = assert_problem(put, 422, "body.leds.1: Value error, an LED " + NEEDS_BEACON_OR_PD)
    assert problem["errors"][0]["location"] == ["body", "leds", "1"]
    csv = "x_m,y_m,z_m,diameter_m,beacon_value\n1,1,2.65,0.2,\n"
    csv_headers = {**keys.admin, "content-type": "text/csv", "If-Match": before[0]}
    assert_problem(
        client.put(_leds_url(venue["id"]), content=csv, headers=csv_headers), 422, NEEDS_BEACON_OR_PD
    )
    # PATCHing the beacon away from an LED that has no photodiode parameter leaves it unusable
    led_id = before[2]["leds"][0]["id"]
    removed = client.patch(f"{_leds_url(venue['id'])}/{led_id}", json={"beacon": None}, headers=keys.admin)
    assert_problem(removed, 422, NEEDS_BEACON_OR_PD)
    for bad in (-0.01, 1.01):  # ε is a fraction: 0 (a perfect model) to 1 (100 %)
        assert_problem(
            client.post(_leds_url(venue["id"]), json=_pd_led(1, 1, model_error_rel=bad), headers=keys.admin),
            422,
        )
    assert snapshot(client, keys, venue["id"]) == before


def test_removing_a_beacon_keeps_an_led_with_a_photodiode_parameter(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    led_id = snapshot(client, keys, venue["id"])[2]["leds"][0]["id"]
    url = f"{_leds_url(venue['id'])}/{led_id}"
    assert client.patch(url, json={"cdma_code_index": 2}, headers=keys.admin).status_code == 200
    removed = client.patch(url, json={"beacon": None, "diameter_m": None}, headers=keys.admin)
    assert removed.status_code == 200, removed.text
    assert removed.json()["beacon"] is None and removed.json()["diameter_m"] is None
    # now the CDMA code is all it has left: clearing it too is refused
    assert_problem(
        client.patch(url, json={"cdma_code_index": None}, headers=keys.admin), 422, NEEDS_BEACON_OR_PD
    )
    # the beacon it gave up is free for another LED
    reused = client.post(_leds_url(venue["id"]), json=led(2.0, 2.0, 1), headers=keys.admin)
    assert reused.status_code == 201, reused.text


@pytest.mark.parametrize("extra", [{}, {"diameter_m": 0.1, "lambertian_order": 1.0}])
def test_the_published_usability_rule_agrees_with_the_validator(extra: dict[str, Any]) -> None:
    """For every mix of beacon and photodiode parameters, JSON Schema and validator accept the same LEDs."""
    schema = LedCreate.model_json_schema()
    choices = {"beacon": {"scheme": "manchester", "value": 1}, "tx_power_w": 1.0, "calibrated_gain": 1e-4,
               "cdma_code_index": 0}  # fmt: skip
    for values in itertools.product(["absent", "null", "value"], repeat=len(choices)):
        body: dict[str, Any] = {"x_m": 1, "y_m": 1, "z_m": 1, **extra}
        for (name, example), value in zip(choices.items(), values, strict=True):
            if value != "absent":
                body[name] = example if value == "value" else None
        try:
            LedCreate.model_validate(body)
            accepted = True
        except ValueError:
            accepted = False
        assert jsonschema_rs.is_valid(schema, body) == accepted, body
        assert accepted == any(v == "value" for v in values), body


def test_venue_pd_model_error_defaults_and_bounds(client: TestClient, keys: Keys) -> None:
    base = {"size_x_m": 3, "size_y_m": 3, "size_z_m": 4}
    plain = client.post("/v1/venues", json={"name": "a", **base}, headers=keys.admin)
    assert plain.status_code == 201 and plain.json()["pd_model_error_rel"] == 0.1
    stated = client.post(
        "/v1/venues", json={"name": "b", "pd_model_error_rel": 0.02, **base}, headers=keys.admin
    )
    assert stated.status_code == 201 and stated.json()["pd_model_error_rel"] == 0.02
    url = f"/v1/venues/{stated.json()['id']}"
    patched = client.patch(url, json={"pd_model_error_rel": 0.0}, headers=keys.admin)
    assert patched.status_code == 200 and patched.json()["pd_model_error_rel"] == 0.0
    for bad in (-0.1, 1.5, None, "a tenth"):
        assert_problem(client.patch(url, json={"pd_model_error_rel": bad}, headers=keys.admin), 422)
        assert_problem(client.post("/v1/venues", json={"name": "c", "pd_model_error_rel": bad, **base},
                                   headers=keys.admin), 422)  # fmt: skip
    assert client.get(url, headers=keys.viewer).json()["pd_model_error_rel"] == 0.0


def test_csv_round_trip_of_photodiode_only_leds_and_model_errors(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    etag = snapshot(client, keys, venue["id"])[0]
    leds = [
        led(0.5, 0.5, 1, model_error_rel=0.05),
        _pd_led(1.5, 0.5, cdma_code_index=0, model_error_rel=0.0),
        _pd_led(2.5, 0.5, calibrated_gain=1.6e-4, calibrated_order=1.2),
        {**led(1.5, 2.5, 7, tx_power_w=2.0), "diameter_m": None},
    ]
    stored = client.put(_leds_url(venue["id"]), json={"leds": leds}, headers={**keys.admin, "If-Match": etag})
    assert stored.status_code == 200, stored.text
    exported = client.get(_leds_url(venue["id"]) + "?format=csv", headers=keys.viewer)
    lines = exported.text.strip().splitlines()
    header = lines[0].split(",")
    pd_only = dict(zip(header, lines[2].split(","), strict=True))
    assert (pd_only["beacon_scheme"], pd_only["beacon_value"], pd_only["diameter_m"]) == ("", "", "")
    assert pd_only["model_error_rel"] == "0.0"
    reimported = client.put(
        _leds_url(venue["id"]),
        content=exported.text,
        headers={**keys.admin, "content-type": "text/csv", "If-Match": exported.headers["etag"]},
    )
    assert reimported.status_code == 200, reimported.text
    assert _strip(reimported.json()["leds"]) == _strip(stored.json()["leds"])
    assert [(l["beacon"], l["model_error_rel"]) for l in reimported.json()["leds"]] == [
        ({"scheme": "manchester", "value": 1}, 0.05),
        (None, 0.0),
        (None, None),
        ({"scheme": "manchester", "value": 7}, None),
    ]


def test_camera_fix_ignores_beacon_less_leds_and_reports_an_led_without_diameter(
    client: TestClient, keys: Keys, room: dict
) -> None:
    """Paper A's room, but LED 5's lamp is in the map as a photodiode-only LED (no beacon), LED 4 has no
    diameter, and two photodiode-only LEDs are added: the other lamps still give the true position."""
    venue_id = room["venue"]["id"]
    led5, led4 = room["leds"][5]["id"], room["leds"][4]["id"]
    url = _leds_url(venue_id)
    to_pd_only = client.patch(f"{url}/{led5}", json={"beacon": None, "tx_power_w": 5.0}, headers=keys.admin)
    assert to_pd_only.status_code == 200, to_pd_only.text
    assert client.patch(f"{url}/{led4}", json={"diameter_m": None}, headers=keys.admin).status_code == 200
    for x, y in ((0.9, 1.0), (2.0, 2.1)):
        assert client.post(url, json=_pd_led(x, y), headers=keys.admin).status_code == 201

    # below LED 5, wide view: LEDs 1, 2, 4, 5, 7 and 8 are all whole in the frame
    image, truth = simulate(23, (1.1, 1.5, 0.5), heading_deg=90.0)
    params = {
        "camera_profile_id": room["profile"]["id"],
        "imu": {"heading_deg": compass(91.0), "pitch_deg": 0, "roll_deg": 0},
    }
    response = post_frame(client, keys, venue_id, png(image), params)
    assert response.status_code == 200, response.text
    fix = response.json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    position = np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")])
    # TOLERANCE_M (tests/helpers/camera_api.py): the pose solver's error at 1080p; a wrong match is ≥ 1 m off
    assert np.linalg.norm(position - truth) < TOLERANCE_M, (position, truth)
    lamps = [l for l in fix["leds"] if not (l["rejected_reason"] or "").startswith("not used as a lamp")]
    named = {l["led_id"]: l for l in lamps if l["led_id"] is not None}
    # LED 5's lamp still flashes manchester 5, but no LED of the map sends it: no lamp is matched to LED 5
    assert led5 not in named
    unmatched = [l for l in lamps if l["led_id"] is None]
    assert len(unmatched) == 1 and unmatched[0]["rejected_reason"], unmatched
    # LED 4 is matched and named, but not solved from
    assert not named[led4]["used"] and named[led4]["rejected_reason"].startswith(
        f"LED {led4} has no diameter_m"
    )
    ids = {room["leds"][n]["id"] for n in (1, 2, 7, 8)}
    assert {led_id for led_id, l in named.items() if l["used"]} == ids


def test_pd_fix_from_photodiode_only_leds(client: TestClient, keys: Keys) -> None:
    """A venue whose photodiode LEDs have no beacon (and one camera-only LED): a fix from their powers by
    led_id lands on the simulated truth."""
    venue = client.post(
        "/v1/venues",
        json={"name": "pd hall", "size_x_m": 3, "size_y_m": 3, "size_z_m": 4},
        headers=keys.admin,
    ).json()
    # five LEDs, not the corners of a rectangle, so no mirror position explains the same powers
    layout = ((0.0, 0.0), (3.0, 0.2), (2.6, 3.0), (0.3, 2.7), (1.4, 1.1))
    body = [_pd_led(x, y, 4.0, cdma_code_index=i, model_error_rel=0.01) for i, (x, y) in enumerate(layout)]
    body.append(led(1.5, 1.5, 3, z_m=4.0))  # a camera-only LED: no photodiode parameters, not measured
    stored = client.put(_leds_url(venue["id"]), json=body, headers={**keys.admin, "If-Match": "*"})
    assert stored.status_code == 200, stored.text
    pd_leds = [l for l in stored.json()["leds"] if l["beacon"] is None]
    assert len(pd_leds) == 5

    truth = np.array([1.1, 1.9, 0.8])
    emitters = tuple(
        LedEmitter.from_half_power_angle((l["x_m"], l["y_m"], l["z_m"]), 5.0, 60.0) for l in pd_leds
    )
    samples = simulate_powers(
        np.array([truth]), emitters, paper_c_receiver(), np.random.default_rng(41), snr_db=40.0
    )
    measurements = [
        {"led_id": l["id"], "power": float(p), "sigma": float(s)}
        for l, p, s in zip(pd_leds, samples.measured[0], samples.sigmas[0], strict=True)
    ]
    response = client.post(
        f"/v1/venues/{venue['id']}/fixes/pd", json={"measurements": measurements}, headers=keys.device
    )
    assert response.status_code == 200, response.text
    fix = response.json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    error = np.linalg.norm(np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")]) - truth)
    # 40 dB from five LEDs 3.2 m above: the bound is millimetres (tests/api/test_pd_fixes.py's CRLB at
    # Paper C's point is ~2 mm); 5 cm fails any fix that used the wrong LED positions or a mirror solution
    assert error < 0.05, fix
    assert {l["led_id"] for l in fix["leds"]} == {l["id"] for l in pd_leds}
    assert all(l["beacon"] is None for l in fix["leds"])
