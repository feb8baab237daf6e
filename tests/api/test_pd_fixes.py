"""POST /v1/venues/{id}/fixes/pd and /leds/calibrate on Paper C's room (simulate → solve → compare)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_cdma_stream, simulate_powers
from tests.helpers.api import assert_problem, snapshot
from tests.helpers.database import Keys


def _measure(room: dict, position: tuple[float, float, float], seed: int, snr_db: float = 40.0) -> list[dict]:
    samples = simulate_powers(
        np.array([position]), paper_c_leds(), paper_c_receiver(), np.random.default_rng(seed), snr_db=snr_db
    )
    return [
        {"led_id": led["id"], "power": float(p), "sigma": float(s)}
        for led, p, s in zip(room["leds"], samples.measured[0], samples.sigmas[0], strict=True)
    ]


def lsq_crlb_m(client: TestClient, keys: Keys, room: dict) -> float:
    """The CRLB the service reports for the test point (40 dB)."""
    fix = _fix(
        client, keys, room["venue"]["id"], {"measurements": _measure(room, (1.0, 2.0, 0.75), 3)}
    ).json()
    return fix["uncertainty"]["crlb_m"]


def _survey(room: dict, positions: np.ndarray, rng: np.random.Generator) -> list[dict]:
    """A calibration survey body: Paper C's powers at 40 dB at each known position (S, 3)."""
    samples = simulate_powers(positions, paper_c_leds(), paper_c_receiver(), rng, snr_db=40.0)
    return [
        {"x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]),
         "measurements": [{"led_id": led["id"], "power": float(w)} for led, w in zip(room["leds"], row, strict=True)]}
        for p, row in zip(positions, samples.measured, strict=True)
    ]  # fmt: skip


def _fix(client: TestClient, keys: Keys, venue_id: int, body: dict) -> Any:
    return client.post(f"/v1/venues/{venue_id}/fixes/pd", json=body, headers=keys.device)


