"""Request dependencies: settings, a database session per request, API-key auth, conditional headers, pages."""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Annotated

import anyio.to_thread
from fastapi import Depends, Path, Query, Request
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.api.auth_gate import AUTHENTICATED_KEY, admit, presented_key, register_role_dependency
from app.api.schemas.common import MAX_DB_ID
from app.config import Settings
from app.services import api_keys

# The dependencies below are ``async`` although they do no I/O: FastAPI runs a sync dependency in the
# thread pool, one hop per dependency, which cost a photodiode fix four thread hops besides its endpoint's.


async def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    """One session per request; services commit, anything left uncommitted is rolled back on close.

    Creating a session connects nothing (it connects on first use, in the endpoint's thread). Closing one
    that still holds a transaction rolls it back: over the network for PostgreSQL, so that close runs in a
    worker thread; a SQLite rollback (a local file's lock released) and closing an idle session (the
    services end their transactions) are done here.
    """
    session: Session = request.app.state.session_factory()
    try:
        yield session
    finally:
        if session.in_transaction() and not request.app.state.settings.is_sqlite:
            await anyio.to_thread.run_sync(session.close)
        else:
            session.close()


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]

#: ids are 64-bit database integers; larger numbers are refused (422) instead of overflowing the driver
DbId = Annotated[int, Path(ge=1, le=MAX_DB_ID, description="Resource id.")]
SessionDep = Annotated[Session, Depends(get_session)]

_api_key_header = APIKeyHeader(
    name="X-API-Key", auto_error=False, description="API key (admin, device or viewer)."
)
_bearer = HTTPBearer(auto_error=False, description="The same API key as a bearer token.")


def require_role(role: str) -> Callable[..., Awaitable[api_keys.KeyGrant | None]]:
    """A dependency that admits keys whose role grants ``role`` (admin ⊇ device ⊇ viewer).

    It is registered with :mod:`app.api.auth_gate`, whose middleware checks the key from the headers
    before the body is read and leaves the admitted row in the scope; the dependency then only
    re-checks that row's role. Without the gate (an app built without the middleware) it
    authenticates by itself, after FastAPI has read the body.
    """

    async def check(
        request: Request,
        _key_header: Annotated[str | None, Depends(_api_key_header)],
        _bearer_token: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> api_keys.KeyGrant | None:
        # _key_header and _bearer_token document the two schemes in OpenAPI; presented_key reads them
        if not request.app.state.settings.auth_enabled:
            return None
        admitted = request.scope.get(AUTHENTICATED_KEY)
        if admitted is not None:
            row = api_keys.check_grant(admitted, role)
        else:
            row = await admit(request.app, presented_key(request.headers), role)
        request.state.api_key_id = row.id
        return row

    check.__name__ = f"require_{role}"
    register_role_dependency(check, role)
    return check


ViewerKey = Annotated[api_keys.KeyGrant | None, Depends(require_role("viewer"))]
DeviceKey = Annotated[api_keys.KeyGrant | None, Depends(require_role("device"))]
AdminKey = Annotated[api_keys.KeyGrant | None, Depends(require_role("admin"))]


@dataclass(frozen=True)
class PageQuery:
    """``?limit=&offset=`` of a list endpoint."""

    limit: int
    offset: int


async def read_page_query(
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> PageQuery:
    return PageQuery(limit=limit, offset=offset)


PageQueryDep = Annotated[PageQuery, Depends(read_page_query)]
