"""Request dependencies: settings, a database session per request, and API-key auth."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, Header, Path, Request
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.config import Settings
from app.errors import Forbidden, InvalidInput, Unauthenticated
from app.persistence.models import ApiKey
from app.services import api_keys
from app.services.venues import IfMatch


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """One session per request; services commit, anything left uncommitted is rolled back on close."""
    session: Session = request.app.state.session_factory()
    try:
        yield session
    finally:
        session.close()


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]

#: ids are 64-bit database integers; larger numbers are refused (422) instead of overflowing the driver
MAX_DB_ID = 2**63 - 1
DbId = Annotated[int, Path(ge=1, le=MAX_DB_ID, description="Resource id.")]
SessionDep = Annotated[Session, Depends(get_session)]

_api_key_header = APIKeyHeader(
    name="X-API-Key", auto_error=False, description="API key (admin, device or viewer)."
)
_bearer = HTTPBearer(auto_error=False, description="The same API key as a bearer token.")


def require_role(role: str) -> Callable[..., ApiKey | None]:
    """A dependency that admits keys whose role grants ``role`` (admin ⊇ device ⊇ viewer)."""
    allowed = api_keys.GRANTS[role]

    def check(
        request: Request,
        session: SessionDep,
        header_key: Annotated[str | None, Depends(_api_key_header)],
        bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> ApiKey | None:
        if not request.app.state.settings.auth_enabled:
            return None
        key = header_key or (bearer.credentials if bearer else None)
        if not key:
            raise Unauthenticated(
                "send an API key in the X-API-Key header (or as Authorization: Bearer <key>)"
            )
        row = api_keys.authenticate(session, key)
        if row is None:
            raise Unauthenticated("the API key is unknown or has been revoked")
        if row.role not in allowed:
            raise Forbidden(f"this needs a key with role {role!r} (or higher); yours is {row.role!r}")
        request.state.api_key_id = row.id
        return row

    check.__name__ = f"require_{role}"
    return check


ViewerKey = Annotated[ApiKey | None, Depends(require_role("viewer"))]
DeviceKey = Annotated[ApiKey | None, Depends(require_role("device"))]
AdminKey = Annotated[ApiKey | None, Depends(require_role("admin"))]

_ETAG_PATTERN = re.compile(r'^(W/)?"(\d+)"$')


def parse_if_match(
    if_match: Annotated[str | None, Header(description='ETag of the LED map, e.g. "7"')] = None,
) -> IfMatch:
    """Parse If-Match into None (absent), "*" or the set of map versions it names."""
    if if_match is None:
        return None
    value = if_match.strip()
    if value == "*":
        return "*"
    versions = set()
    for part in value.split(","):
        match = _ETAG_PATTERN.match(part.strip())
        if not match:
            raise InvalidInput(f'If-Match must be "*" or quoted ETags such as "7", not {if_match!r}')
        if match.group(1):  # RFC 9110 §13.1.1: If-Match uses the strong comparison; a weak tag never matches
            continue
        versions.add(int(match.group(2)))
    return frozenset(versions)


IfMatchDep = Annotated[IfMatch, Depends(parse_if_match)]


def map_etag(map_version: int) -> str:
    return f'"{map_version}"'
