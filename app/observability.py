"""Structured JSON logs that carry the request id of the request being served, and Prometheus metrics.

Metrics (``GET /metrics``, Prometheus text format; prometheus-client):

===================================== ======================================================================
``vlp_http_requests_total``           requests by ``route`` (path template), ``method`` and ``status``
``vlp_http_request_duration_seconds`` latency histogram by ``route`` and ``method``
``vlp_fixes_total``                   fixes by ``modality`` (camera, stereo, pd) and ``outcome`` (fix, no_fix)
``vlp_solver_duration_seconds``       pipeline time per fix (decode + solve, no I/O) by ``modality``
``vlp_broker_dropped_total``          location updates dropped for slow watchers
``vlp_heavy_requests_in_flight``      image fixes and calibrations running now
``vlp_heavy_refused_total``           heavy requests refused with 503 (the worker was full)
``vlp_rate_limited_total``            requests refused with 429 (a key over its rate limit)
===================================== ======================================================================

With several worker processes (``vlp serve --workers N``), prometheus-client's multiprocess mode
aggregates every worker's values: ``vlp serve`` sets ``PROMETHEUS_MULTIPROC_DIR`` (a fresh directory) for
its workers before they import anything, and ``/metrics`` answers with the sum over workers.
"""

from __future__ import annotations

import contextvars
import json
import logging
import os
import sys
from datetime import UTC, datetime

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client import multiprocess as prometheus_multiprocess

request_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar("request_id", default=None)

_STANDARD_ATTRS = set(logging.LogRecord("", 0, "", 0, "", (), None).__dict__) | {
    "message",
    "asctime",
    "color_message",
}


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, message, request_id and any ``extra=`` fields."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, object] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        request_id = request_id_var.get()
        if request_id is not None:
            entry["request_id"] = request_id
        for key, value in record.__dict__.items():
            if key not in _STANDARD_ATTRS and not key.startswith("_"):
                entry[key] = value
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(level: str = "INFO", *, json_lines: bool = True) -> None:
    """Send the service's and uvicorn's logs to stderr, as JSON lines unless ``json_lines`` is False."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        JsonFormatter() if json_lines else logging.Formatter("%(asctime)s %(levelname)s %(name)s %(message)s")
    )
    for name in ("app", "uvicorn", "uvicorn.error"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(level)
        logger.propagate = False


# --- metrics -----------------------------------------------------------------------------------------

#: seconds; from a cached PD fix (~1 ms) to a 52 MP camera frame (~1 s)
_LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)

HTTP_REQUESTS = Counter("vlp_http_requests", "HTTP requests answered.", ["route", "method", "status"])
HTTP_LATENCY = Histogram(
    "vlp_http_request_duration_seconds",
    "Time from request to the end of its response.",
    ["route", "method"],
    buckets=_LATENCY_BUCKETS_S,
)
FIXES = Counter("vlp_fixes", "Fixes computed, by modality and outcome.", ["modality", "outcome"])
SOLVER_LATENCY = Histogram(
    "vlp_solver_duration_seconds",
    "Pipeline time of one fix (decode and solve, no I/O).",
    ["modality"],
    buckets=_LATENCY_BUCKETS_S,
)
BROKER_DROPPED = Counter("vlp_broker_dropped", "Location updates dropped for slow watchers.")
HEAVY_IN_FLIGHT = Gauge(
    "vlp_heavy_requests_in_flight", "Image fixes and calibrations running now.", multiprocess_mode="livesum"
)
HEAVY_REFUSED = Counter("vlp_heavy_refused", "Heavy requests refused with 503 because the worker was full.")
RATE_LIMITED = Counter("vlp_rate_limited", "Requests refused with 429: the key was over its rate limit.")


def record_fix(modality: str, success: bool, pipeline_ms: float | None) -> None:
    """Count one fix and its pipeline time (ms; None when the pipeline did not report one)."""
    FIXES.labels(modality, "fix" if success else "no_fix").inc()
    if pipeline_ms is not None:
        SOLVER_LATENCY.labels(modality).observe(pipeline_ms / 1000.0)


def metrics_text() -> bytes:
    """The Prometheus exposition of this process, or of every worker in multiprocess mode."""
    if os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        registry = CollectorRegistry()
        prometheus_multiprocess.MultiProcessCollector(registry)
        return generate_latest(registry)
    return generate_latest()
