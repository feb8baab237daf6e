"""Per-key rate limits: a request budget per API key and minute, shared by every worker through Redis.

Each key gets ``rate_limit_per_minute`` requests per fixed 60-second window (its own limit, else the
service default ``VLP_RATE_LIMIT_PER_MINUTE``; 0 means no default limit). A request over the budget is
refused with :class:`~app.errors.TooManyRequests` (429) whose ``Retry-After`` is the time left in the
window. A fixed window is the simplest counter several workers can share with one Redis ``INCR``; its
known cost is that a client may spend up to two budgets across a window boundary.

* :class:`LocalRateLimiter` — the embedded default: counters in this process (one worker).
* :class:`RedisRateLimiter` — counters in Redis (``INCR`` + ``EXPIRE`` on ``vlp:rate:<key id>:<window>``),
  so N workers or replicas share one budget per key. When Redis does not answer, requests are let
  through (and the failure logged): a limiter outage must not take the API down with it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from app.errors import TooManyRequests
from app.services.api_keys import KeyGrant

logger = logging.getLogger("app.rate_limits")

WINDOW_S = 60


class RateLimiter:
    """Check a key's budget; subclasses count (module docstring)."""

    def __init__(self, default_per_minute: int, *, clock: Callable[[], float] = time.time) -> None:
        if default_per_minute < 0:
            raise ValueError("the default rate limit must be ≥ 0 (0: no default limit)")
        self.default_per_minute = default_per_minute
        self._clock = clock

    def limit_of(self, grant: KeyGrant) -> int:
        """The key's budget per window (0: unlimited)."""
        return grant.rate_limit_per_minute or self.default_per_minute

    async def check(self, grant: KeyGrant) -> None:
        """Count one request of ``grant``'s key; TooManyRequests when it is over its budget."""
        limit = self.limit_of(grant)
        if limit <= 0:
            return
        now = self._clock()
        window = int(now // WINDOW_S)
        count = await self._count(grant.id, window)
        if count is not None and count > limit:
            retry_after_s = max(1, math.ceil((window + 1) * WINDOW_S - now))
            raise TooManyRequests(
                f"API key {grant.id} is limited to {limit} requests per minute; retry in {retry_after_s} s",
                retry_after_s=retry_after_s,
                limit_per_minute=limit,
            )

    async def _count(self, key_id: int, window: int) -> int | None:
        raise NotImplementedError

    async def start(self) -> None:
        return None

    async def close(self) -> None:
        return None


class LocalRateLimiter(RateLimiter):
    """Counters in this process: correct for one worker (``vlp serve`` without Redis)."""

    def __init__(self, default_per_minute: int, *, clock: Callable[[], float] = time.time) -> None:
        super().__init__(default_per_minute, clock=clock)
        self._counts: dict[int, tuple[int, int]] = {}
        self._lock = threading.Lock()

    async def _count(self, key_id: int, window: int) -> int | None:
        with self._lock:
            seen_window, count = self._counts.get(key_id, (window, 0))
            count = count + 1 if seen_window == window else 1
            self._counts[key_id] = (window, count)
            if len(self._counts) > 100_000:  # forget keys of past windows
                self._counts = {k: v for k, v in self._counts.items() if v[0] == window}
            return count


class RedisRateLimiter(RateLimiter):
    """Counters in Redis, shared by every worker and replica."""

    def __init__(self, url: str, default_per_minute: int, *, clock: Callable[[], float] = time.time) -> None:
        super().__init__(default_per_minute, clock=clock)
        self.url = url
        self._client: Any = None

    async def start(self) -> None:
        import redis.asyncio as aioredis

        self._client = aioredis.from_url(self.url, socket_timeout=0.5, socket_connect_timeout=0.5)

    async def close(self) -> None:
        if self._client is not None:
            await self._client.aclose()

    async def _count(self, key_id: int, window: int) -> int | None:
        name = f"vlp:rate:{key_id}:{window}"
        try:
            async with self._client.pipeline(transaction=True) as pipe:
                pipe.incr(name)
                pipe.expire(name, 2 * WINDOW_S)
                count, _ = await pipe.execute()
        except Exception as error:  # noqa: BLE001 -- fail open (module docstring)
            logger.warning(
                "rate limiter: redis did not answer; request let through", extra={"error": str(error)}
            )
            return None
        return int(count)


def make_rate_limiter(url: str, default_per_minute: int) -> RateLimiter:
    """Redis counters for a ``redis://`` URL (the broker's), else counters in this process."""
    if url.startswith(("redis://", "rediss://", "unix://")):
        return RedisRateLimiter(url, default_per_minute)
    return LocalRateLimiter(default_per_minute)
