"""Service settings, read from ``VLP_*`` environment variables (or a ``.env`` file).

Nothing here runs at import time: call :func:`get_settings` (cached) or build
``Settings(...)`` explicitly, e.g. in tests.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATABASE_URL = "sqlite:///./vlp.sqlite3"


class Settings(BaseSettings):
    """All runtime configuration of the service.

    Environment variables carry the ``VLP_`` prefix, e.g. ``VLP_DATABASE_URL``.
    """

    model_config = SettingsConfigDict(env_prefix="VLP_", env_file=".env", extra="ignore")

    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description=(
            "SQLAlchemy URL. Default: an embedded SQLite file in the working directory. "
            "PostgreSQL: postgresql+psycopg://user:pass@host:5432/dbname"
        ),
    )
    database_echo: bool = False
    broker_url: str = Field(
        "memory://",
        description=(
            "Where location updates fan out to watchers: memory:// (in this process, the embedded default) or "
            "redis://host:6379/0 (Redis pub/sub and a capped stream per venue: several workers or replicas)."
        ),
    )

    # --- database fault bounds (a request facing a slow or absent database answers 503 within these) ---
    # Applied by app.persistence.session.make_engine (DatabaseTimeouts.from_settings). With the defaults
    # a request facing a locked table answers 503 after 2 s, an unreachable or silent server after at
    # most 5 s; /readyz answers within 1.5 s whatever the database does.
    database_connect_timeout_s: float = Field(
        2.0,
        gt=0,
        le=60,
        description=(
            "PostgreSQL: give up opening a connection after this long (s); libpq counts whole seconds "
            "and waits at least 2 s."
        ),
    )
    database_statement_timeout_s: float = Field(
        4.0,
        gt=0,
        le=600,
        description=(
            "PostgreSQL statement_timeout: the server aborts one statement after this long (s); if no "
            "answer comes 1 s later (a frozen link or server) the client drops the connection. "
            "Migrations are exempt."
        ),
    )
    database_lock_timeout_s: float = Field(
        2.0,
        gt=0,
        le=600,
        description="PostgreSQL lock_timeout: stop waiting for a table or row lock after this long (s).",
    )
    database_pool_timeout_s: float = Field(
        2.0, gt=0, le=60, description="Wait at most this long for a free pooled connection (s)."
    )
    database_pool_size: int = Field(
        10, ge=1, le=200, description="Connections each worker keeps open to the database."
    )
    database_max_overflow: int = Field(
        20, ge=0, le=500, description="Extra connections a worker opens (and closes again) under a burst."
    )
    sqlite_busy_timeout_s: float = Field(
        2.0, gt=0, le=600, description="SQLite busy timeout: wait this long for another writer's lock (s)."
    )
    readyz_timeout_s: float = Field(
        1.5, gt=0, le=60, description="/readyz answers within this long (s), 503 if the check is slower."
    )
    database_retry_after_s: int = Field(
        2,
        ge=0,
        le=3600,
        description="Retry-After (s) sent with a 503 when the database is unavailable (and by /readyz).",
    )

    # --- request limits -----------------------------------------------------------
    max_body_bytes: int = Field(
        4 * 1024 * 1024, gt=0, description="Largest JSON/CSV request body accepted (bytes)."
    )
    max_upload_bytes: int = Field(
        64 * 1024 * 1024,
        gt=0,
        description="Largest multipart (image upload) request body accepted (bytes).",
    )
    max_image_pixels: int = Field(
        52_000_000, gt=0, description="Largest decoded image accepted (width × height pixels)."
    )
    max_leds_per_venue: int = Field(
        10_000,
        gt=0,
        description=(
            "Most LEDs one venue may hold: a longer map or CSV upload is refused with 422, adding an LED "
            "to a full venue with 409."
        ),
    )

    # --- controllers and provisioning ---------------------------------------------------
    controller_serial_patterns: list[str] = Field(
        default_factory=lambda: ["/dev/ttyUSB*", "/dev/ttyACM*", "/dev/serial/by-id/*"],
        description=(
            "Serial devices a controller address may name (glob patterns, e.g. /dev/ttyUSB*). The server opens "
            "no other device. As an environment variable: a JSON list."
        ),
    )
    controller_tcp_allow: list[str] = Field(
        default_factory=lambda: ["127.0.0.1:4001-4099"],
        description=(
            "TCP controllers (socket://, rfc2217://) the server may connect to: host:port or host:low-high "
            "rules, host an IP address, a CIDR network (10.0.4.0/24:4001) or an exact hostname. The default "
            "admits `vlp controller-sim` on this machine only. As an environment variable: a JSON list."
        ),
    )
    controller_allow_loop: bool = Field(
        True, description="Allow pyserial's in-memory loop:// address (harmless: it opens nothing)."
    )
    controller_reply_timeout_s: float = Field(
        0.25, gt=0, le=30, description="Wait this long for a controller's reply before retrying (s)."
    )
    controller_attempts: int = Field(
        5, ge=1, le=20, description="Tries per controller command (first + retries)."
    )
    provisioning_lease_s: float = Field(
        15.0,
        gt=0.1,
        le=3600,
        description=(
            "A worker running a provisioning job renews its claim on the job and on each controller this "
            "often ×3; a claim not renewed for this long (a crashed worker) lets another worker resume the job (s)."
        ),
    )

    # --- auth -------------------------------------------------------------------------
    auth_enabled: bool = Field(True, description="Require API keys. Disable only for local experiments.")
    bootstrap_admin_key: str | None = Field(
        None,
        description=(
            "If set and the database holds no active admin key, this key is stored (hashed) as the "
            "first admin key at startup. Use it once, create real keys with it, then unset it."
        ),
    )

    api_key_cache_ttl_s: float = Field(
        30.0,
        ge=0,
        le=3600,
        description="How long a worker trusts a key it has checked before reading it again (s; 0: every "
        "request reads it). Revocations through the API reach every worker at once through the broker; "
        "this bounds how long a key revoked any other way (the CLI without Redis) still works.",
    )
    venue_cache_check_s: float = Field(
        1.0,
        ge=0,
        le=3600,
        description="How long a worker uses a venue's cached LED map without checking its version (s; 0: "
        "check on every fix). Map writes through the API evict it from every worker at once (through the "
        "broker); this bounds how stale a map written any other way can be.",
    )
    rate_limit_per_minute: int = Field(
        0,
        ge=0,
        description="Requests per minute per API key, unless the key has its own limit (0: no default "
        "limit). Counted in Redis when VLP_BROKER_URL is redis://, so every worker shares one budget.",
    )

    # --- work bounds per worker -------------------------------------------------------------------
    workers: int = Field(1, ge=1, le=64, description="`vlp serve`: worker processes.")
    max_heavy_requests: int = Field(
        4,
        ge=1,
        le=256,
        description="Per worker: image fixes and calibrations in flight at once; more get 503 with "
        "Retry-After at once (before their body is read), so health checks and reads stay fast.",
    )
    heavy_retry_after_s: int = Field(
        1, ge=1, le=600, description="Retry-After of a 503 for a full worker (s)."
    )
    compute_threads: int = Field(
        1,
        ge=1,
        le=64,
        description="OpenCV and BLAS threads per worker. One: the request thread pool and the worker "
        "processes already use every core; library threads on top only oversubscribe them.",
    )

    # --- observability ----------------------------------------------------------------
    metrics_enabled: bool = Field(True, description="Serve Prometheus metrics at GET /metrics.")

    # --- logging ----------------------------------------------------------------------
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    log_json: bool = True

    # --- server -----------------------------------------------------------------------
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    cors_allow_origins: list[str] = Field(default_factory=lambda: ["*"])
    request_header_timeout_s: float = Field(
        10.0,
        gt=0,
        le=600,
        description="`vlp serve`: close a connection whose request line and headers are not complete this "
        "long after it opened or after its previous response (s); 408 if a request had begun.",
    )
    request_body_timeout_s: float = Field(
        30.0,
        gt=0,
        le=3600,
        description="End a request whose body has not fully arrived this long after its headers (s): 408, "
        "connection closed. 30 s needs 18 Mbit/s for a 64 MiB upload, 1.3 Mbit/s for a 5 MB photo.",
    )

    stream_solve_threads: int = Field(
        2,
        ge=1,
        le=64,
        description="Worker threads per process that device streams' solves (photodiode, camera, stereo) share. "
        "The work is CPU-bound Python and numpy: threads beyond the cores only add GIL hand-offs.",
    )
    ws_per_message_deflate: bool = Field(
        False,
        description="`vlp serve`: offer WebSocket permessage-deflate compression. Off by default: stream "
        "messages are ~1 kB of JSON on a local network, and compressing them cost 9 % of the server's CPU "
        "per streamed fix (py-spy, `vlp bench stream`).",
    )

    @field_validator("controller_tcp_allow")
    @classmethod
    def _tcp_rules_parse(cls, rules: list[str]) -> list[str]:
        from app.provisioning.addresses import TcpRule

        for rule in rules:
            TcpRule.parse(rule)
        return rules

    @field_validator("database_url")
    @classmethod
    def _known_driver(cls, url: str) -> str:
        if not (url.startswith(("sqlite", "postgresql"))):
            raise ValueError("database_url must be a sqlite:// or postgresql+psycopg:// URL")
        if url.startswith(("postgresql://", "postgres://")):
            # psycopg (v3) is the driver we ship; spell it out so SQLAlchemy does not look for psycopg2.
            url = "postgresql+psycopg://" + url.split("://", 1)[1]
        return url

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Settings from the environment, read once per process."""
    return Settings()
