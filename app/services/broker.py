"""Fan-out of location updates to watchers: an in-process broker (the embedded default) and Redis pub/sub.

Every fix (REST or stream) becomes one **location update** (an omlox-style ``Location`` with the tracked
state; :mod:`app.services.tracking`) published on its venue's topic ``location_updates:<venue_id>``.
Watchers (WebSocket subscriptions, SSE streams) hold a :class:`Subscription`: a **bounded queue per
watcher** that drops its *oldest* message when full and counts the drops, so a watcher that stops reading
costs the producers nothing and learns how much it missed (``dropped`` in every message it then gets).

* :class:`InProcessBroker` — one process: publish puts into every matching subscription's queue (from
  any thread: route handlers run in the thread pool, so delivery is handed to the event loop with
  ``call_soon_threadsafe``); the last :data:`HISTORY_PER_DEVICE` updates per device are kept for
  ``GET /devices`` and late dashboards.
* :class:`RedisBroker` — several workers or replicas: publish is a Redis ``PUBLISH`` plus an ``XADD`` to a
  capped stream per venue (recent history shared by every worker); each worker runs one pub/sub reader
  that delivers into its local subscriptions exactly as the in-process broker does.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import socket
import threading
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

logger = logging.getLogger("app.broker")

#: updates kept per device for ``GET /devices`` and late dashboards
HISTORY_PER_DEVICE = 50
#: a watcher's queue holds this many updates before the oldest is dropped
DEFAULT_QUEUE_SIZE = 256
#: Redis stream length per venue (approximate, MAXLEN ~)
REDIS_STREAM_MAXLEN = 5000


#: the channel of control messages between workers (e.g. "forget this revoked API key")
CONTROL_CHANNEL = "vlp:control"


def venue_topic(venue_id: int) -> str:
    """The topic of a venue's location updates."""
    return f"location_updates:{venue_id}"


Filter = Callable[[dict[str, Any]], bool]


@dataclass(eq=False)
class Subscription:
    """One watcher: a topic, an optional filter, a bounded queue that drops the oldest, a drop count."""

    topic: str
    accept: Filter | None = None
    maxsize: int = DEFAULT_QUEUE_SIZE
    dropped: int = 0
    delivered: int = 0
    queue: collections.deque[dict[str, Any]] = field(default_factory=collections.deque)
    _ready: asyncio.Event = field(default_factory=asyncio.Event)

    def offer(self, message: dict[str, Any]) -> None:
        """Deliver one message (event-loop thread only): drop the oldest if the queue is full."""
        if self.accept is not None and not self.accept(message):
            return
        if len(self.queue) >= self.maxsize:
            self.queue.popleft()
            self.dropped += 1
        self.queue.append(message)
        self.delivered += 1
        self._ready.set()

    async def get(self, timeout_s: float | None = None) -> dict[str, Any] | None:
        """The next message, or None after ``timeout_s`` without one."""
        while not self.queue:
            self._ready.clear()
            try:
                await asyncio.wait_for(self._ready.wait(), timeout_s)
            except TimeoutError:
                return None
        return self.queue.popleft()

    async def get_batch(self, limit: int) -> list[dict[str, Any]]:
        """The next message and every message already queued behind it, at most ``limit`` (oldest first).

        A watcher that keeps up gets one update per batch; one that falls behind catches up in fewer,
        larger messages instead of paying a send per update.
        """
        first = await self.get()
        batch = [] if first is None else [first]
        while self.queue and len(batch) < limit:
            batch.append(self.queue.popleft())
        return batch


