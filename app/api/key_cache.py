"""Telling every worker's key cache that stored keys changed (revoked, or a scoped venue deleted)."""

from __future__ import annotations

from fastapi import Request

from app.persistence.models import ApiKey
from app.services import api_keys


def forget_revoked_key(request: Request, row: ApiKey) -> None:
    """Drop a revoked key from this worker's cache at once, and from the others' through the broker."""
    cache: api_keys.KeyCache | None = getattr(request.app.state, "key_cache", None)
    if cache is not None:
        cache.evict(row.key_hash)
    broker = getattr(request.app.state, "broker", None)
    if broker is not None:
        broker.publish_control(api_keys.revocation_message(row))


def forget_cached_keys(request: Request) -> None:
    """Empty every worker's key cache (after a change that may affect any key, e.g. a venue deleted)."""
    cache: api_keys.KeyCache | None = getattr(request.app.state, "key_cache", None)
    if cache is not None:
        cache.clear()
    broker = getattr(request.app.state, "broker", None)
    if broker is not None:
        broker.publish_control({"kind": api_keys.KEYS_CHANGED})
