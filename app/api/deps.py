"""Request dependencies: settings, a database session per request, API-key auth, conditional headers, pages."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, Path, Query, Request
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.api.schemas.common import MAX_DB_ID
from app.config import Settings
from app.errors import Forbidden, InvalidInput, Unauthenticated
from app.persistence.models import ApiKey
from app.services import api_keys
from app.services.venues import ETagList, Preconditions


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


def parse_entity_tags(header: str, value: str | None, *, weak: bool) -> ETagList:
    """Parse an If-Match / If-None-Match value into None (absent), ``"*"`` or the map versions it names.

    ``weak=False`` (If-Match, RFC 9110 §13.1.1: strong comparison): a weak tag ``W/"7"`` never matches,
    so it is left out. ``weak=True`` (If-None-Match, §13.1.2: weak comparison): ``W/"7"`` names
    version 7. A tag that is not a quoted version is 422 for If-Match; for If-None-Match it cannot
    match any ETag we send, so it is skipped.
    """
    if value is None:
        return None
    value = value.strip()
    if value == "*":
        return "*"
    versions = set()
    for part in value.split(","):
        match = _ETAG_PATTERN.match(part.strip())
        if not match:
            if weak:
                continue
            raise InvalidInput(f'{header} must be "*" or quoted ETags such as "7", not {value!r}')
        if match.group(1) and not weak:
            continue
        versions.add(int(match.group(2)))
    return frozenset(versions)


def read_preconditions(
    if_match: Annotated[
        str | None,
        Header(description='Write only if the LED map is at one of these ETags, e.g. "7" (or * for any).'),
    ] = None,
    if_none_match: Annotated[
        str | None,
        Header(
            description="GET: 304 while the map is at one of these ETags (or *). Writes: 412 if it is; "
            "* always fails a write (the map exists)."
        ),
    ] = None,
) -> Preconditions:
    """The request's If-Match and If-None-Match (RFC 9110 §13.1), parsed; the one reader of both."""
    return Preconditions(
        if_match=parse_entity_tags("If-Match", if_match, weak=False),
        if_none_match=parse_entity_tags("If-None-Match", if_none_match, weak=True),
    )


PreconditionsDep = Annotated[Preconditions, Depends(read_preconditions)]


def map_etag(map_version: int) -> str:
    """The (strong) ETag of an LED map at ``map_version``."""
    return f'"{map_version}"'


@dataclass(frozen=True)
class PageQuery:
    """``?limit=&offset=`` of a list endpoint."""

    limit: int
    offset: int


def read_page_query(
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> PageQuery:
    return PageQuery(limit=limit, offset=offset)


PageQueryDep = Annotated[PageQuery, Depends(read_page_query)]