class Broker:
    """Publish location updates, subscribe to a venue's, read recent history (module docstring)."""

    def __init__(self) -> None:
        self._subscriptions: dict[str, set[Subscription]] = collections.defaultdict(set)
        self._history: dict[tuple[int, str], collections.deque[dict[str, Any]]] = {}
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._control_listeners: list[Callable[[dict[str, Any]], None]] = []
        self.published = 0

    # --- lifecycle -------------------------------------------------------------------------------------
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()

    async def close(self) -> None:
        self._loop = None

    # --- subscribing ------------------------------------------------------------------------------------
    def subscribe(
        self, topic: str, accept: Filter | None = None, maxsize: int = DEFAULT_QUEUE_SIZE
    ) -> Subscription:
        subscription = Subscription(topic, accept, maxsize)
        with self._lock:
            self._subscriptions[topic].add(subscription)
        return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        with self._lock:
            self._subscriptions[subscription.topic].discard(subscription)

    @property
    def dropped_total(self) -> int:
        """Messages dropped by all current subscriptions (slow watchers)."""
        with self._lock:
            return sum(s.dropped for subs in self._subscriptions.values() for s in subs)

    # --- publishing --------------------------------------------------------------------------------------
    def publish(self, venue_id: int, message: dict[str, Any]) -> None:
        """Publish one update from any thread (a route handler in the pool, or the event loop)."""
        self._remember(venue_id, message)
        self.published += 1
        self._transport(venue_topic(venue_id), message)

    def _transport(self, topic: str, message: dict[str, Any]) -> None:
        self._deliver_soon(topic, message)

    def _deliver_soon(self, topic: str, message: dict[str, Any]) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._deliver(topic, message)
        else:
            loop.call_soon_threadsafe(self._deliver, topic, message)

    def _deliver(self, topic: str, message: dict[str, Any]) -> None:
        with self._lock:
            targets = list(self._subscriptions.get(topic, ()))
        for subscription in targets:
            subscription.offer(message)

    # --- control messages between workers ---------------------------------------------------------------
    def add_control_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call ``listener`` with every control message (from this worker or, through Redis, any other)."""
        self._control_listeners.append(listener)

    def publish_control(self, message: dict[str, Any]) -> None:
        """Send a control message to every worker (from any thread).

        This worker's listeners have it before the call returns; the others get it through the transport
        (a Redis worker also hears its own message back: listeners must be idempotent, as evictions are).
        """
        self._dispatch_control(message)
        self._control_transport(message)

    def _control_transport(self, message: dict[str, Any]) -> None:
        """Carry a control message to the other workers (none in one process)."""

    def _dispatch_control(self, message: dict[str, Any]) -> None:
        for listener in list(self._control_listeners):
            try:
                listener(message)
            except Exception:  # a listener's bug must not stop the others or the reader
                logger.exception("control listener failed", extra={"kind": message.get("kind")})

    # --- history -----------------------------------------------------------------------------------------
    def _remember(self, venue_id: int, message: dict[str, Any]) -> None:
        device = str(message.get("provider_id") or "")
        with self._lock:
            history = self._history.setdefault(
                (venue_id, device), collections.deque(maxlen=HISTORY_PER_DEVICE)
            )
            history.append(message)

    def devices(self, venue_id: int) -> dict[str, list[dict[str, Any]]]:
        """Recent updates per device of a venue (oldest first), as this process saw them."""
        with self._lock:
            return {d: list(h) for (v, d), h in self._history.items() if v == venue_id}


class InProcessBroker(Broker):
    """The embedded default: everything stays in this process."""


class RedisBroker(Broker):
    """Redis pub/sub between workers, a capped Redis stream per venue for recent history."""

    def __init__(self, url: str) -> None:
        super().__init__()
        self.url = url
        self._client: Any = None
        self._sync: Any = None
        self._reader: asyncio.Task[None] | None = None
        self._pubsub: Any = None

    async def start(self) -> None:
        import redis
        import redis.asyncio as aioredis

        await super().start()
        self._client = aioredis.from_url(self.url, decode_responses=True)
        self._sync = redis.Redis.from_url(self.url, decode_responses=True, socket_timeout=2.0)
        await self._client.ping()
        self._pubsub = self._client.pubsub()
        await self._pubsub.psubscribe("location_updates:*")
        await self._pubsub.subscribe(CONTROL_CHANNEL)
        self._reader = asyncio.create_task(self._read())

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):  # shutting down: the reader's end
                await self._reader
        if self._pubsub is not None:
            await self._pubsub.aclose()
        if self._client is not None:
            await self._client.aclose()
        if self._sync is not None:
            self._sync.close()
        await super().close()

    def _transport(self, topic: str, message: dict[str, Any]) -> None:
        payload = json.dumps(message)
        try:
            self._sync.publish(topic, payload)
            self._sync.xadd(f"history:{topic}", {"m": payload}, maxlen=REDIS_STREAM_MAXLEN, approximate=True)
        except Exception as error:  # noqa: BLE001 -- a broker outage must not fail the fix
            logger.warning("redis publish failed", extra={"error": str(error)})

    def _control_transport(self, message: dict[str, Any]) -> None:
        try:
            self._sync.publish(CONTROL_CHANNEL, json.dumps(message))
        except Exception as error:  # noqa: BLE001 -- other workers fall back on their cache TTL
            logger.warning("redis control publish failed", extra={"error": str(error)})

    async def _read(self) -> None:
        async for item in self._pubsub.listen():
            kind = item.get("type")
            if kind not in ("pmessage", "message"):
                continue
            try:
                message = json.loads(item["data"])
            except (TypeError, ValueError):
                continue
            if kind == "message" and item.get("channel") == CONTROL_CHANNEL:
                if isinstance(message, dict):
                    self._dispatch_control(message)
                continue
            self._deliver(str(item["channel"]), message)

    def devices(self, venue_id: int) -> dict[str, list[dict[str, Any]]]:
        """Recent updates per device from the venue's shared Redis stream (every worker's)."""
        out: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
        entries = self._sync.xrevrange(f"history:{venue_topic(venue_id)}", count=REDIS_STREAM_MAXLEN)
        for _, fields in reversed(entries):
            message = json.loads(fields["m"])
            device = str(message.get("provider_id") or "")
            out[device].append(message)
        return {d: h[-HISTORY_PER_DEVICE:] for d, h in out.items()}


#: the Redis this machine kind runs beside the service (tests and benchmarks use it when it answers)
LOCAL_REDIS_URL = "redis://127.0.0.1:6379/0"


def redis_answers(url: str = LOCAL_REDIS_URL, timeout_s: float = 0.5) -> bool:
    """Whether a TCP connection to the host and port of a ``redis://`` URL opens within ``timeout_s``."""
    parsed = urllib.parse.urlsplit(url)
    try:
        with socket.create_connection(
            (parsed.hostname or "127.0.0.1", parsed.port or 6379), timeout=timeout_s
        ):
            return True
    except OSError:
        return False


def make_broker(url: str) -> Broker:
    """``memory://`` (default) or ``redis://host:port/db``."""
    if url.startswith("memory:"):
        return InProcessBroker()
    if url.startswith(("redis://", "rediss://", "unix://")):
        return RedisBroker(url)
    raise ValueError(f"unknown broker URL {url!r}: use memory:// or redis://host:port/db")
