"""Provisioning jobs against emulated controllers on 127.0.0.1: every outcome checked against what each
controller *holds*, never against the job's own record."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.errors import InvalidInput
from app.persistence.models import Controller, ControllerLease, Led, ProvisioningJob, Venue
from app.persistence.session import make_session_factory, session_scope
from app.provisioning.emulator import EmulatedController, Faults, TcpEndpoint
from app.provisioning.protocol import ChannelConfig, config_for_beacon
from app.services import provisioning
from tests.helpers.database import Database

CHANNELS = 8


@dataclass
class Rig:
    factory: sessionmaker[Session]
    settings: Settings
    venue_id: int
    emulators: list[EmulatedController]
    controller_ids: list[int]
    #: led id -> (emulator index, channel, target configuration)
    wiring: dict[int, tuple[int, int, ChannelConfig]]

    def runner(self, **settings: object) -> provisioning.ProvisioningRunner:
        return provisioning.ProvisioningRunner(self.factory, self.settings.model_copy(update=settings))

    def job(self, led_ids: list[int] | None = None) -> int:
        with session_scope(self.factory) as session:
            return provisioning.create_job(session, self.venue_id, led_ids).id

    def items(self, job_id: int) -> dict[int, tuple[str, str | None, int, bool]]:
        """led id -> (status, reason, attempts, already_held)."""
        with session_scope(self.factory) as session:
            job = provisioning.get_job(session, self.venue_id, job_id)
            return {i.led_id: (i.status, i.reason, i.attempts, i.already_held) for i in job.items}  # type: ignore[misc]

    def status(self, job_id: int) -> tuple[str, str | None, int]:
        with session_scope(self.factory) as session:
            job = provisioning.get_job(session, self.venue_id, job_id)
            return job.status, job.detail, job.resumed_count

    def holds(self, led_id: int) -> bool:
        index, channel, target = self.wiring[led_id]
        emulator = self.emulators[index]
        return emulator.persisted(channel) == target and emulator.playing(channel) == target


def _target(k: int) -> tuple[str, int, int | None]:
    return ("manchester_ext", 500 + k, None) if k % 2 else ("tone", 1200 + 100 * k, k)


@pytest.fixture
def make_rig(database: Database) -> Iterator[object]:
    endpoints: list[TcpEndpoint] = []

    def build(faults: list[Faults], leds_per_controller: int = 6, addresses: list[str] | None = None) -> Rig:
        emulators = [EmulatedController(CHANNELS, seed=100 + i, faults=f) for i, f in enumerate(faults)]
        for emulator in emulators:
            endpoints.append(TcpEndpoint(emulator).start())
        factory = make_session_factory(database.engine)
        wiring: dict[int, tuple[int, int, ChannelConfig]] = {}
        with session_scope(factory) as session:
            venue = Venue(name="hall", description="", size_x_m=20, size_y_m=20, size_z_m=4, y_axis_azimuth_deg=0,
                          default_beacon_scheme="manchester_ext", map_version=1)  # fmt: skip
            session.add(venue)
            session.flush()
            wired = addresses or [e.address for e in endpoints[-len(emulators) :]]
            controllers = [Controller(name=f"box {i}", address=a, settings={}) for i, a in enumerate(wired)]
            session.add_all(controllers)
            session.flush()
            k = 0
            for index, controller in enumerate(controllers):
                for channel in range(leds_per_controller):
                    scheme, value, cdma = _target(k)
                    led = Led(venue_id=venue.id, label=f"L{k}", x_m=1 + k % 10, y_m=1 + k // 10, z_m=3.5,
                              diameter_m=0.15, beacon_scheme=scheme, beacon_value=value, cdma_code_index=cdma,
                              controller_id=controller.id, channel=channel)  # fmt: skip
                    session.add(led)
                    session.flush()
                    wiring[led.id] = (index, channel, config_for_beacon(scheme, value, cdma))
                    k += 1
            session.commit()
            ids = (venue.id, [c.id for c in controllers])
        settings = Settings(database_url=database.url, controller_tcp_allow=["127.0.0.1:1024-65535"],
                            controller_reply_timeout_s=0.1, controller_attempts=6, provisioning_lease_s=0.6)  # fmt: skip
        return Rig(factory, settings, ids[0], emulators, ids[1], wiring)

    yield build
    for endpoint in endpoints:
        endpoint.stop()


def test_with_5_percent_loss_every_led_ends_verified_and_held(make_rig) -> None:
    loss = Faults(drop_request=0.05, drop_reply=0.05)
    rig: Rig = make_rig([loss, loss, loss])
    runner = rig.runner()
    job_id = rig.job()
    runner.run(job_id)
    items = rig.items(job_id)
    assert rig.status(job_id)[0] == "succeeded"
    assert {status for status, *_ in items.values()} == {"done"}
    assert all(rig.holds(led_id) for led_id in items)
    assert sum(e.counts.dropped_requests + e.counts.dropped_replies for e in rig.emulators) > 0
    assert runner.link_totals.retries > 0
    with session_scope(rig.factory) as session:
        assert session.scalars(select(ControllerLease)).all() == []  # every lease released


def test_re_running_a_job_writes_nothing_and_confirms_everything(make_rig) -> None:
    rig: Rig = make_rig([Faults(), Faults()])
    runner = rig.runner()
    runner.run(rig.job())
    seen_before = [e.requests_seen for e in rig.emulators]
    again = rig.job()
    runner.run(again)
    items = rig.items(again)
    assert all(status == "done" and attempts == 0 and held for status, _, attempts, held in items.values())
    # only IDENTIFY and one READ per channel went out: no SET, no COMMIT
    sent = [e.requests_seen - before for e, before in zip(rig.emulators, seen_before, strict=True)]
    assert sent == [1 + 6, 1 + 6]


def test_a_subset_job_touches_only_the_chosen_leds(make_rig) -> None:
    rig: Rig = make_rig([Faults()])
    chosen = sorted(rig.wiring)[:2]
    job_id = rig.job(chosen)
    rig.runner().run(job_id)
    assert set(rig.items(job_id)) == set(chosen)
    assert [rig.holds(led) for led in sorted(rig.wiring)] == [True, True, False, False, False, False]


def test_a_controller_that_acknowledges_without_applying_gets_no_done(make_rig) -> None:
    rig: Rig = make_rig([Faults(ack_without_apply=1.0), Faults()])
    job_id = rig.job()
    rig.runner().run(job_id)
    items = rig.items(job_id)
    status, detail, _ = rig.status(job_id)
    assert status == "failed" and "6 of 12 LED(s) failed" in (detail or "")
    for led_id, (item_status, reason, attempts, _) in items.items():
        index = rig.wiring[led_id][0]
        if index == 0:  # the liar: every LED failed, with what it read back, after every round
            assert (
                item_status == "failed" and "not confirmed after 3 rounds" in (reason or "") and attempts == 3
            )
            assert not rig.holds(led_id)
        else:
            assert item_status == "done" and rig.holds(led_id)


def test_reboots_losing_uncommitted_state_are_repaired_and_never_reported_done(make_rig) -> None:
    # a reboot every ~20 frames: sets made before it are lost unless committed, and the confirming read
    # after the commit sees it; such LEDs go round again
    rig: Rig = make_rig([Faults(reboot=0.05), Faults(reboot=0.05)])
    job_id = rig.job()
    rig.runner(controller_attempts=10).run(job_id)
    items = rig.items(job_id)
    assert sum(e.counts.reboots for e in rig.emulators) >= 1
    # the contract: whatever the job says done, the controller holds; whatever failed says why
    assert all(rig.holds(led) for led, (status, *_) in items.items() if status == "done")
    assert all(
        "not confirmed" in (reason or "") for status, reason, *_ in items.values() if status == "failed"
    )
    # and repair happened: LEDs written more than once ended done
    assert any(status == "done" and attempts >= 2 for status, _, attempts, _ in items.values())


def test_an_unreachable_controller_fails_its_leds_with_the_reason_and_claims_nothing(make_rig) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        dead = f"socket://127.0.0.1:{probe.getsockname()[1]}"  # bound, not listening: refused
        rig: Rig = make_rig([Faults(), Faults()], addresses=None)
        with session_scope(rig.factory) as session:
            session.get(Controller, rig.controller_ids[1]).address = dead  # type: ignore[union-attr]
            session.commit()
        job_id = rig.job()
        rig.runner(controller_attempts=2).run(job_id)
    items = rig.items(job_id)
    for led_id, (status, reason, _, _) in items.items():
        if rig.wiring[led_id][0] == 1:
            assert (
                status == "failed" and "identify failed" in (reason or "") and "cannot open" in (reason or "")
            )
        else:
            assert status == "done" and rig.holds(led_id)
    assert rig.status(job_id)[0] == "failed"


def test_an_address_the_configuration_refuses_is_never_opened(make_rig) -> None:
    rig: Rig = make_rig([Faults()])
    with session_scope(rig.factory) as session:
        # stored behind the API's back (an older allowlist): the runner checks again before opening
        session.get(Controller, rig.controller_ids[0]).address = "socket://127.0.0.1:6379"  # type: ignore[union-attr]
        session.commit()
    job_id = rig.job()
    rig.runner(controller_tcp_allow=["127.0.0.1:4001"]).run(job_id)
    reasons = {reason for _, reason, _, _ in rig.items(job_id).values()}
    assert len(reasons) == 1 and "allowlist" in reasons.pop()  # type: ignore[operator]


def test_leds_without_wiring_or_a_missing_channel_are_reported_not_pushed(make_rig) -> None:
    rig: Rig = make_rig([Faults()], leds_per_controller=3)
    first, second, third = sorted(rig.wiring)
    with session_scope(rig.factory) as session:
        session.get(Led, first).controller_id = None  # type: ignore[union-attr]
        session.get(Led, second).channel = CHANNELS + 4  # type: ignore[union-attr]
        session.commit()
    job_id = rig.job()
    rig.runner().run(job_id)
    items = rig.items(job_id)
    assert items[first][0] == "skipped" and "no controller" in (items[first][1] or "")
    assert items[second][0] == "failed" and f"channel {CHANNELS + 4} does not exist" in (
        items[second][1] or ""
    )
    assert items[third][0] == "done" and rig.holds(third)


def test_a_job_naming_another_venues_led_is_refused(make_rig) -> None:
    rig: Rig = make_rig([Faults()])
    with session_scope(rig.factory) as session, pytest.raises(InvalidInput, match="999999"):
        provisioning.create_job(session, rig.venue_id, [min(rig.wiring), 999999])


def test_an_interrupted_job_resumes_from_each_controllers_true_state(make_rig) -> None:
    slow = Faults(delay=1.0, delay_s=0.01)  # every reply 10 ms late: the job takes long enough to interrupt
    rig: Rig = make_rig([slow, slow])
    first = rig.runner()
    job_id = rig.job()
    worker = threading.Thread(target=first.run, args=(job_id,))
    worker.start()
    time.sleep(0.25)
    first.abandon()  # the worker dies: nothing more is written, no lease is released
    worker.join()
    status, _, _ = rig.status(job_id)
    items = rig.items(job_id)
    assert status == "running" and any(s == "pending" for s, *_ in items.values())
    # what it recorded before dying is true
    assert all(rig.holds(led) for led, (s, *_) in items.items() if s == "done")
    second = rig.runner()
    assert job_id not in second.resumable_jobs()  # the dead worker's lease still holds …
    time.sleep(rig.settings.provisioning_lease_s + 0.1)
    assert job_id in second.resumable_jobs()  # … until it lapses
    second.run(job_id)
    status, detail, resumed = rig.status(job_id)
    assert status == "succeeded" and resumed == 1 and "resumed" in (detail or "")
    assert all(rig.holds(led) for led in rig.wiring)


def test_concurrent_jobs_on_one_controller_are_serialised(make_rig) -> None:
    # the emulator serves one connection at a time (like a serial line): a second run talking to it at
    # the same time would time out; the controller lease makes it wait instead
    rig: Rig = make_rig([Faults(delay=1.0, delay_s=0.005)])
    jobs = [rig.job(), rig.job()]
    runners = [rig.runner(), rig.runner()]
    threads = [threading.Thread(target=r.run, args=(j,)) for r, j in zip(runners, jobs, strict=True)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert [rig.status(j)[0] for j in jobs] == ["succeeded", "succeeded"]
    assert all(rig.holds(led) for led in rig.wiring)
    with session_scope(rig.factory) as session:
        assert session.scalars(select(ProvisioningJob.status)).all() == ["succeeded", "succeeded"]
