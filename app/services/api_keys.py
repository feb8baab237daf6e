"""API keys: created and revoked from the CLI, checked on every request.

A key looks like ``vlp_<43 url-safe characters>`` (256 random bits). Only its SHA-256 hash is
stored — a fast hash is enough because the key itself has full entropy; nobody can brute-force
2^256. The first 12 characters are kept in clear so listings can show which key is which.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Iterable
from typing import Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.errors import Forbidden, InvalidInput, NotFound, Unauthenticated
from app.persistence.base import utc_now
from app.persistence.models import ApiKey

Role = Literal["admin", "device", "viewer"]
ROLES: tuple[Role, ...] = ("admin", "device", "viewer")
#: which roles satisfy a required role: admin can do everything, device can read too
GRANTS: dict[str, frozenset[str]] = {
    "viewer": frozenset({"viewer", "device", "admin"}),
    "device": frozenset({"device", "admin"}),
    "admin": frozenset({"admin"}),
}
KEY_PREFIX = "vlp_"
SHOWN_PREFIX_LENGTH = 12


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def create_key(session: Session, *, name: str, role: str, key: str | None = None) -> tuple[ApiKey, str]:
    """Store a new key; returns the row and the plaintext key (shown once, never stored)."""
    if role not in ROLES:
        raise InvalidInput(f"role must be one of {', '.join(ROLES)}, not {role!r}")
    if key is None:
        key = KEY_PREFIX + secrets.token_urlsafe(32)
    elif len(key) < 24:
        raise InvalidInput("a chosen API key must be at least 24 characters long")
    row = ApiKey(
        name=name, role=role, prefix=key[:SHOWN_PREFIX_LENGTH], key_hash=hash_key(key), created_at=utc_now()
    )
    session.add(row)
    session.commit()
    return row, key


def authenticate(session: Session, key: str) -> ApiKey | None:
    """The active key matching ``key``, or None."""
    digest = hash_key(key)
    row = session.scalar(select(ApiKey).where(ApiKey.key_hash == digest))
    if row is None or row.revoked_at is not None or not hmac.compare_digest(row.key_hash, digest):
        return None
    return row


def check_grant(row: ApiKey | None, role: str) -> ApiKey:
    """``row`` if it is an active key whose role grants ``role``.

    Raises
    ------
    Unauthenticated
        ``row`` is None: the key presented is unknown or revoked.
    Forbidden
        The key's role does not grant ``role`` (admin ⊇ device ⊇ viewer).
    """
    if row is None:
        raise Unauthenticated("the API key is unknown or has been revoked")
    if row.role not in GRANTS[role]:
        raise Forbidden(f"this needs a key with role {role!r} (or higher); yours is {row.role!r}")
    return row


def authorize(session: Session, key: str | None, role: str) -> ApiKey:
    """The active key ``key`` if its role grants ``role``; the one check behind every protected route.

    Raises
    ------
    Unauthenticated
        No key was presented, or it is unknown or revoked.
    Forbidden
        The key is valid but its role does not grant ``role``.
    """
    return check_grant(authenticate(session, require_key(key)), role)


def require_key(key: str | None) -> str:
    """``key`` if one was presented; Unauthenticated when it is missing or empty."""
    if not key:
        raise Unauthenticated("send an API key in the X-API-Key header (or as Authorization: Bearer <key>)")
    return key


def strictest_role(roles: Iterable[str]) -> str | None:
    """The role that grants least of ``roles`` (the one a request needing all of them must hold)."""
    return min(roles, key=lambda role: len(GRANTS[role]), default=None)


def list_keys(session: Session) -> list[ApiKey]:
    return list(session.scalars(select(ApiKey).order_by(ApiKey.id)))


def revoke_key(session: Session, key_id_or_prefix: str) -> ApiKey:
    if key_id_or_prefix.isdigit() and len(key_id_or_prefix) <= 18:  # ids are 64-bit integers
        row = session.get(ApiKey, int(key_id_or_prefix))
    else:
        matches = list(
            session.scalars(select(ApiKey).where(ApiKey.prefix == key_id_or_prefix[:SHOWN_PREFIX_LENGTH]))
        )
        row = matches[0] if len(matches) == 1 else None
    if row is None:
        raise NotFound(f"no API key with id or prefix {key_id_or_prefix!r}")
    if row.revoked_at is None:
        row.revoked_at = utc_now()
        session.commit()
    return row


def ensure_bootstrap_admin(session: Session, key: str) -> bool:
    """Store ``key`` as an admin key if no active admin key exists. Returns True if it was stored."""
    active_admin = session.scalar(
        select(ApiKey.id).where(ApiKey.role == "admin", ApiKey.revoked_at.is_(None))
    )
    if active_admin is not None:
        return False
    if session.scalar(select(ApiKey.id).where(ApiKey.key_hash == hash_key(key))) is not None:
        return False  # the same key, revoked earlier: do not resurrect it
    create_key(session, name="bootstrap admin", role="admin", key=key)
    return True
