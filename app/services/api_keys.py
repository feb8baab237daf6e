"""API keys: created, listed and revoked from the CLI or the admin API, checked on every request.

A key looks like ``vlp_<43 url-safe characters>`` (256 random bits). Only its SHA-256 hash is
stored — a fast hash is enough because the key itself has full entropy; nobody can brute-force
2^256. The first 12 characters are kept in clear so listings can show which key is which.

A key may carry an expiry (refused like a revoked key after it), a venue scope (it may act only on
those venues: 403 elsewhere) and its own rate limit. Requests see a key as a frozen :class:`KeyGrant`,
which :class:`KeyCache` keeps per worker for a short TTL, so a request does not read the key table;
a revocation evicts the key at once in the worker that revoked it and, through the broker's control
channel, in every other worker (the TTL bounds the staleness when no broker message arrives).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Literal

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.errors import Conflict, Forbidden, InvalidInput, NotFound, Unauthenticated
from app.persistence.base import utc_now
from app.persistence.models import ApiKey, ApiKeyVenue, Venue
from app.persistence.queries import ResultPage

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
#: the control-channel message kind that tells every worker to forget a key
KEY_REVOKED = "api_key_revoked"
#: the control-channel message kind that tells every worker to empty its key cache
KEYS_CHANGED = "api_keys_changed"


@dataclass(frozen=True)
class KeyGrant:
    """What a request may do with the key it presented: a frozen copy of the key's row.

    ``venue_ids`` is None for a key that is not limited to venues, else the venues it may act on.
    """

    id: int
    name: str
    role: str
    key_hash: str
    expires_at: datetime | None
    venue_ids: frozenset[int] | None
    rate_limit_per_minute: int | None

    @classmethod
    def from_row(cls, row: ApiKey) -> KeyGrant:
        return cls(
            id=row.id, name=row.name, role=row.role, key_hash=row.key_hash, expires_at=row.expires_at,
            venue_ids=frozenset(v.venue_id for v in row.scope) if row.venue_scoped else None,
            rate_limit_per_minute=row.rate_limit_per_minute,
        )  # fmt: skip

    def expired(self, now: datetime | None = None) -> bool:
        return self.expires_at is not None and (now or utc_now()) >= self.expires_at

    def reaches_venue(self, venue_id: int) -> bool:
        return self.venue_ids is None or venue_id in self.venue_ids


#: what a request may do when authentication is switched off (``VLP_AUTH_ENABLED=false``): everything
OPEN_GRANT = KeyGrant(
    id=0,
    name="authentication disabled",
    role="admin",
    key_hash="",
    expires_at=None,
    venue_ids=None,
    rate_limit_per_minute=None,
)


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def create_key(
    session: Session,
    *,
    name: str,
    role: str,
    key: str | None = None,
    expires_at: datetime | None = None,
    venue_ids: Sequence[int] | None = None,
    rate_limit_per_minute: int | None = None,
) -> tuple[ApiKey, str]:
    """Store a new key; returns the row and the plaintext key (shown once, never stored).

    Raises
    ------
    InvalidInput
        An unknown role, a chosen key shorter than 24 characters, an expiry in the past, a venue scope
        on an admin key (admin routes are not per venue), or a rate limit below 1.
    NotFound
        A venue of the scope does not exist.
    """
    if role not in ROLES:
        raise InvalidInput(f"role must be one of {', '.join(ROLES)}, not {role!r}")
    if key is None:
        key = KEY_PREFIX + secrets.token_urlsafe(32)
    elif len(key) < 24:
        raise InvalidInput("a chosen API key must be at least 24 characters long")
    now = utc_now()
    if expires_at is not None:
        if expires_at.tzinfo is None:
            raise InvalidInput("expires_at needs a time zone (e.g. 2027-01-31T00:00:00Z)")
        if expires_at <= now:
            raise InvalidInput(f"expires_at {expires_at.isoformat()} is not in the future")
    if rate_limit_per_minute is not None and rate_limit_per_minute < 1:
        raise InvalidInput("rate_limit_per_minute must be at least 1 (leave it out for the service default)")
    scope: list[int] = []
    if venue_ids is not None:
        if role == "admin":
            raise InvalidInput("an admin key cannot be limited to venues (its routes are not per venue)")
        scope = sorted(set(venue_ids))
        found = set(session.scalars(select(Venue.id).where(Venue.id.in_(scope)))) if scope else set()
        missing = [v for v in scope if v not in found]
        if missing:
            raise NotFound(f"venue(s) {', '.join(map(str, missing))} do not exist")
    row = ApiKey(
        name=name, role=role, prefix=key[:SHOWN_PREFIX_LENGTH], key_hash=hash_key(key), created_at=now,
        expires_at=expires_at, rate_limit_per_minute=rate_limit_per_minute,
        venue_scoped=venue_ids is not None, scope=[ApiKeyVenue(venue_id=v) for v in scope],
    )  # fmt: skip
    session.add(row)
    session.commit()
    return row, key


def authenticate(session: Session, key: str, cache: KeyCache | None = None) -> KeyGrant | None:
    """The grant of the active (unrevoked, unexpired) key matching ``key``, or None.

    With ``cache``, a key seen within the cache's TTL is not read again; unknown keys are not cached
    (every stranger's guess costs one indexed read, and a key created later is found at once).
    """
    digest = hash_key(key)
    grant = cache.get(digest) if cache is not None else None
    if grant is None:
        row = session.scalar(select(ApiKey).where(ApiKey.key_hash == digest))
        if row is None or row.revoked_at is not None or not hmac.compare_digest(row.key_hash, digest):
            return None
        grant = KeyGrant.from_row(row)
        if cache is not None:
            cache.put(grant)
    if grant.expired():
        return None
    return grant


def check_grant(grant: KeyGrant | None, role: str) -> KeyGrant:
    """``grant`` if it is an active key whose role grants ``role``.

    Raises
    ------
    Unauthenticated
        ``grant`` is None (the key presented is unknown or revoked) or the key has expired.
    Forbidden
        The key's role does not grant ``role`` (admin ⊇ device ⊇ viewer).
    """
    if grant is None:
        raise Unauthenticated("the API key is unknown, revoked or expired")
    if grant.expired():
        raise Unauthenticated(f"the API key expired at {grant.expires_at:%Y-%m-%dT%H:%M:%SZ}")
    if grant.role not in GRANTS[role]:
        raise Forbidden(f"this needs a key with role {role!r} (or higher); yours is {grant.role!r}")
    return grant


def check_venue(grant: KeyGrant, venue_id: int) -> None:
    """Forbidden unless ``grant`` may act on venue ``venue_id`` (a key without a venue scope may)."""
    if not grant.reaches_venue(venue_id):
        scope = ", ".join(map(str, sorted(grant.venue_ids or ()))) or "none"
        raise Forbidden(f"this key is limited to venue(s) {scope}; not venue {venue_id}")


def authorize(session: Session, key: str | None, role: str, cache: KeyCache | None = None) -> KeyGrant:
    """The active key ``key`` if its role grants ``role``; the one check behind every protected route.

    Raises
    ------
    Unauthenticated
        No key was presented, or it is unknown, revoked or expired.
    Forbidden
        The key is valid but its role does not grant ``role``.
    """
    return check_grant(authenticate(session, require_key(key), cache), role)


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


def list_keys_page(session: Session, *, limit: int, offset: int) -> ResultPage[ApiKey]:
    """One page of keys (oldest first) and the total count."""
    total = session.scalar(select(func.count()).select_from(ApiKey)) or 0
    rows = session.scalars(select(ApiKey).order_by(ApiKey.id).limit(limit).offset(offset))
    return ResultPage(items=list(rows), total=total, limit=limit, offset=offset)


def get_key(session: Session, key_id: int) -> ApiKey:
    row = session.get(ApiKey, key_id)
    if row is None:
        raise NotFound(f"no API key with id {key_id}")
    return row


def revoke_key(session: Session, key_id_or_prefix: str, *, keep_an_admin: bool = False) -> ApiKey:
    """Revoke a key by id or shown prefix (idempotent).

    With ``keep_an_admin`` (the API), revoking the last active admin key is refused (409): nobody could
    administer the service over the API afterwards. The CLI, which needs no key, may do it.
    """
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
        if keep_an_admin and row.role == "admin":
            others = session.scalar(
                select(func.count()).select_from(ApiKey).where(
                    ApiKey.role == "admin", ApiKey.revoked_at.is_(None), ApiKey.id != row.id,
                    (ApiKey.expires_at.is_(None)) | (ApiKey.expires_at > utc_now()),
                )
            )  # fmt: skip
            if not others:
                raise Conflict(
                    f"key {row.id} is the last active admin key; create another admin key before revoking it"
                )
        row.revoked_at = utc_now()
        session.commit()
    return row


class KeyCache:
    """Grants by key hash, each kept for ``ttl_s`` seconds (a bounded LRU; thread-safe).

    A worker keeps one; :meth:`evict` drops a revoked key at once (the revoking worker calls it, the
    others on the broker's ``api_key_revoked`` message). ``ttl_s`` ≤ 0 disables caching.
    """

    def __init__(
        self, ttl_s: float, *, max_entries: int = 10_000, clock: Callable[[], float] = time.monotonic
    ):
        self.ttl_s = float(ttl_s)
        self.max_entries = max_entries
        self._clock = clock
        self._entries: OrderedDict[str, tuple[float, KeyGrant]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, digest: str) -> KeyGrant | None:
        with self._lock:
            entry = self._entries.get(digest)
            if entry is None:
                return None
            if self._clock() >= entry[0]:
                del self._entries[digest]
                return None
            self._entries.move_to_end(digest)
            return entry[1]

    def put(self, grant: KeyGrant) -> None:
        if self.ttl_s <= 0:
            return
        with self._lock:
            self._entries[grant.key_hash] = (self._clock() + self.ttl_s, grant)
            self._entries.move_to_end(grant.key_hash)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)

    def evict(self, digest: str) -> None:
        with self._lock:
            self._entries.pop(digest, None)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


def revocation_message(row: ApiKey) -> dict[str, object]:
    """The control-channel message that makes every worker forget ``row``'s key."""
    return {"kind": KEY_REVOKED, "key_hash": row.key_hash, "key_id": row.id}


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
