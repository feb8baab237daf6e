"""The embedded broker's watcher queues: bounded, drop-oldest, counted, batched, filtered, thread-safe publish."""

from __future__ import annotations

import asyncio
import threading

from app.services.broker import Broker, Subscription, venue_topic


def _update(n: int, device: str = "cart") -> dict[str, object]:
    return {"provider_id": device, "n": n}


def test_a_full_queue_drops_its_oldest_and_counts_it() -> None:
    async def scenario() -> None:
        subscription = Subscription("venue:1", maxsize=3)
        for n in range(5):
            subscription.offer(_update(n))
        assert subscription.dropped == 2 and subscription.delivered == 5
        # the newest three remain, oldest first: a slow watcher loses the past, never the present
        assert [m["n"] for m in await subscription.get_batch(10)] == [2, 3, 4]

    asyncio.run(scenario())


def test_a_batch_holds_what_is_queued_up_to_its_limit_in_order() -> None:
    async def scenario() -> None:
        subscription = Subscription("venue:1", maxsize=100)
        for n in range(7):
            subscription.offer(_update(n))
        assert [m["n"] for m in await subscription.get_batch(4)] == [0, 1, 2, 3]
        assert [m["n"] for m in await subscription.get_batch(4)] == [4, 5, 6]
        # nothing queued: the batch waits for the next update and returns it alone
        later = asyncio.get_running_loop().call_later(0.05, subscription.offer, _update(7))
        assert [m["n"] for m in await subscription.get_batch(4)] == [7]
        later.cancel()

    asyncio.run(scenario())


def test_a_filter_keeps_other_devices_out_of_the_queue() -> None:
    subscription = Subscription("venue:1", accept=lambda m: m["provider_id"] == "robot-2")
    subscription.offer(_update(0, "cart"))
    subscription.offer(_update(1, "robot-2"))
    assert [m["n"] for m in subscription.queue] == [1] and subscription.dropped == 0


def test_updates_published_from_worker_threads_reach_the_watcher_in_order() -> None:
    async def scenario() -> list[int]:
        broker = Broker()
        await broker.start()
        subscription = broker.subscribe(venue_topic(4), maxsize=1000)

        def producer() -> None:  # as a route handler does, from the thread pool
            for n in range(200):
                broker.publish(4, _update(n))

        thread = threading.Thread(target=producer)
        thread.start()
        received: list[int] = []
        while len(received) < 200:
            received += [int(m["n"]) for m in await subscription.get_batch(50)]  # type: ignore[call-overload]
        thread.join()
        await broker.close()
        return received

    assert asyncio.run(scenario()) == list(range(200))
