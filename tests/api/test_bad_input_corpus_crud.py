"""A corpus of hostile but well-formed requests against the CRUD side: every one is a 4xx problem+json
and leaves the stored data exactly as it was.

One world (two venues with LEDs and a path graph, a controller wired to an LED, two camera profiles and
a stereo rig) is built per backend and module; each case sends one request and then reads every row of
every table back and compares it with what was stored before (timestamps and map versions included). A
case that changes something fails, and the next case starts from what it left. After the corpus, the
API itself must read back what it read when the world was built (venues, both LED maps with their
ETags, the path graph, controllers, camera profiles and stereo rigs).

Cases cover: control characters in every text field and CSV cell, Unicode oddities, huge and negative
numbers, booleans and strings for numbers, LEDs outside their venue, wrong shapes and types, empty and
unparsable bodies, garbage CSV, ids at the edges, conflicts and failed preconditions.
"""

from __future__ import annotations

import json
from collections.abc import ItemsView, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.config import Settings
from app.main import create_app
from app.persistence import migrate
from app.persistence.base import Base
from app.persistence.session import make_engine, make_session_factory, session_scope
from app.services import api_keys
from tests.helpers.api import PIXEL_FRONT, PROBLEM_JSON, led, snapshot
from tests.helpers.backends import BACKENDS, postgres_schema
from tests.helpers.database import Database, Keys

# --- the world the cases run against --------------------------------------------------------------------

VENUE = {"name": "lab", "size_x_m": 3.2, "size_y_m": 3.0, "size_z_m": 2.65}
OTHER_VENUE = {"name": "hall", "size_x_m": 10.0, "size_y_m": 8.0, "size_z_m": 4.0}
CONTROLLER = {"name": "box 1", "address": "socket://127.0.0.1:4001", "settings": {"baudrate": 115200}}
GOOD_CSV = "label,x_m,y_m,z_m,diameter_m,beacon_value\nA,1,1,2,0.1,40\n"
#: more LEDs than a venue may hold (the default VLP_MAX_LEDS_PER_VENUE is 10 000)
TOO_MANY_LEDS = 10_001


@dataclass
class World:
    """The stored records (ids by name), a client with keys, and the database behind them."""

    client: TestClient
    keys: Keys
    ids: dict[str, int]
    engine: Engine
    baseline: Any = None
    api_baseline: Any = None

    def read_everything(self) -> dict[str, list[tuple[Any, ...]]]:
        """Every row of every table, in primary-key order: the ground truth a refused request must keep."""
        with self.engine.connect() as connection:
            return {
                table.name: [
                    tuple(row) for row in connection.execute(select(table).order_by(*table.primary_key))
                ]
                for table in Base.metadata.sorted_tables
            }

    def read_through_the_api(self) -> dict[str, Any]:
        """What the API reads back: both venues with their LED maps and ETags, paths and every list."""
        client, viewer = self.client, self.keys.viewer
        state: dict[str, Any] = {
            name: snapshot(client, self.keys, self.ids[name]) for name in ("venue", "other_venue")
        }
        paths = client.get(f"/v1/venues/{self.ids['venue']}/paths", headers=viewer)
        state["paths"] = (paths.status_code, paths.headers.get("etag"), paths.json())
        for collection in ("venues", "camera-profiles", "stereo-rigs"):
            state[collection] = client.get(f"/v1/{collection}?limit=500", headers=viewer).json()
        state["controllers"] = client.get("/v1/controllers?limit=500", headers=self.keys.admin).json()
        return state


@pytest.fixture(scope="module", params=BACKENDS)
def corpus_database(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Database]:
    """A database of this module's own (a SQLite file, or a PostgreSQL schema), migrated to head."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('corpus') / 'corpus.sqlite3'}"
        engine = make_engine(url)
        migrate.upgrade(engine)
        yield Database("sqlite", url, engine)
        engine.dispose()
        return
    with postgres_schema("vlp_corpus") as url:
        engine = make_engine(url)
        try:
            migrate.upgrade(engine)
            yield Database("postgresql", url, engine)
        finally:
            engine.dispose()


@pytest.fixture(scope="module")
def world(corpus_database: Database) -> Iterator[World]:
    keys = {}
    with session_scope(make_session_factory(corpus_database.engine)) as session:
        for role in api_keys.ROLES:
            _, key = api_keys.create_key(session, name=f"corpus {role}", role=role)
            keys[role] = {"X-API-Key": key}
    settings = Settings(
        database_url=corpus_database.url, log_json=False, bootstrap_admin_key=None, auth_enabled=True
    )
    with TestClient(create_app(settings)) as client:
        admin = keys["admin"]

        def made(response: Any) -> dict[str, Any]:
            assert response.status_code in (200, 201), response.text
            return response.json()

        ids = {
            "venue": made(client.post("/v1/venues", json=VENUE, headers=admin))["id"],
            "other_venue": made(client.post("/v1/venues", json=OTHER_VENUE, headers=admin))["id"],
            "controller": made(client.post("/v1/controllers", json=CONTROLLER, headers=admin))["id"],
            "camera": made(client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=admin))["id"],
            "camera2": made(
                client.post("/v1/camera-profiles", json={**PIXEL_FRONT, "name": "Pixel rear"}, headers=admin)
            )["id"],
        }
        leds = [
            led(0.465, 0.578, 1, label="LED 1", cdma_code_index=0),
            led(1.484, 1.578, 5, label="LED 5", controller_id=ids["controller"], channel=2),
        ]
        put = made(
            client.put(
                f"/v1/venues/{ids['venue']}/leds", json={"leds": leds}, headers={**admin, "If-Match": "*"}
            )
        )
        ids["led"], ids["led2"] = (item["id"] for item in put["leds"])
        made(client.post(f"/v1/venues/{ids['other_venue']}/leds", json=led(5, 4, 9), headers=admin))
        rig = {"name": "rig", "left_camera_id": ids["camera"], "right_camera_id": ids["camera2"],
               "t_right_left_m": [0.12, 0, 0]}  # fmt: skip
        ids["rig"] = made(client.post("/v1/stereo-rigs", json=rig, headers=admin))["id"]
        graph = {"nodes": [{"key": "a", "x_m": 0.5, "y_m": 0.5}, {"key": "b", "x_m": 2.5, "y_m": 2.5}],
                 "edges": [{"from_key": "a", "to_key": "b"}]}  # fmt: skip
        made(client.put(f"/v1/venues/{ids['venue']}/paths", json=graph, headers=admin))
        built = World(client, Keys(**keys), ids, corpus_database.engine)
        built.baseline = built.read_everything()
        built.api_baseline = built.read_through_the_api()
        yield built


# --- the cases --------------------------------------------------------------------------------------------


@dataclass
class Case:
    """One hostile request; ``{venue}``, ``{led}`` … in the path are the world's ids."""

    name: str
    method: str
    path: str
    json: Any = None
    content: bytes | str | None = None
    content_type: str | None = None
    headers: dict[str, str] = field(default_factory=dict)
    #: the status it must answer; None: any 4xx
    status: int | None = 422


