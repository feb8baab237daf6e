"""Telling every worker's key cache that stored keys changed (revoked, or a scoped venue deleted).

Both go through the broker's control channel, whose listener (:func:`app.main._forget_revoked_key`)
updates this worker's cache before the publish returns and every other worker's as the message arrives.
"""

from __future__ import annotations

from typing import Any

from fastapi import Request

from app.persistence.models import ApiKey
from app.services import api_keys


def forget_revoked_key(request: Request, row: ApiKey) -> None:
    """Every worker drops the revoked key from its cache."""
    _publish(request, api_keys.revocation_message(row))


def forget_cached_keys(request: Request) -> None:
    """Every worker empties its key cache (after a change that may affect any key, e.g. a venue deleted)."""
    _publish(request, {"kind": api_keys.KEYS_CHANGED})


def _publish(request: Request, message: dict[str, Any]) -> None:
    broker = getattr(request.app.state, "broker", None)
    if broker is not None:  # an app without its lifespan has no broker, and no key cache either
        broker.publish_control(message)