@pytest.mark.parametrize("solver", ["lsq", "trilateration", "immune"])
def test_pd_fix_from_powers(client: TestClient, keys: Keys, room_c: dict, solver: str) -> None:
    truth = np.array([1.0, 2.0, 0.75])
    response = _fix(
        client,
        keys,
        room_c["venue"]["id"],
        {
            "measurements": _measure(room_c, tuple(truth), 3),
            "solver": solver,
            **({"seed": 4} if solver == "immune" else {}),
        },
    )
    assert response.status_code == 200, response.text
    fix = response.json()
    assert fix["modality"] == "pd" and fix["method"] == solver
    assert fix["position"] is not None, fix["no_fix_reason"]
    error = np.linalg.norm(np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")]) - truth)
    crlb = lsq_crlb_m(client, keys, room_c)
    # lsq is efficient (RMS ≈ CRLB in the algorithm tests): one draw lies within 4 × the bound with
    # ~99.9 % probability; the baselines are allowed 15 × (immune: its 8-bit grid alone is 1.2 cm)
    assert error < (4 if solver == "lsq" else 15) * crlb, (solver, error, crlb)
    if solver == "lsq":
        assert all(l["used"] and l["snr_db"] > 30 for l in fix["leds"])


def test_known_height_and_beacons(client: TestClient, keys: Keys, room_c: dict) -> None:
    truth = np.array([2.2, 0.8, 1.5])
    measurements = _measure(room_c, tuple(truth), 5)
    by_beacon = [
        {"beacon": led["beacon"], "power": m["power"], "sigma": m["sigma"]}
        for led, m in zip(room_c["leds"], measurements, strict=True)
    ]
    fix = _fix(client, keys, room_c["venue"]["id"], {"measurements": by_beacon, "known_height_m": 1.5}).json()
    assert fix["position"]["z_m"] == pytest.approx(1.5)
    assert np.hypot(fix["position"]["x_m"] - 2.2, fix["position"]["y_m"] - 0.8) < 0.03


def test_raw_cdma_stream_is_despread(client: TestClient, keys: Keys, room_c: dict) -> None:
    truth = np.array([1.2, 1.7, 0.5])
    stream = simulate_cdma_stream(truth, paper_c_leds(), paper_c_receiver(), np.random.default_rng(8), ambient_w=2e-6,
                                  sigma_sample_w=2e-9, n_periods=20)  # fmt: skip
    body = {"samples": {"sample_rate_hz": stream.sample_rate_hz, "chip_rate_hz": stream.chip_rate_hz,
                        "values": stream.samples.tolist(), "code_scheme": "walsh", "code_length": 8}}  # fmt: skip
    response = _fix(client, keys, room_c["venue"]["id"], body)
    assert response.status_code == 200, response.text
    fix = response.json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    error = np.linalg.norm(np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")]) - truth)
    assert error < 0.05, fix


def test_too_few_leds_is_a_reported_no_fix(client: TestClient, keys: Keys, room_c: dict) -> None:
    two = _measure(room_c, (1.0, 1.0, 1.0), 9)[:2]
    response = _fix(client, keys, room_c["venue"]["id"], {"measurements": two})
    assert response.status_code == 200
    fix = response.json()
    assert fix["position"] is None and fix["no_fix_reason"]


def test_bad_pd_input_is_4xx(client: TestClient, keys: Keys, room_c: dict) -> None:
    venue_id = room_c["venue"]["id"]
    good = _measure(room_c, (1.0, 1.0, 1.0), 10)
    assert_problem(_fix(client, keys, venue_id, {"measurements": [{**good[0], "power": -1}] + good[1:]}), 422)
    assert_problem(
        _fix(client, keys, venue_id, {"measurements": [{**good[0], "led_id": 9999}] + good[1:]}), 404, "9999"
    )
    assert_problem(_fix(client, keys, venue_id, {"measurements": [good[0], good[0], good[1]]}), 422, "twice")
    assert_problem(_fix(client, keys, venue_id, {}), 422)
    assert_problem(_fix(client, keys, venue_id, {"measurements": good, "solver": "oracle"}), 422)
    nan = f'{{"measurements": [{{"led_id": {good[0]["led_id"]}, "power": NaN}}]}}'
    response = client.post(
        f"/v1/venues/{venue_id}/fixes/pd",
        content=nan,
        headers={**keys.device, "content-type": "application/json"},
    )
    assert_problem(response, 422)
    assert_problem(_fix(client, keys, venue_id, {"measurements": good, "known_height_m": 9}), 422, "height")


def test_calibration_recovers_gain_and_order_and_stores_them(
    client: TestClient, keys: Keys, room_c: dict
) -> None:
    positions = np.array([[x, y, z] for x in (0.5, 1.5, 2.5) for y in (0.5, 1.5, 2.5) for z in (0.5, 1.5)])
    survey = _survey(room_c, positions, np.random.default_rng(21))
    venue_id = room_c["venue"]["id"]
    before = snapshot(client, keys, venue_id)
    dry = client.post(
        f"/v1/venues/{venue_id}/leds/calibrate", json={"survey": survey, "apply": False}, headers=keys.admin
    )
    assert dry.status_code == 200, dry.text
    assert dry.json()["stored"] is False and snapshot(client, keys, venue_id) == before
    result = client.post(
        f"/v1/venues/{venue_id}/leds/calibrate", json={"survey": survey}, headers=keys.admin
    ).json()
    assert result["success"] and result["stored"]
    # truth: m = 1 (θ½ = 60°); K = (m + 1) A Pt / (2π) = 2 · 1e-4 · 5 / (2π) W·m²
    k_true = 2 * 1e-4 * 5 / (2 * np.pi)
    for led in result["leds"]:
        assert led["order_m"] == pytest.approx(1.0, abs=0.05) and led["gain_k"] == pytest.approx(
            k_true, rel=0.02
        )
    stored = client.get(f"/v1/venues/{venue_id}/leds", headers=keys.viewer).json()
    assert (
        all(l["calibrated_gain"] is not None for l in stored["leds"])
        and stored["map_version"] > before[2]["map_version"]
    )
    # a fix with the calibrated map still lands on the truth
    fix = _fix(client, keys, venue_id, {"measurements": _measure(room_c, (1.0, 2.0, 0.75), 3)}).json()
    assert (
        np.linalg.norm(np.array([fix["position"][k] for k in ("x_m", "y_m", "z_m")]) - [1.0, 2.0, 0.75])
        < 0.03
    )
    assert_problem(
        client.post(f"/v1/venues/{venue_id}/leds/calibrate", json={"survey": survey[:2]}, headers=keys.admin),
        422,
    )


def test_two_leds_and_a_known_height_are_enough(client: TestClient, keys: Keys, room_c: dict) -> None:
    two = _measure(room_c, (1.0, 2.0, 0.75), 3)[:2]  # LEDs (0,0) and (3,0): the mirror lies outside the room
    fix = _fix(client, keys, room_c["venue"]["id"], {"measurements": two, "known_height_m": 0.75}).json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    # 40 dB: the (x, y) CRLB here is a few cm; 10 cm is a loose bound against a wrong (mirror) fix 4 m away
    assert np.hypot(fix["position"]["x_m"] - 1.0, fix["position"]["y_m"] - 2.0) < 0.10


def test_calibration_states_each_leds_model_error(client: TestClient, keys: Keys, room_c: dict) -> None:
    # a survey of the exact model at 1 % noise: the relative misfit is the noise (≈ 1 %), so every LED gets
    # the floor of 5 % (what a level survey cannot see: tilt, drift), stored with the fit and used by fixes
    positions = np.array([[x, y, 0.5] for x in (0.5, 1.5, 2.5) for y in (0.5, 1.0, 1.5, 2.0, 2.5)])
    survey = _survey(room_c, positions, np.random.default_rng(22))
    venue_id = room_c["venue"]["id"]
    result = client.post(f"/v1/venues/{venue_id}/leds/calibrate", json={"survey": survey}, headers=keys.admin)
    assert result.status_code == 200, result.text
    assert all(led["model_error_rel"] == pytest.approx(0.05) for led in result.json()["leds"])
    stored = client.get(f"/v1/venues/{venue_id}/leds", headers=keys.viewer).json()["leds"]
    assert all(led["model_error_rel"] == pytest.approx(0.05) for led in stored)


@pytest.mark.parametrize(
    ("solver", "extra", "named"),
    [
        ("lsq", {"seed": 3}, "seed"),
        ("immune", {"imu": {"pitch_deg": 2.0, "roll_deg": 0.0}}, "imu"),
        ("trilateration", {"loss": "huber"}, "loss"),
        ("immune", {"consensus": False}, "consensus"),
    ],
)
def test_a_parameter_the_solver_cannot_honour_is_refused(
    client: TestClient, keys: Keys, room_c: dict, solver: str, extra: dict, named: str
) -> None:
    body = {"measurements": _measure(room_c, (1.0, 2.0, 0.75), 3), "solver": solver, **extra}
    problem = assert_problem(_fix(client, keys, room_c["venue"]["id"], body), 422)
    assert named in problem["detail"] and solver in problem["detail"]


def test_a_blocked_led_is_set_aside_and_named(client: TestClient, keys: Keys, room_c: dict) -> None:
    # one corner LED reads 10 % of its power (someone stands under it) with the height known: the consensus
    # sets it aside as blocked and the three others fix the position within its 95 % radius
    truth = (1.0, 2.0, 0.75)
    measurements = _measure(room_c, truth, 6)
    measurements[2]["power"] *= 0.1
    fix = _fix(
        client, keys, room_c["venue"]["id"], {"measurements": measurements, "known_height_m": 0.75}
    ).json()
    assert fix["position"] is not None, fix["no_fix_reason"]
    blocked = [led for led in fix["leds"] if not led["used"]]
    assert [led["led_id"] for led in blocked] == [room_c["leds"][2]["id"]]
    assert "blocked" in blocked[0]["rejected_reason"]
    error = np.hypot(fix["position"]["x_m"] - truth[0], fix["position"]["y_m"] - truth[1])
    assert error <= fix["uncertainty"]["accuracy_m"]