def _rows(table: dict[str, Any]) -> ItemsView[str, Any]:
    """The (label, value) rows of a table of cases."""
    return table.items()


def _cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    put_map = {"If-Match": "*"}

    def csv_case(name: str, body: str | bytes, status: int | None = 422, headers: dict | None = None) -> None:
        add(Case(f"csv: {name}", "PUT", "/v1/venues/{venue}/leds", content=body, content_type="text/csv",
                 headers=put_map if headers is None else headers, status=status))  # fmt: skip

    # control characters, line breaks and bidi controls in every text field -------------------------------
    bad_characters = {
        "NUL": "\x00", "SOH": "\x01", "BS": "\x08", "VT": "\x0b", "ESC": "\x1b", "US": "\x1f", "DEL": "\x7f",
        "NEL (C1)": "\x85", "CSI (C1)": "\x9b", "LF": "\n", "CR": "\r", "TAB": "\t", "LINE SEPARATOR": "\u2028",
        "RLO (bidi override)": "\u202e", "FSI (bidi isolate)": "\u2068",
    }  # fmt: skip
    for label, ch in bad_characters.items():
        add(Case(f"venue name with {label}", "POST", "/v1/venues", json={**VENUE, "name": f"new{ch}venue"}))
    for ch in ("\x00", "\x1f", "\x7f"):  # at either end: not stripped away as whitespace
        add(
            Case(
                f"venue name starting with U+{ord(ch):04X}",
                "POST",
                "/v1/venues",
                json={**VENUE, "name": ch + "v"},
            )
        )
        add(
            Case(
                f"venue name ending with U+{ord(ch):04X}",
                "POST",
                "/v1/venues",
                json={**VENUE, "name": "v" + ch},
            )
        )
    for label, ch in _rows({"NUL": "\x00", "VT": "\x0b", "FF": "\x0c", "ESC (ANSI colour)": "\x1b[31m", "DEL": "\x7f",
                      "NEL (C1)": "\x85"}):  # fmt: skip
        add(Case(f"venue description with {label}", "POST", "/v1/venues",
                 json={**VENUE, "name": "described", "description": f"first{ch}second"}))  # fmt: skip
    add(Case("venue patch: name with NUL", "PATCH", "/v1/venues/{venue}", json={"name": "lab\x00"}))
    add(
        Case("venue patch: description with NUL", "PATCH", "/v1/venues/{venue}", json={"description": "\x00"})
    )
    add(Case("venue: default scheme with NUL", "POST", "/v1/venues",
             json={**VENUE, "name": "s", "default_beacon_scheme": "tone\x00"}))  # fmt: skip
    add(Case("led: label with NUL", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, label="L\x00")))
    add(Case("led: label with ESC", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, label="\x1b[2J")))
    add(Case("led: label with LF", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, label="two\nlines")))
    add(Case("led: beacon scheme with NUL", "POST", "/v1/venues/{venue}/leds",
             json={**led(2, 2, 60), "beacon": {"scheme": "manchester\x00", "value": 60}}))  # fmt: skip
    add(Case("led patch: label with NUL", "PATCH", "/v1/venues/{venue}/leds/{led}", json={"label": "\x00"}))
    add(Case("led patch: label with DEL", "PATCH", "/v1/venues/{venue}/leds/{led}", json={"label": "x\x7f"}))
    add(Case("map: one label with NUL among good LEDs", "PUT", "/v1/venues/{venue}/leds", headers=put_map,
             json={"leds": [led(1, 1, 70), led(2, 2, 71, label="bad\x00")]}))  # fmt: skip
    add(Case("controller: name with NUL", "POST", "/v1/controllers", json={**CONTROLLER, "name": "c\x00"}))
    add(Case("controller: address with NUL", "POST", "/v1/controllers",
             json={**CONTROLLER, "name": "c2", "address": "loop://\x00"}))  # fmt: skip
    add(Case("controller: device path with LF", "POST", "/v1/controllers",
             json={**CONTROLLER, "name": "c2", "address": "/dev/ttyUSB0\n"}))  # fmt: skip
    add(Case("controller: settings key with NUL", "POST", "/v1/controllers",
             json={**CONTROLLER, "name": "c2", "settings": {"baud\x00rate": 9600}}))  # fmt: skip
    add(Case("controller: settings value with NUL", "POST", "/v1/controllers",
             json={**CONTROLLER, "name": "c2", "settings": {"parity": "N\x00"}}))  # fmt: skip
    add(Case("controller: nested settings string with US", "POST", "/v1/controllers",
             json={**CONTROLLER, "name": "c2", "settings": {"a": {"b": ["ok", "\x1f"]}}}))  # fmt: skip
    add(
        Case(
            "controller patch: name with DEL", "PATCH", "/v1/controllers/{controller}", json={"name": "\x7f"}
        )
    )
    add(Case("controller patch: address with NUL", "PATCH", "/v1/controllers/{controller}",
             json={"address": "socket://127.0.0.1:4001\x00"}))  # fmt: skip
    add(Case("camera: name with NUL", "POST", "/v1/camera-profiles", json={**PIXEL_FRONT, "name": "cam\x00"}))
    add(Case("camera: readout axis with NUL", "POST", "/v1/camera-profiles",
             json={**PIXEL_FRONT, "name": "cam", "readout_axis": "rows\x00"}))  # fmt: skip
    add(Case("camera patch: name with ESC", "PATCH", "/v1/camera-profiles/{camera}", json={"name": "\x1bc"}))
    add(Case("rig: name with NUL", "POST", "/v1/stereo-rigs",
             json={"name": "r\x00", "left_camera_id": 1, "right_camera_id": 2, "t_right_left_m": [0.1, 0, 0]}))  # fmt: skip
    add(Case("rig patch: name with NUL", "PATCH", "/v1/stereo-rigs/{rig}", json={"name": "\x00"}))
    add(Case("paths: node key with NUL", "PUT", "/v1/venues/{venue}/paths",
             json={"nodes": [{"key": "a\x00", "x_m": 1, "y_m": 1}, {"key": "b", "x_m": 2, "y_m": 2}],
                   "edges": [{"from_key": "a\x00", "to_key": "b"}]}))  # fmt: skip
    add(Case("paths: node key with LINE SEPARATOR", "PUT", "/v1/venues/{venue}/paths",
             json={"nodes": [{"key": "a\u2028", "x_m": 1, "y_m": 1}], "edges": []}))  # fmt: skip
    add(Case("paths: edge key with NUL", "PUT", "/v1/venues/{venue}/paths",
             json={"nodes": [{"key": "a", "x_m": 1, "y_m": 1}, {"key": "b", "x_m": 2, "y_m": 2}],
                   "edges": [{"from_key": "a", "to_key": "b\x00"}]}))  # fmt: skip
    add(Case("route: target node with NUL", "POST", "/v1/venues/{venue}/routes",
             json={"from": {"x_m": 1, "y_m": 1}, "to": {"node": "a\x00"}}))  # fmt: skip

    # Unicode oddities ----------------------------------------------------------------------------------------
    add(Case("venue name: only spaces", "POST", "/v1/venues", json={**VENUE, "name": "   "}))
    add(Case("venue name: only a zero-width space", "POST", "/v1/venues", json={**VENUE, "name": "\u200b"}))
    add(
        Case(
            "venue name: only a BOM and a word joiner",
            "POST",
            "/v1/venues",
            json={**VENUE, "name": "\ufeff\u2060"},
        )
    )
    add(Case("venue name: empty", "POST", "/v1/venues", json={**VENUE, "name": ""}))
    add(Case("venue name: lone surrogate", "POST", "/v1/venues", content=json.dumps({**VENUE, "name": "a\ud800"}),
             content_type="application/json"))  # fmt: skip
    add(Case("venue name: 201 characters", "POST", "/v1/venues", json={**VENUE, "name": "é" * 201}))
    add(Case("venue name: 201 astral characters", "POST", "/v1/venues", json={**VENUE, "name": "😀" * 201}))
    add(Case("venue description: 5001 characters", "POST", "/v1/venues",
             json={**VENUE, "name": "long", "description": "x" * 5001}))  # fmt: skip
    add(Case("venue: body is not UTF-8", "POST", "/v1/venues", content=b'{"name": "\xff\xfe", "size_x_m": 1}',
             content_type="application/json", status=None))  # fmt: skip
    add(
        Case(
            "led: label of 101 characters",
            "POST",
            "/v1/venues/{venue}/leds",
            json=led(2, 2, 60, label="l" * 101),
        )
    )

    # numbers: huge, negative, zero, non-finite, wrong type ------------------------------------------------
    for label, value in _rows({"zero": 0, "negative": -1, "negative zero": -0.0, "1e308": 1e308, "10**400": 10**400,
                         "'1e400' (inf)": "1e400", "'NaN'": "NaN", "'-Infinity'": "-Infinity", "true": True,
                         "'3 m'": "3 m", "null": None, "[3]": [3], "{}": {}}):  # fmt: skip
        add(
            Case(
                f"venue size_x_m {label}",
                "POST",
                "/v1/venues",
                json={**VENUE, "name": "n", "size_x_m": value},
            )
        )
    add(Case("venue: JSON number 1e999 (inf)", "POST", "/v1/venues",
             content='{"name": "n", "size_x_m": 1e999, "size_y_m": 1, "size_z_m": 1}', content_type="application/json"))  # fmt: skip
    add(Case("venue: a 5000-digit number", "POST", "/v1/venues", status=None, content_type="application/json",
             content='{"name": "n", "size_x_m": 1' + "0" * 5000 + ', "size_y_m": 1, "size_z_m": 1}'))  # fmt: skip
    add(
        Case(
            "venue: azimuth 360", "POST", "/v1/venues", json={**VENUE, "name": "n", "y_axis_azimuth_deg": 360}
        )
    )
    add(
        Case(
            "venue: azimuth -0.001",
            "POST",
            "/v1/venues",
            json={**VENUE, "name": "n", "y_axis_azimuth_deg": -0.001},
        )
    )
    add(
        Case(
            "venue: unknown beacon scheme",
            "POST",
            "/v1/venues",
            json={**VENUE, "name": "n", "default_beacon_scheme": "morse"},
        )
    )
    add(Case("venue: name is a number", "POST", "/v1/venues", json={**VENUE, "name": 123}))
    add(Case("venue patch: size true", "PATCH", "/v1/venues/{venue}", json={"size_z_m": True}))
    add(Case("venue patch: name null", "PATCH", "/v1/venues/{venue}", json={"name": None}))
    add(
        Case(
            "venue patch: shrink so LEDs fall outside",
            "PATCH",
            "/v1/venues/{venue}",
            json={"size_x_m": 1.0},
            status=409,  # a conflict with the stored LEDs, not a malformed request
        )
    )
    add(
        Case(
            "venue patch: lower the ceiling under the LEDs",
            "PATCH",
            "/v1/venues/{venue}",
            json={"size_z_m": 2.0},
            status=409,
        )
    )

    # wrong shapes, empty and unparsable bodies --------------------------------------------------------------
    for label, body in _rows(
        {
            "a list": [VENUE],
            "a string": "lab",
            "null": None,
            "a number": 42,
            "empty object": {},
        }
    ):
        add(
            Case(
                f"venue: body is {label}",
                "POST",
                "/v1/venues",
                content=json.dumps(body),
                content_type="application/json",
            )
        )
    add(Case("venue: empty body", "POST", "/v1/venues", content=b"", content_type="application/json"))
    add(
        Case(
            "venue: truncated JSON",
            "POST",
            "/v1/venues",
            content=b'{"name": "x"',
            content_type="application/json",
            status=None,
        )
    )
    add(Case("venue: JSON nested 100 000 deep", "POST", "/v1/venues", content="[" * 100_000 + "]" * 100_000,
             content_type="application/json", status=None))  # fmt: skip
    add(Case("venue: form body", "POST", "/v1/venues", content=b"name=x&size_x_m=1",
             content_type="application/x-www-form-urlencoded"))  # fmt: skip
    add(Case("venue: unknown field", "POST", "/v1/venues", json={**VENUE, "name": "n", "owner": "me"}))
    add(Case("venue: duplicate name", "POST", "/v1/venues", json={**VENUE}, status=409))
    add(Case("venue patch: duplicate name", "PATCH", "/v1/venues/{venue}", json={"name": "hall"}, status=409))
    add(Case("venue patch: body is a list", "PATCH", "/v1/venues/{venue}", json=[{"name": "x"}]))

    # ids and query parameters at the edges ---------------------------------------------------------------------
    # a number that no id can be: 422; a path segment that is not digits: no such route (any 4xx)
    for label, raw in _rows({"0": "0", "2**53": str(2**53), "2**63-1": str(2**63 - 1), "2**63": str(2**63), "10**30": str(10**30), "of 5000 digits": "9" * 5000,
                       "-1": "-1", "1.5": "1.5", "1e3": "1e3", "abc": "abc", "NUL": "%00", "true": "true",
                       "' 1'": "%201"}):  # fmt: skip
        status = 422 if raw.isdigit() else None
        add(Case(f"venue id {label}", "PATCH", f"/v1/venues/{raw}", json={"description": "x"}, status=status))
        add(Case(f"LED id {label}", "DELETE", f"/v1/venues/{{venue}}/leds/{raw}", status=status))
    for label, big_id in _rows({"2**31": 2**31, "2**40": 2**40, "2**53-1": 2**53 - 1}):
        add(Case(f"venue id {label} (unknown)", "DELETE", f"/v1/venues/{big_id}", status=404))
        add(
            Case(
                f"controller id {label} (unknown)",
                "PATCH",
                f"/v1/controllers/{big_id}",
                json={"name": "x"},
                status=404,
            )
        )
        add(
            Case(
                f"LED id {label} (unknown)",
                "PATCH",
                f"/v1/venues/{{venue}}/leds/{big_id}",
                json={"label": "x"},
                status=404,
            )
        )
    for query in ("limit=0", "limit=501", "limit=abc", "offset=-1", f"offset={2**62 + 1}", f"offset={2**64}"):
        add(Case(f"venue list ?{query}", "GET", f"/v1/venues?{query}"))
    add(Case("LED map ?format=xml", "GET", "/v1/venues/{venue}/leds?format=xml"))

    # LEDs as JSON ------------------------------------------------------------------------------------------------
    for label, (x, y, z) in _rows({"x < 0": (-0.001, 1, 2), "x > size": (3.2001, 1, 2), "y > size": (1, 3.1, 2),
                             "above the ceiling": (1, 1, 2.66), "below the floor": (1, 1, -1),
                             "x = 1e308": (1e308, 1, 2)}):  # fmt: skip
        add(Case(f"led outside the venue: {label}", "POST", "/v1/venues/{venue}/leds",
                 json={**led(x, y, 60), "z_m": z}))  # fmt: skip
    for label, facing in _rows({"zero": [0, 0, 0], "two components": [0, -1], "four components": [0, 0, -1, 0],
                          "a word": "down", "booleans": [True, False, False], "a null": [None, 0, -1],
                          "a string": ["x", 0, 0], "nested": [[0], [0], [-1]], "'inf'": ["inf", 0, -1]}):  # fmt: skip
        add(Case(f"led facing {label}", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, facing=facing)))
    for label, value in _rows({"0": 0, "-0.2": -0.2, "5.01": 5.01, "true": True}):
        add(
            Case(
                f"led diameter {label}",
                "POST",
                "/v1/venues/{venue}/leds",
                json=led(2, 2, 60, diameter_m=value),
            )
        )
    for label, value in _rows({"256": 256, "-1": -1, "5.5": 5.5, "2**63": 2**63, "10**30": 10**30, "true": True,
                         "'five'": "five", "null": None}):  # fmt: skip
        add(Case(f"led beacon value {label}", "POST", "/v1/venues/{venue}/leds",
                 json={**led(2, 2, 60), "beacon": {"scheme": "manchester", "value": value}}))  # fmt: skip
    for label, beacon in _rows({"unknown scheme": {"scheme": "morse", "value": 1}, "empty": {},
                          "a string": "manchester:5", "extra field": {"scheme": "tone", "value": 1000, "duty": 0.5},
                          "tone of 1 Hz": {"scheme": "tone", "value": 1}}):  # fmt: skip
        add(
            Case(
                f"led beacon {label}",
                "POST",
                "/v1/venues/{venue}/leds",
                json={**led(2, 2, 60), "beacon": beacon},
            )
        )
    add(
        Case(
            "led: no beacon",
            "POST",
            "/v1/venues/{venue}/leds",
            json={k: v for k, v in led(2, 2, 60).items() if k != "beacon"},
        )
    )
    add(Case("led: duplicate beacon", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 1), status=409))
    add(
        Case(
            "led: duplicate CDMA code",
            "POST",
            "/v1/venues/{venue}/leds",
            json=led(2, 2, 60, cdma_code_index=0),
            status=409,
        )
    )
    add(
        Case(
            "led: CDMA code 4096", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, cdma_code_index=4096)
        )
    )
    add(Case("led: CDMA code -1", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, cdma_code_index=-1)))
    add(
        Case(
            "led: channel without controller",
            "POST",
            "/v1/venues/{venue}/leds",
            json=led(2, 2, 60, channel=1),
        )
    )
    add(Case("led: channel 65536", "POST", "/v1/venues/{venue}/leds",
             json=led(2, 2, 60, controller_id=1, channel=65536)))  # fmt: skip
    add(Case("led: unknown controller", "POST", "/v1/venues/{venue}/leds", status=None,
             json=led(2, 2, 60, controller_id=999_999, channel=1)))  # fmt: skip
    add(Case("led: controller channel taken", "POST", "/v1/venues/{venue}/leds", status=409,
             json=led(2, 2, 60, controller_id="{controller}", channel=2)))  # fmt: skip
    for label, extra in _rows({"tx power 0": {"tx_power_w": 0}, "tx power -1": {"tx_power_w": -1},
                         "tx power 10001 W": {"tx_power_w": 10_001},
                         "order and angle": {"lambertian_order": 1, "half_power_angle_deg": 60},
                         "half-power angle 90": {"half_power_angle_deg": 90},
                         "calibrated gain 0": {"calibrated_gain": 0}, "unknown field": {"colour": "red"}}):  # fmt: skip
        add(Case(f"led: {label}", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60, **extra)))
    add(Case("led: body is a list", "POST", "/v1/venues/{venue}/leds", json=[led(2, 2, 60)]))
    add(Case("led: unknown venue", "POST", "/v1/venues/999999/leds", json=led(2, 2, 60), status=404))
    add(Case("led: stale If-Match", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60),
             headers={"If-Match": '"999"'}, status=412))  # fmt: skip
    add(Case("led: If-None-Match *", "POST", "/v1/venues/{venue}/leds", json=led(2, 2, 60),
             headers={"If-None-Match": "*"}, status=412))  # fmt: skip
    add(Case("led patch: move outside", "PATCH", "/v1/venues/{venue}/leds/{led}", json={"x_m": 99}))
    add(Case("led patch: zero facing", "PATCH", "/v1/venues/{venue}/leds/{led}", json={"facing": [0, 0, 0]}))
    add(Case("led patch: x null", "PATCH", "/v1/venues/{venue}/leds/{led}", json={"x_m": None}))
    add(Case("led patch: beacon of the other LED", "PATCH", "/v1/venues/{venue}/leds/{led}",
             json={"beacon": {"scheme": "manchester", "value": 5}}, status=409))  # fmt: skip
    add(
        Case(
            "led patch: channel without controller",
            "PATCH",
            "/v1/venues/{venue}/leds/{led}",
            json={"channel": 3},
        )
    )
    add(Case("led patch: stale If-Match", "PATCH", "/v1/venues/{venue}/leds/{led}", json={"label": "x"},
             headers={"If-Match": '"999"'}, status=412))  # fmt: skip
    add(Case("led patch: LED of another venue", "PATCH", "/v1/venues/{other_venue}/leds/{led}",
             json={"label": "x"}, status=404))  # fmt: skip
    add(Case("led delete: stale If-Match", "DELETE", "/v1/venues/{venue}/leds/{led}",
             headers={"If-Match": '"999"'}, status=412))  # fmt: skip

    # whole LED maps as JSON --------------------------------------------------------------------------------------
    add(
        Case("map: no If-Match", "PUT", "/v1/venues/{venue}/leds", json={"leds": [led(1, 1, 70)]}, status=428)
    )
    add(Case("map: stale If-Match", "PUT", "/v1/venues/{venue}/leds", json={"leds": [led(1, 1, 70)]},
             headers={"If-Match": '"999"'}, status=412))  # fmt: skip
    add(Case("map: weak If-Match", "PUT", "/v1/venues/{venue}/leds", json={"leds": [led(1, 1, 70)]},
             headers={"If-Match": 'W/"1"'}, status=412))  # fmt: skip
    add(Case("map: one LED outside among good ones", "PUT", "/v1/venues/{venue}/leds", headers=put_map,
             json={"leds": [led(1, 1, 70), led(9, 9, 71)]}))  # fmt: skip
    add(Case("map: duplicate beacons", "PUT", "/v1/venues/{venue}/leds", headers=put_map, status=None,
             json={"leds": [led(1, 1, 70), led(2, 2, 70)]}))  # fmt: skip
    add(Case("map: duplicate CDMA codes", "PUT", "/v1/venues/{venue}/leds", headers=put_map, status=None,
             json={"leds": [led(1, 1, 70, cdma_code_index=3), led(2, 2, 71, cdma_code_index=3)]}))  # fmt: skip
    for label, body in _rows({"leds a string": {"leds": "x"}, "leds null": {"leds": None}, "no leds": {},
                        "leds of numbers": {"leds": [1, 2]}, "a bare list with a bad LED": [led(1, 1, 70), {"x_m": 1}]}):  # fmt: skip
        add(Case(f"map: {label}", "PUT", "/v1/venues/{venue}/leds", json=body, headers=put_map))
    add(Case("map: more LEDs than a venue may hold", "PUT", "/v1/venues/{venue}/leds", headers=put_map,
             json={"leds": [led(1, 1, i % 256) for i in range(TOO_MANY_LEDS)]}))  # fmt: skip
    add(Case("map: XML", "PUT", "/v1/venues/{venue}/leds", content=b"<leds/>", content_type="application/xml",
             headers=put_map, status=415))  # fmt: skip
    add(Case("map: not JSON", "PUT", "/v1/venues/{venue}/leds", content=b"{leds", content_type="application/json",
             headers=put_map))  # fmt: skip

    # whole LED maps as CSV ----------------------------------------------------------------------------------------
    header = "label,x_m,y_m,z_m,diameter_m,beacon_value"
    csv_case("no If-Match", GOOD_CSV, status=428, headers={})
    csv_case("empty", "")
    csv_case("only blank lines", "\n\r\n  \n")
    csv_case("NUL in a label", f"{header}\nA\x00,1,1,2,0.1,40\n")
    csv_case("ESC in a label", f"{header}\n\x1b[31mA,1,1,2,0.1,40\n")
    csv_case("NUL in a column name", "label,x_m\x00,y_m,z_m,diameter_m,beacon_value\nA,1,1,2,0.1,40\n")
    csv_case(
        "NUL in a beacon scheme",
        "label,x_m,y_m,z_m,diameter_m,beacon_scheme,beacon_value\nA,1,1,2,0.1,tone\x00,1000\n",
    )
    csv_case("US after a number", f"{header}\nA,1\x1f,1,2,0.1,40\n")
    csv_case("NEL after a beacon value", f"{header}\nA,1,1,2,0.1,40\x85\n")
    csv_case("a quoted label spanning lines", f'{header}\n"A\nB",1,1,2,0.1,40\n')
    csv_case(
        "bare CR inside the header line", "label,x_m,y_m\r,z_m,diameter_m,beacon_value\nA,1,1,2,0.1,40\n"
    )
    csv_case("CR line ends, an LED outside", f"{header}\rA,1,1,2,0.1,40\rB,9,1,2,0.1,41\r")
    csv_case("CR LF line ends, a bad number", f"{header}\r\nA,1,1,2,0.1,40\r\nB,one,1,2,0.1,41\r\n")
    csv_case("unknown column", f"{header},colour\nA,1,1,2,0.1,40,red\n")
    csv_case("repeated column", f"{header},x_m\nA,1,1,2,0.1,40,1\n")
    csv_case("missing column", "label,x_m,y_m,diameter_m,beacon_value\nA,1,1,0.1,40\n")  # no z_m
    csv_case("more cells than columns", f"{header}\nA,1,1,2,0.1,40,extra\n")
    for label, cell in _rows(
        {
            "abc": "abc",
            "1_000": "1_000",
            "nan": "nan",
            "inf": "inf",
            "1e400": "1e400",
            "0x10": "0x10",
        }
    ):
        csv_case(f"x_m {label}", f"{header}\nA,{cell},1,2,0.1,40\n")
    for label, cell in _rows(
        {
            "5.5": "5.5",
            "256": "256",
            "2**63": str(2**63),
            "-1": "-1",
            "10**5000": "1" + "0" * 5000,
        }
    ):
        csv_case(f"beacon_value {label}", f"{header}\nA,1,1,2,0.1,{cell}\n")
    csv_case("controller_id past 64 bits", f"{header},controller_id,channel\nA,1,1,2,0.1,40,{2**63},1\n")
    csv_case("not UTF-8 (Latin-1)", f"{header}\nLampe \xe9,1,1,2,0.1,40\n".encode("latin-1"))
    csv_case("UTF-16", f"{header}\nA,1,1,2,0.1,40\n".encode("utf-16"))
    csv_case("a PNG", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01")
    csv_case("a cell past the csv field limit", f'{header}\n"{"a" * 200_000}",1,1,2,0.1,40\n')
    csv_case("an unterminated quote", f'{header}\n"A,1,1,2,0.1,40\nB,1,1,2,0.1,41\n')
    csv_case("semicolons, a bad diameter", "label;x_m;y_m;z_m;diameter_m;beacon_value\nA;1;1;2;-0.1;40\n")
    csv_case("duplicate beacons", f"{header}\nA,1,1,2,0.1,40\nB,2,2,2,0.1,40\n", status=None)
    csv_case("more LEDs than a venue may hold", header + "\n" + "A,1,1,2,0.1,1\n" * TOO_MANY_LEDS)

    # controllers ------------------------------------------------------------------------------------------------------
    for label, address in _rows({"empty": "", "http": "http://10.0.0.7/", "dot-dot": "/dev/../etc/passwd",
                           "port 0": "socket://h:0", "port 70000": "socket://h:70000", "COM without number": "COM",
                           "501 characters": "/dev/" + "t" * 496}):  # fmt: skip
        add(Case(f"controller address {label}", "POST", "/v1/controllers",
                 json={**CONTROLLER, "name": "c2", "address": address}))  # fmt: skip
    for label, settings in _rows({"a list": [1], "a string": "9600", "a number": 9600}):
        add(Case(f"controller settings {label}", "POST", "/v1/controllers",
                 json={**CONTROLLER, "name": "c2", "settings": settings}))  # fmt: skip
    add(Case("controller: duplicate name", "POST", "/v1/controllers", json=CONTROLLER, status=409))
    add(Case("controller: empty name", "POST", "/v1/controllers", json={**CONTROLLER, "name": ""}))
    add(
        Case(
            "controller: unknown field", "POST", "/v1/controllers", json={**CONTROLLER, "name": "c2", "x": 1}
        )
    )
    add(
        Case(
            "controller patch: bad address",
            "PATCH",
            "/v1/controllers/{controller}",
            json={"address": "ftp://x"},
        )
    )
    add(
        Case("controller delete: still wired to an LED", "DELETE", "/v1/controllers/{controller}", status=409)
    )

    # camera profiles ----------------------------------------------------------------------------------------------------
    for label, extra in _rows({"width 0": {"width_px": 0}, "width 7": {"width_px": 7}, "width 20001": {"width_px": 20_001},
                         "width 1.5": {"width_px": 1.5}, "width true": {"width_px": True}, "width 'wide'": {"width_px": "wide"},
                         "fx 0": {"fx_px": 0}, "fx -1": {"fx_px": -1}, "fx 1e7": {"fx_px": 1e7},
                         "principal point outside": {"cx_px": 3000}, "principal point negative": {"cy_px": -1},
                         "3 distortion coefficients": {"distortion": [0, 0, 0]},
                         "15 distortion coefficients": {"distortion": [0] * 15},
                         "row time 0": {"row_time_us": 0}, "row time 1001": {"row_time_us": 1001},
                         "exposure 0": {"exposure_us": 0}, "readout diagonal": {"readout_axis": "diagonal"},
                         "mirrored 'maybe'": {"mirrored": "maybe"},
                         "R a reflection": {"R_device_cam": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]},
                         "R scaled": {"R_device_cam": [[2, 0, 0], [0, 2, 0], [0, 0, 2]]},
                         "R of 1e308": {"R_device_cam": [[1e308] * 3] * 3},
                         "R huge opposite entries": {"R_device_cam": [[1e200, 1e200, 0], [1e200, -1e200, 0], [0, 0, 1]]},
                         "R 2x2": {"R_device_cam": [[1, 0], [0, 1]]},
                         "R two rows": {"R_device_cam": [[1, 0, 0], [0, 1, 0]]},
                         "R of strings": {"R_device_cam": [["a"] * 3] * 3},
                         "R of booleans": {"R_device_cam": [[True, False, False], [False, True, False], [False, False, True]]},
                         }):  # fmt: skip
        add(
            Case(
                f"camera: {label}",
                "POST",
                "/v1/camera-profiles",
                json={**PIXEL_FRONT, "name": "cam", **extra},
            )
        )
    add(Case("camera: duplicate name", "POST", "/v1/camera-profiles", json=PIXEL_FRONT, status=409))
    add(
        Case(
            "camera patch: principal point outside",
            "PATCH",
            "/v1/camera-profiles/{camera}",
            json={"cx_px": 2449},
        )
    )
    add(Case("camera patch: narrower than its principal point", "PATCH", "/v1/camera-profiles/{camera}",
             json={"width_px": 1000}))  # fmt: skip
    add(Case("camera patch: reflection", "PATCH", "/v1/camera-profiles/{camera}",
             json={"R_device_cam": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]}))  # fmt: skip
    add(Case("camera delete: used by a rig", "DELETE", "/v1/camera-profiles/{camera}", status=409))

    # stereo rigs ----------------------------------------------------------------------------------------------------------
    rig = {
        "name": "rig 2",
        "left_camera_id": "{camera}",
        "right_camera_id": "{camera2}",
        "t_right_left_m": [0.1, 0, 0],
    }
    for label, extra in _rows({"left camera 0": {"left_camera_id": 0}, "left camera -1": {"left_camera_id": -1},
                         "left camera 2**63": {"left_camera_id": 2**63}, "baseline zero": {"t_right_left_m": [0, 0, 0]},
                         "baseline 0.1 mm": {"t_right_left_m": [1e-4, 0, 0]}, "baseline of two": {"t_right_left_m": [1, 2]},
                         "R a reflection": {"R_right_left": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]},
                         "R_imu_rig not a rotation": {"R_imu_rig": [[1, 1, 0], [0, 1, 0], [0, 0, 1]]}}):  # fmt: skip
        add(Case(f"rig: {label}", "POST", "/v1/stereo-rigs", json={**rig, **extra}))
    add(
        Case(
            "rig: unknown camera",
            "POST",
            "/v1/stereo-rigs",
            json={**rig, "right_camera_id": 999_999},
            status=None,
        )
    )
    add(Case("rig: duplicate name", "POST", "/v1/stereo-rigs", json={**rig, "name": "rig"}, status=409))
    add(
        Case(
            "rig patch: unknown camera",
            "PATCH",
            "/v1/stereo-rigs/{rig}",
            json={"left_camera_id": 999_999},
            status=None,
        )
    )
    add(
        Case("rig patch: zero baseline", "PATCH", "/v1/stereo-rigs/{rig}", json={"t_right_left_m": [0, 0, 0]})
    )

    # path graphs and routes ------------------------------------------------------------------------------------------------
    two_nodes = [{"key": "a", "x_m": 1, "y_m": 1}, {"key": "b", "x_m": 2, "y_m": 2}]
    for label, graph in _rows(
        {
            "nodes a string": {"nodes": "a", "edges": []},
            "no nodes field": {"edges": []},
            "empty key": {"nodes": [{"key": "", "x_m": 1, "y_m": 1}], "edges": []},
            "key of a zero-width space": {"nodes": [{"key": "\u200b", "x_m": 1, "y_m": 1}], "edges": []},
            "duplicate keys": {"nodes": [two_nodes[0], {**two_nodes[1], "key": "a"}], "edges": []},
            "dangling edge": {"nodes": two_nodes, "edges": [{"from_key": "a", "to_key": "z"}]},
            "zero-length edge": {"nodes": two_nodes, "edges": [{"from_key": "a", "to_key": "a"}]},
            "node outside the venue": {
                "nodes": [two_nodes[0], {"key": "b", "x_m": -1, "y_m": 2}],
                "edges": [],
            },
            "node at x = 1e308": {"nodes": [{"key": "a", "x_m": 1e308, "y_m": 1}], "edges": []},
            "node at x = true": {"nodes": [{"key": "a", "x_m": True, "y_m": 1}], "edges": []},
            "one_way 'maybe'": {
                "nodes": two_nodes,
                "edges": [{"from_key": "a", "to_key": "b", "one_way": "maybe"}],
            },
        }
    ):
        add(Case(f"paths: {label}", "PUT", "/v1/venues/{venue}/paths", json=graph))
    add(
        Case(
            "paths: unknown venue",
            "PUT",
            "/v1/venues/999999/paths",
            json={"nodes": two_nodes, "edges": []},
            status=404,
        )
    )
    add(Case("paths generate: unknown venue", "POST", "/v1/venues/999999/paths/generate", status=404))
    for label, route in _rows({"start outside the venue": {"from": {"x_m": -5, "y_m": 1}, "to": {"node": "b"}},
                         "two targets": {"from": {"x_m": 1, "y_m": 1}, "to": {"node": "b", "point": {"x_m": 1, "y_m": 2}}},
                         "target LED id 2**63": {"from": {"x_m": 1, "y_m": 1}, "to": {"led_id": 2**63}},
                         "fix without a position": {"from_fix": {"position": None}, "to": {"node": "b"}},
                         "empty target node": {"from": {"x_m": 1, "y_m": 1}, "to": {"node": ""}},
                         "unknown planner": {"from": {"x_m": 1, "y_m": 1}, "to": {"node": "b"}, "planner": "astar"},
                         }):  # fmt: skip
        add(Case(f"route: {label}", "POST", "/v1/venues/{venue}/routes", json=route))
    return cases


