"""Application factory. ``create_app(settings)`` builds the app; the lifespan owns the engine.

Run with ``vlp serve [--workers N]`` on a migrated database (``vlp db upgrade``, or ``--migrate`` first;
request headers get ``request_header_timeout_s``), or ``uvicorn --factory app.main:create_worker_app
--http app.api.server:SettingsHeaderDeadlineProtocol`` (without ``--http`` uvicorn gives headers no
deadline at all).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from sqlalchemy.exc import OperationalError, ProgrammingError

from app import __version__
from app.api import dashboard
from app.api.auth_gate import VENUE_CHANGED, AuthGateMiddleware, HeavySlots
from app.api.middleware import BodyDeadlineMiddleware, BodySizeLimitMiddleware, RequestContextMiddleware
from app.api.openapi import install_openapi
from app.api.problems import install_problem_handlers
from app.api.router import API_PREFIX, feature_routers, install_routes
from app.api.routes import health
from app.config import Settings, get_settings
from app.observability import configure_logging
from app.persistence.session import DatabaseTimeouts, make_engine, make_session_factory, session_scope
from app.services import api_keys
from app.services.broker import make_broker
from app.services.provisioning import ProvisioningRunner
from app.services.rate_limits import make_rate_limiter
from app.services.snapshots import VenueSnapshotCache
from app.services.tracking import DeviceTracks

logger = logging.getLogger("app")

DESCRIPTION = """
Indoor visible-light positioning: camera frames of rolling-shutter LED beacons, stereo pairs and
photodiode samples in, position fixes and routes out.

**Conventions.** Venue frame: right-handed, metres, z up, floor z = 0, origin at a venue corner.
`heading_deg`: clockwise from the venue's +y axis seen from above, [0, 360).
Errors: RFC 9457 `application/problem+json`. Auth: `X-API-Key` header (roles admin ⊇ device ⊇ viewer).
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the FastAPI app; nothing connects to a database until the lifespan starts."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = make_engine(
            settings.database_url,
            echo=settings.database_echo,
            timeouts=DatabaseTimeouts.from_settings(settings),
            pool_size=settings.database_pool_size,
            max_overflow=settings.database_max_overflow,
        )
        app.state.engine = engine
        app.state.session_factory = make_session_factory(engine)
        limit_compute_threads(settings.compute_threads)
        broker = make_broker(settings.broker_url)
        await broker.start()
        app.state.broker = broker
        key_cache = api_keys.KeyCache(settings.api_key_cache_ttl_s)
        app.state.key_cache = key_cache
        broker.add_control_listener(lambda message: _forget_revoked_key(key_cache, message))
        rate_limiter = make_rate_limiter(settings.broker_url, settings.rate_limit_per_minute)
        await rate_limiter.start()
        app.state.rate_limiter = rate_limiter
        app.state.heavy_slots = HeavySlots(settings.max_heavy_requests, settings.heavy_retry_after_s)
        snapshots = VenueSnapshotCache(settings.venue_cache_check_s)
        app.state.snapshots = snapshots
        broker.add_control_listener(lambda message: _forget_changed_venue(snapshots, message))
        app.state.tracks = DeviceTracks()
        # device streams' solves share a few worker threads (VLP_STREAM_SOLVE_THREADS): without a limit, a
        # stream of 200 devices had anyio's default 40 threads solving at once, handing the GIL around
        app.state.stream_solves = anyio.CapacityLimiter(settings.stream_solve_threads)
        # provisioning workers; the sweep resumes jobs a stopped worker left (here or on another replica)
        provisioning = ProvisioningRunner(app.state.session_factory, settings)
        provisioning.start()
        app.state.provisioning = provisioning
        if settings.bootstrap_admin_key:
            _bootstrap_admin(app, settings.bootstrap_admin_key)
        logger.info("service started", extra={"database": engine.dialect.name, "version": __version__})
        try:
            yield
        finally:
            await broker.close()
            await rate_limiter.close()
            provisioning.shutdown(wait=False)
            engine.dispose()

    app = FastAPI(
        title="VLP service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    install_problem_handlers(app)
    install_routes(app, (health.router, dashboard.router))
    install_routes(app, feature_routers(), API_PREFIX)
    # Middleware run outside-in in reverse order of adding: request id and access log; CORS (answers
    # preflights, adds its headers to every answer below it, refusals included); the auth gate (401/403
    # from the headers alone, before any body byte); the body deadline; the body size limit.
    app.add_middleware(
        BodySizeLimitMiddleware,
        max_body_bytes=settings.max_body_bytes,
        max_upload_bytes=settings.max_upload_bytes,
    )
    app.add_middleware(BodyDeadlineMiddleware, timeout_s=settings.request_body_timeout_s)
    app.add_middleware(AuthGateMiddleware)
    app.add_middleware(
        CORSMiddleware,
        allow_origins=settings.cors_allow_origins,
        allow_methods=["*"],
        allow_headers=["*"],
        expose_headers=["ETag", "X-Request-ID"],
    )
    app.add_middleware(RequestContextMiddleware)
    install_openapi(app)
    return app


def _forget_revoked_key(cache: api_keys.KeyCache, message: dict[str, object]) -> None:
    """The broker's control listener: a key revoked on any worker is dropped from this one's cache."""
    if message.get("kind") == api_keys.KEY_REVOKED and isinstance(message.get("key_hash"), str):
        cache.evict(str(message["key_hash"]))
    elif message.get("kind") == api_keys.KEYS_CHANGED:
        cache.clear()


def _forget_changed_venue(snapshots: VenueSnapshotCache, message: dict[str, object]) -> None:
    """The broker's control listener: a venue written through any worker is read afresh by this one."""
    venue_id = message.get("venue_id")
    if message.get("kind") == VENUE_CHANGED and isinstance(venue_id, int):
        snapshots.evict(venue_id)


def limit_compute_threads(threads: int) -> None:
    """One OpenCV thread per worker (and the BLAS pools, where threadpoolctl can reach them).

    The request thread pool and the worker processes already use every core; OpenCV's and BLAS's own
    pools on top of them only oversubscribe the cores (``vlp serve`` also sets ``OMP_NUM_THREADS`` and
    friends for its workers before numpy loads).
    """
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(threads)
    threadpool_limits(threads)


def _bootstrap_admin(app: FastAPI, key: str) -> None:
    try:
        with session_scope(app.state.session_factory) as session:
            if api_keys.ensure_bootstrap_admin(session, key):
                logger.warning("stored VLP_BOOTSTRAP_ADMIN_KEY as the first admin key; unset it once used")
    except (OperationalError, ProgrammingError):
        logger.error(
            "cannot store the bootstrap admin key: the database is not migrated (run `vlp db upgrade`)"
        )


def create_worker_app() -> FastAPI:
    """The app of one ``vlp serve --workers N`` process: settings from the environment, logs configured."""
    settings = get_settings()
    configure_logging(settings.log_level, json_lines=settings.log_json)
    return create_app(settings)


def run(settings: Settings, workers: int = 1) -> None:
    """Serve with uvicorn (used by ``vlp serve``), with the request-header deadline of :mod:`app.api.server`.

    One worker serves in this process; more run under uvicorn's process supervisor, each building its
    app from the environment (``vlp serve`` exports its overrides there first).
    """
    from app.api.server import serve, serve_workers

    configure_logging(settings.log_level, json_lines=settings.log_json)
    if workers > 1:
        serve_workers(settings, workers)
    else:
        serve(create_app(settings), settings)
