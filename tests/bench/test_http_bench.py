"""Smoke run of `vlp bench http` against a real `vlp serve` subprocess (no speed is asserted: the figures
depend on the machine; what is asserted is that every phase ran and the service answered as it must)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app

ENDPOINTS = ("pd", "camera", "route")


def test_http_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "http.json"
    result = CliRunner().invoke(app, ["bench", "http", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["benchmark"] == "http" and data["client"]["name"]

    # the smoke configuration: one worker, concurrency 1 and 4, every endpoint
    cells = data["cells"]
    assert sorted((c["endpoint"], c["workers"], c["concurrency"]) for c in cells) == sorted(
        (endpoint, 1, concurrency) for endpoint in ENDPOINTS for concurrency in (1, 4)
    )
    for cell in cells:
        assert cell["requests"] > 0 and cell["req_s"] > 0, cell
        # the throughput phases run with a heavy-request budget above the concurrency: nothing may be
        # refused, fail or time out, so every request is a 2xx
        assert cell["ok_share"] == 1.0, cell
        assert 0 < cell["p50_ms"] <= cell["p99_ms"], cell
        assert cell["limit_req_s"] > 0 and cell["ratio"] > 0, cell

    # the pipelines were timed in-process, and the camera fixture really fixes over HTTP
    for endpoint in ENDPOINTS:
        timing = data["in_process"][endpoint]
        assert timing["ms"]["median"] > 0 and all(limit > 0 for limit in timing["limit_req_s"].values())
    assert data["fixtures"]["camera"]["http_fix"]["has_position"], data["fixtures"]["camera"]
    assert data["fixtures"]["route"]["nodes"] == 1000

    # the storm: 5 back-to-back uploaders against 1 worker with the default budget of 4 heavy requests,
    # so some uploads are refused; every refusal is a 503 with Retry-After, and /healthz always answers
    storm = data["storm"]
    uploads = storm["uploads"]
    assert uploads["200"] > 0 and uploads["503"] > 0, uploads
    assert storm["retry_after_on_every_503"], storm
    assert uploads["other_status"] == 0 and uploads["connection_errors"] == 0 and uploads["timeouts"] == 0
    for prober in ("healthz", "healthz_keep_alive"):  # a new connection per probe, and one kept alive
        healthz = storm[prober]
        assert healthz["probes"] > 0 and healthz["answered"] == healthz["probes"], healthz
    assert {t["target"] for t in data["targets"]}, "the targets table is reported"