CASES = _cases()


def _fill(value: Any, ids: dict[str, int]) -> Any:
    """The value with ``"{venue}"``-style placeholders replaced by the world's ids (ints stay ints)."""
    if isinstance(value, str) and value.startswith("{") and value.endswith("}") and value[1:-1] in ids:
        return ids[value[1:-1]]
    if isinstance(value, dict):
        return {k: _fill(v, ids) for k, v in value.items()}
    if isinstance(value, list):
        return [_fill(v, ids) for v in value]
    return value


def test_the_corpus_has_no_duplicate_case_names() -> None:
    names = [case.name for case in CASES]
    assert len(names) == len(set(names)), sorted({n for n in names if names.count(n) > 1})


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_a_hostile_request_is_a_4xx_problem_and_changes_nothing(world: World, case: Case) -> None:
    headers = {**world.keys.admin, **case.headers}
    if case.content_type is not None:
        headers["Content-Type"] = case.content_type
    path = case.path.format(**world.ids)
    if case.content is not None:
        response = world.client.request(case.method, path, content=case.content, headers=headers)
    elif case.json is not None or case.method in ("POST", "PUT", "PATCH"):
        response = world.client.request(case.method, path, json=_fill(case.json, world.ids), headers=headers)
    else:
        response = world.client.request(case.method, path, headers=headers)

    after = world.read_everything()
    changed = after != world.baseline
    world.baseline = after  # the next case starts from whatever this one left
    assert 400 <= response.status_code < 500, f"{response.status_code}: {response.text[:500]}"
    if case.status is not None:
        assert response.status_code == case.status, response.text[:500]
    assert response.headers["content-type"].startswith(PROBLEM_JSON), response.headers["content-type"]
    problem = response.json()
    assert problem["status"] == response.status_code and problem["title"] and problem["detail"]
    assert not changed, "the stored data changed"


def test_the_corpus_left_the_world_as_the_api_first_read_it(world: World) -> None:
    """After every case (run before this test), the API reads back what it read when the world was built."""
    assert world.read_through_the_api() == world.api_baseline


def test_an_accepted_change_would_be_seen(world: World) -> None:
    """The checks above can fail: one harmless accepted change shows in the rows and through the API."""
    before_rows, before_api = world.read_everything(), world.read_through_the_api()
    url = f"/v1/venues/{world.ids['other_venue']}"
    response = world.client.patch(url, json={"description": "touched"}, headers=world.keys.admin)
    assert response.status_code == 200, response.text
    assert world.read_everything() != before_rows
    assert world.read_through_the_api() != before_api
    assert world.client.patch(url, json={"description": ""}, headers=world.keys.admin).status_code == 200
    world.baseline = world.read_everything()
