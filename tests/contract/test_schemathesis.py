"""Schemathesis against the live service, every check on, on each database backend.

The run is bounded (examples per operation and a time budget) so it fits the suite; a longer run is
`st run http://127.0.0.1:8000/openapi.json --checks all -H "X-API-Key: <admin key>"` against `vlp serve --demo`.
It must find nothing: every response conforms to the published OpenAPI (status codes, content types,
headers, schemas), no 5xx, invalid data is rejected and valid data accepted, auth is not ignored.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from app.config import Settings
from app.persistence.session import make_session_factory, session_scope
from app.services import api_keys
from app.services.demo import load_demo
from tests.helpers.database import Database
from tests.helpers.live_server import live_server

BIN = Path(sys.executable).parent
CONFIG = Path(__file__).with_name("schemathesis.toml")
#: examples per operation and phase; the time budget caps the whole run
MAX_EXAMPLES = int(os.environ.get("VLP_SCHEMATHESIS_EXAMPLES", "8"))
MAX_TIME_S = int(os.environ.get("VLP_SCHEMATHESIS_SECONDS", "90"))


def test_schemathesis_finds_nothing(database: Database, tmp_path: Path) -> None:
    with session_scope(make_session_factory(database.engine)) as session:
        load_demo(session, make_keys=False)
        _, admin_key = api_keys.create_key(session, name="schemathesis", role="admin")
    settings = Settings(database_url=database.url, log_json=True, log_level="ERROR", bootstrap_admin_key=None)
    with live_server(settings) as base_url:
        result = subprocess.run(
            [
                str(BIN / "st"), "--config-file", str(CONFIG), "run", f"{base_url}/openapi.json", "--checks", "all",
                "-H", f"X-API-Key: {admin_key}", "--max-examples", str(MAX_EXAMPLES),
                "--max-time", str(MAX_TIME_S), "--seed", "20261216", "--request-timeout", "30",
                "--no-color", "--report", "junit", "--report-dir", str(tmp_path),
                # an endless Server-Sent Events stream answers no request within any timeout (tests/api/test_live.py)
                "--exclude-operation-id", "watchLocationEvents",
            ],
            check=False, capture_output=True, text=True, timeout=MAX_TIME_S + 300, cwd=tmp_path,
        )  # fmt: skip
    summary = result.stdout[-60000:]
    assert result.returncode == 0, (
        f"schemathesis found problems ({database.backend}):\n{summary}\n{result.stderr[-3000:]}"
    )
