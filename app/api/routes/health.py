"""Liveness and readiness.

``/readyz`` answers within ``readyz_timeout_s`` whatever the database does: the check runs in a worker
thread and the endpoint waits for it at most that long. At most one check per engine is in flight —
while the database hangs, probes share the running check instead of piling up threads.
"""

from __future__ import annotations

import asyncio
import threading
import weakref
from concurrent.futures import Future
from dataclasses import dataclass

import anyio.to_thread
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST
from sqlalchemy import Engine, text

from app import __version__, observability
from app.api.http_semantics import add_head_routes
from app.errors import NotFound
from app.persistence.faults import classify_database_error
from app.persistence.migrate import current_revision

router = APIRouter(tags=["health"])

#: ``/readyz``'s deadline when the app's settings do not give one
DEFAULT_READYZ_TIMEOUT_S = 1.5
DEFAULT_RETRY_AFTER_S = 2


@router.get("/healthz", summary="Liveness: the process answers")
async def healthz() -> dict[str, str]:
    # async: answered on the event loop, never queued behind busy request threads
    return {"status": "ok", "version": __version__}


@router.get(
    "/metrics",
    summary="Prometheus metrics (text exposition format); every worker's values summed",
    response_class=Response,
    responses={
        200: {"content": {"text/plain": {"schema": {"type": "string"}}}},
        404: {"description": "Metrics are switched off (VLP_METRICS_ENABLED=false)"},
    },
)
async def metrics(request: Request) -> Response:
    if not request.app.state.settings.metrics_enabled:
        raise NotFound("metrics are switched off on this server (VLP_METRICS_ENABLED=false)")
    body = await anyio.to_thread.run_sync(observability.metrics_text)
    return Response(body, media_type=CONTENT_TYPE_LATEST)


@dataclass(frozen=True)
class Readiness:
    """The outcome of one readiness check.

    Attributes
    ----------
    database
        ``"unreachable"``, ``"not migrated"`` or ``"timeout"`` when not ready; the dialect name when ready.
    reason
        Why it is not ready (None when ready).
    revision
        The schema's Alembic revision when ready.
    """

    database: str
    reason: str | None = None
    revision: str | None = None

    @property
    def ready(self) -> bool:
        return self.reason is None


def check_database(engine: Engine) -> Readiness:
    """Connect, run ``SELECT 1`` and read the schema revision, on one connection (blocking)."""
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
            revision = current_revision(connection)
    except Exception as error:  # noqa: BLE001 -- readiness must report any failure, not raise
        fault = classify_database_error(error)
        reason = fault.detail if fault is not None else f"the database check failed ({type(error).__name__})"
        return Readiness("unreachable", reason=reason)
    if revision is None:
        return Readiness("not migrated", reason="the database has no schema; run `vlp db upgrade`")
    return Readiness(engine.dialect.name, revision=revision)


class ReadinessProbe:
    """Runs :func:`check_database` in a daemon thread; callers wait for it with their own deadline.

    One probe per engine (:func:`probe_for`); it keeps no reference to the engine, so an engine that is
    dropped is not kept alive by its probe.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._running: Future[Readiness] | None = None

    def start(self, engine: Engine) -> Future[Readiness]:
        """The check in flight, or a new one on ``engine`` if none is."""
        with self._lock:
            if self._running is not None and not self._running.done():
                return self._running
            future: Future[Readiness] = Future()
            future.set_running_or_notify_cancel()
            self._running = future
        threading.Thread(target=_run_check, args=(engine, future), name="vlp-readyz", daemon=True).start()
        return future

    async def check(self, engine: Engine, timeout_s: float) -> Readiness:
        """The readiness of the database, or "timeout" when the check takes longer than ``timeout_s``."""
        future = self.start(engine)
        try:
            return await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(future)), timeout_s)
        except TimeoutError:
            return Readiness("timeout", reason=f"the database did not answer within {timeout_s:g} s")


def _run_check(engine: Engine, future: Future[Readiness]) -> None:
    try:
        future.set_result(check_database(engine))
    except BaseException as error:  # noqa: BLE001 -- hand anything to the waiting request
        future.set_exception(error)


_PROBES: weakref.WeakKeyDictionary[Engine, ReadinessProbe] = weakref.WeakKeyDictionary()
_PROBES_LOCK = threading.Lock()


def probe_for(engine: Engine) -> ReadinessProbe:
    with _PROBES_LOCK:
        probe = _PROBES.get(engine)
        if probe is None:
            probe = _PROBES[engine] = ReadinessProbe()
        return probe


@router.get(
    "/readyz",
    summary="Readiness: the database answers and is migrated (answers within VLP_READYZ_TIMEOUT_S)",
    response_model=None,
    responses={
        503: {
            "description": "Not ready: the database is unreachable, too slow or not migrated (with Retry-After)"
        }
    },
)
async def readyz(request: Request) -> dict[str, object] | JSONResponse:
    settings = request.app.state.settings
    timeout_s = getattr(settings, "readyz_timeout_s", DEFAULT_READYZ_TIMEOUT_S)
    engine = request.app.state.engine
    readiness = await probe_for(engine).check(engine, timeout_s)
    if not readiness.ready:
        retry_after_s = getattr(settings, "database_retry_after_s", DEFAULT_RETRY_AFTER_S)
        return JSONResponse(
            {"status": "unavailable", "database": readiness.database, "reason": readiness.reason},
            status_code=503,
            headers={"Retry-After": str(retry_after_s)},
        )
    return {"status": "ready", "database": readiness.database, "schema_revision": readiness.revision}


add_head_routes(router)
