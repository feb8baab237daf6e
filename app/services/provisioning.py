"""Provisioning jobs: push a venue's LED map to its transmitter controllers and record what each confirmed.

A job copies, at creation, what every chosen LED should play (its beacon's channel configuration, its
CDMA code) into one item per LED. A :class:`ProvisioningRunner` then works each controller's items on
a worker thread:

1. claim the controller's lease (one run per controller at a time, across jobs, workers and replicas);
2. identify it (channel count) and read every channel back; a channel that already plays the
   configuration, committed, is ``done`` without a write (re-running a job is idempotent);
3. otherwise SET it and read it back: the configuration *and* the CRC of the waveform the controller
   plays must match what the map's beacon encodes;
4. COMMIT (every :data:`COMMIT_BATCH` channels), then read every verified channel again: only a channel
   that reads back the configuration, committed, becomes ``done`` (recorded after each batch). A channel that lost its value (a reboot between set and commit, a
   controller that acknowledged without applying) goes round again, at most :data:`ROUNDS` times,
   and otherwise ends ``failed`` with what it last read.

Nothing is marked done that the controller did not confirm. A worker that dies mid-job leaves its
items ``pending`` (or done, where confirmed); its leases lapse after ``lease_s`` and any runner's sweep
resumes the job, re-reading each channel's true state from its controller.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import delete, func, insert, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.errors import ControllerFault, ControllerTimedOut, InvalidInput
from app.persistence.base import utc_now
from app.persistence.models import Controller, ControllerLease, Led, ProvisioningItem, ProvisioningJob
from app.persistence.queries import ResultPage, get_or_404, not_found
from app.persistence.session import session_scope
from app.provisioning.addresses import AddressNotAllowed, AddressPolicy
from app.provisioning.link import (
    ControllerError,
    ControllerLink,
    ControllerRejected,
    ControllerTimeout,
    LinkStats,
    PortOpener,
    open_with_pyserial,
)
from app.provisioning.protocol import (
    ChannelConfig,
    ChannelReadback,
    Identity,
    config_for_beacon,
    waveform_crc,
)
from app.services.venues import get_venue

logger = logging.getLogger("app.provisioning")

#: set → verify → commit → confirm rounds per LED before it is reported failed
ROUNDS = 3
#: channels set and verified per COMMIT: a reboot before a commit loses at most this many channels'
#: work, and confirmed LEDs are recorded after each batch (a job killed mid-way keeps them)
COMMIT_BATCH = 8
#: most LED ids one job request may name
MAX_REQUESTED_LEDS = 10_000
#: how long a controller's run waits for another run's lease on it before its LEDs fail (s)
LEASE_WAIT_S = 600.0


def address_policy(settings: Settings) -> AddressPolicy:
    """The controller-address allowlist of these settings (``VLP_CONTROLLER_*``)."""
    return AddressPolicy.from_strings(
        settings.controller_serial_patterns, settings.controller_tcp_allow, settings.controller_allow_loop
    )


def check_address(settings: Settings, address: str) -> None:
    """InvalidInput (422) when this server would refuse to open ``address``."""
    try:
        address_policy(settings).check(address)
    except AddressNotAllowed as error:
        raise InvalidInput(str(error), field="address") from None


# --- identify ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IdentifyResult:
    controller_id: int
    address: str
    identity: Identity
    round_trip_ms: float


def identify_controller(
    factory: sessionmaker[Session],
    settings: Settings,
    controller_id: int,
    *,
    opener: PortOpener | None = None,
) -> IdentifyResult:
    """Ask a registered controller who it is (model, firmware, channel count). Blocking: run in a thread."""
    with session_scope(factory) as session:
        controller = get_or_404(session, Controller, controller_id)
        address, transport = controller.address, dict(controller.settings)
    started = time.perf_counter()
    try:
        link = link_for(settings, address, transport, opener)
    except AddressNotAllowed as error:
        raise ControllerFault(f"the stored address is refused: {error}", address=address) from None
    with contextlib.closing(link):
        identity = _link_call(link.identify)  # the request opens the link (connection errors included)
    return IdentifyResult(controller_id, address, identity, (time.perf_counter() - started) * 1e3)


def link_for(
    settings: Settings, address: str, transport: dict[str, Any], opener: PortOpener | None = None
) -> ControllerLink:
    """A link to one controller with this server's allowlist, timeouts and attempts.

    Raises :class:`AddressNotAllowed` when the allowlist refuses ``address`` (nothing is opened).
    """
    return ControllerLink(
        address,
        address_policy(settings),
        settings=transport,
        reply_timeout_s=settings.controller_reply_timeout_s,
        attempts=settings.controller_attempts,
        opener=opener or open_with_pyserial,
    )


def _link_call(call: Callable[[], Any]) -> Any:
    try:
        return call()
    except ControllerTimeout as error:
        raise ControllerTimedOut(str(error)) from None
    except ControllerError as error:
        raise ControllerFault(str(error)) from None


# --- jobs: creation and reading ------------------------------------------------------------------


def create_job(session: Session, venue_id: int, led_ids: Sequence[int] | None) -> ProvisioningJob:
    """Record a job (status ``queued``) with one item per chosen LED of the venue, and commit it.

    Raises InvalidInput for an LED id that is not one of the venue's. An LED without a controller and
    channel, or with nothing to play (no beacon, no CDMA code), gets a ``skipped`` item saying so.
    """
    venue = get_venue(session, venue_id)
    query = select(Led).where(Led.venue_id == venue_id).order_by(Led.id)
    if led_ids is not None:
        wanted = list(dict.fromkeys(led_ids))
        if len(wanted) > MAX_REQUESTED_LEDS:
            raise InvalidInput(f"at most {MAX_REQUESTED_LEDS} LED ids per job")
        query = query.where(Led.id.in_(wanted))
    leds = list(session.scalars(query))
    if led_ids is not None:
        missing = sorted(set(led_ids) - {led.id for led in leds})
        if missing:
            raise InvalidInput(
                f"LED(s) {', '.join(map(str, missing[:20]))} are not LEDs of venue {venue_id}",
                led_ids=missing[:20],
            )
    job = ProvisioningJob(
        venue_id=venue_id,
        status="queued",
        requested_led_ids=None if led_ids is None else [led.id for led in leds],
        map_version=venue.map_version,
        resumed_count=0,
    )
    session.add(job)
    for led in leds:
        item = ProvisioningItem(
            led_id=led.id, led_label=led.label, controller_id=led.controller_id, channel=led.channel,
            beacon_scheme=led.beacon_scheme, beacon_value=led.beacon_value,
            cdma_code_index=led.cdma_code_index, status="pending", attempts=0, already_held=False,
        )  # fmt: skip
        if led.controller_id is None or led.channel is None:
            item.status, item.reason = (
                "skipped",
                "the LED has no controller and channel (PATCH controller_id, channel)",
            )
        elif led.beacon_scheme is None and led.cdma_code_index is None:
            item.status, item.reason = "skipped", "the LED has neither a beacon nor a CDMA code to play"
        else:
            item.slot_time_ns = _target(item).slot_time_ns
        job.items.append(item)
    session.commit()
    return job


def get_job(session: Session, venue_id: int, job_id: int) -> ProvisioningJob:
    job = session.get(ProvisioningJob, job_id, populate_existing=True)
    if job is None or job.venue_id != venue_id:
        raise not_found(ProvisioningJob, job_id, what="provisioning job", venue_id=venue_id)
    return job


def list_jobs(session: Session, venue_id: int, *, limit: int, offset: int) -> ResultPage[ProvisioningJob]:
    get_venue(session, venue_id)
    where = ProvisioningJob.venue_id == venue_id
    total = session.scalar(select(func.count(ProvisioningJob.id)).where(where)) or 0
    rows = session.scalars(
        select(ProvisioningJob).where(where).order_by(ProvisioningJob.id.desc()).limit(limit).offset(offset)
    )
    return ResultPage(items=list(rows), total=total, limit=limit, offset=offset)


def _target(item: ProvisioningItem) -> ChannelConfig:
    return config_for_beacon(item.beacon_scheme, item.beacon_value, item.cdma_code_index)


# --- running -------------------------------------------------------------------------------------


@dataclass
class _Outcome:
    """What one controller run learned about one item (written to the database per round)."""

    item_id: int
    status: str = "pending"
    reason: str | None = None
    attempts: int = 0
    already_held: bool = False


@dataclass
class ProvisioningRunner:
    """Runs jobs on worker threads; resumes jobs whose worker died (see the module docstring).

    ``opener`` opens a controller address (pyserial's ``serial_for_url`` by default; tests may wrap it).
    """

    factory: sessionmaker[Session]
    settings: Settings
    opener: PortOpener = open_with_pyserial
    max_controllers_in_parallel: int = 16
    worker_id: str = field(
        default_factory=lambda: f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
    )
    #: what every link of this runner did (requests, retries, reconnects, rejected frames), for benchmarks
    link_totals: LinkStats = field(init=False, default_factory=LinkStats)
    _executor: ThreadPoolExecutor = field(init=False)
    _running: dict[int, Future[None]] = field(init=False, default_factory=dict)
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)
    _stop: threading.Event = field(init=False, default_factory=threading.Event)
    _sweeper: threading.Thread | None = field(init=False, default=None)
    #: crash simulation for tests: when set, workers stop at their next step without writing anything
    _abandon: threading.Event = field(init=False, default_factory=threading.Event)

    def __post_init__(self) -> None:
        self._executor = ThreadPoolExecutor(max_workers=4, thread_name_prefix="provisioning-job")

    @property
    def lease_s(self) -> float:
        return self.settings.provisioning_lease_s

    # --- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the sweep that resumes interrupted jobs (now, then every lease period)."""
        self._sweeper = threading.Thread(target=self._sweep_loop, name="provisioning-sweep", daemon=True)
        self._sweeper.start()

    def shutdown(self, *, wait: bool = True) -> None:
        self._stop.set()
        self._executor.shutdown(wait=wait, cancel_futures=not wait)
        if self._sweeper is not None:
            self._sweeper.join(timeout=2)

    def abandon(self) -> None:
        """Stop every worker at its next step without writing or releasing anything (a simulated crash)."""
        self._abandon.set()
        self._stop.set()
        self._executor.shutdown(wait=True, cancel_futures=True)

    def submit(self, job_id: int) -> Future[None]:
        with self._lock:
            running = self._running.get(job_id)
            if running is not None and not running.done():
                return running
            future = self._executor.submit(self.run, job_id)
            self._running[job_id] = future
            return future

    def wait(self, job_id: int, timeout_s: float | None = None) -> None:
        with self._lock:
            future = self._running.get(job_id)
        if future is not None:
            future.result(timeout=timeout_s)

    def _sweep_loop(self) -> None:
        while not self._stop.is_set():
            try:
                for job_id in self.resumable_jobs():
                    self.submit(job_id)
            except Exception:  # the database may be down for a while: try again next period
                logger.exception("provisioning sweep failed")
            self._stop.wait(self.lease_s)

    def resumable_jobs(self) -> list[int]:
        """Jobs queued or running whose worker's claim lapsed (or that nobody claimed)."""
        now = utc_now()
        with session_scope(self.factory) as session:
            return list(
                session.scalars(
                    select(ProvisioningJob.id).where(
                        ProvisioningJob.status.in_(("queued", "running")),
                        or_(
                            ProvisioningJob.lease_expires_at.is_(None), ProvisioningJob.lease_expires_at < now
                        ),
                    )
                )
            )

    # --- one job --------------------------------------------------------------------------------

    def run(self, job_id: int) -> None:
        """Run (or resume) one job to its end on this thread; a no-op if another worker holds it."""
        if not self._claim_job(job_id):
            return
        renew = threading.Event()
        heartbeat = threading.Thread(target=self._heartbeat, args=(job_id, renew), daemon=True)
        heartbeat.start()
        try:
            groups = self._pending_items_by_controller(job_id)
            workers = min(max(1, len(groups)), self.max_controllers_in_parallel)
            with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"provision-{job_id}") as pool:
                futures = [
                    pool.submit(self._run_controller, job_id, controller_id, items)
                    for controller_id, items in groups.items()
                ]
                for future in futures:
                    future.result()
            if self._abandon.is_set():
                return
            self._finish(job_id)
        except _Abandoned:
            return
        except Exception as error:
            logger.exception("provisioning job %s failed", job_id)
            if not self._abandon.is_set():
                self._finish(job_id, crash=f"the job stopped on an internal error: {error!r}")
        finally:
            renew.set()
            heartbeat.join(timeout=2)

    def _claim_job(self, job_id: int) -> bool:
        now = utc_now()
        with session_scope(self.factory) as session:
            job = session.get(ProvisioningJob, job_id)
            if job is None or job.status not in ("queued", "running"):
                return False
            resumed = job.status == "running" and job.lease_owner != self.worker_id
            result = session.execute(
                update(ProvisioningJob)
                .where(
                    ProvisioningJob.id == job_id,
                    ProvisioningJob.status.in_(("queued", "running")),
                    or_(
                        ProvisioningJob.lease_owner.is_(None),
                        ProvisioningJob.lease_owner == self.worker_id,
                        ProvisioningJob.lease_expires_at < now,
                    ),
                )
                .values(
                    status="running",
                    lease_owner=self.worker_id,
                    lease_expires_at=now + timedelta(seconds=self.lease_s),
                    started_at=func.coalesce(ProvisioningJob.started_at, now),
                    resumed_count=ProvisioningJob.resumed_count + (1 if resumed else 0),
                    detail=(
                        "resumed after its worker stopped; each LED's state was read again from its controller"
                        if resumed
                        else ProvisioningJob.detail
                    ),
                )
            )
            session.commit()
            return bool(result.rowcount)  # type: ignore[attr-defined]

    def _heartbeat(self, job_id: int, stop: threading.Event) -> None:
        while not stop.wait(self.lease_s / 3):
            if self._abandon.is_set():
                return
            expires = utc_now() + timedelta(seconds=self.lease_s)
            try:
                with session_scope(self.factory) as session:
                    session.execute(
                        update(ProvisioningJob)
                        .where(ProvisioningJob.id == job_id, ProvisioningJob.lease_owner == self.worker_id)
                        .values(lease_expires_at=expires)
                    )
                    session.execute(
                        update(ControllerLease)
                        .where(ControllerLease.owner == self.worker_id, ControllerLease.job_id == job_id)
                        .values(expires_at=expires)
                    )
                    session.commit()
            except Exception:
                logger.exception("could not renew the leases of provisioning job %s", job_id)

    def _pending_items_by_controller(self, job_id: int) -> dict[int, list[tuple[int, int, ChannelConfig]]]:
        groups: dict[int, list[tuple[int, int, ChannelConfig]]] = defaultdict(list)
        orphans: list[_Outcome] = []
        with session_scope(self.factory) as session:
            items = session.scalars(
                select(ProvisioningItem).where(
                    ProvisioningItem.job_id == job_id, ProvisioningItem.status == "pending"
                )
            )
            for item in items:
                if item.controller_id is None or item.channel is None:
                    orphans.append(_Outcome(item.id, "failed", "the LED's controller was deleted"))
                    continue
                groups[item.controller_id].append((item.id, item.channel, _target(item)))
        self._write(orphans)
        return dict(groups)

    def _finish(self, job_id: int, crash: str | None = None) -> None:
        now = utc_now()
        with session_scope(self.factory) as session:
            job = session.get(ProvisioningJob, job_id)
            if job is None:
                return
            if crash is not None:
                # claim nothing: what was not confirmed stays unconfirmed, with the reason
                session.execute(
                    update(ProvisioningItem)
                    .where(ProvisioningItem.job_id == job_id, ProvisioningItem.status == "pending")
                    .values(status="failed", reason=crash)
                )
            counts = dict(
                session.execute(
                    select(ProvisioningItem.status, func.count())
                    .where(ProvisioningItem.job_id == job_id)
                    .group_by(ProvisioningItem.status)
                ).all()
            )
            failed = int(counts.get("failed", 0))
            job.status = "failed" if failed else "succeeded"
            if failed:
                total = sum(int(n) for n in counts.values())
                job.detail = "; ".join(
                    part for part in (job.detail, crash, f"{failed} of {total} LED(s) failed") if part
                )
            job.finished_at = now
            job.lease_owner = None
            job.lease_expires_at = None
            session.commit()

    # --- one controller -------------------------------------------------------------------------

    def _run_controller(
        self, job_id: int, controller_id: int, items: list[tuple[int, int, ChannelConfig]]
    ) -> None:
        outcomes = {item_id: _Outcome(item_id) for item_id, _, _ in items}
        try:
            if not self._claim_controller(job_id, controller_id):
                self._fail_all(
                    outcomes,
                    f"controller {controller_id} stayed busy with another job for {LEASE_WAIT_S:g} s",
                )
                return
            try:
                self._provision(controller_id, items, outcomes)
            finally:
                if not self._abandon.is_set():
                    self._release_controller(controller_id)
        except _Abandoned:
            raise
        except Exception as error:  # never leave an item pending behind a crash of this thread
            logger.exception("provisioning controller %s failed", controller_id)
            self._fail_all(outcomes, f"internal error: {error!r}")

    def _fail_all(self, outcomes: dict[int, _Outcome], reason: str) -> None:
        pending = [o for o in outcomes.values() if o.status == "pending"]
        for outcome in pending:
            outcome.status, outcome.reason = "failed", reason
        self._write(pending)

    def _provision(
        self, controller_id: int, items: list[tuple[int, int, ChannelConfig]], outcomes: dict[int, _Outcome]
    ) -> None:
        with session_scope(self.factory) as session:
            controller = session.get(Controller, controller_id)
            if controller is None:
                self._fail_all(outcomes, f"controller {controller_id} was deleted")
                return
            address, transport = controller.address, dict(controller.settings)
        try:
            link = link_for(self.settings, address, transport, self.opener)
        except AddressNotAllowed as error:
            self._fail_all(outcomes, f"address refused by this server's configuration: {error}")
            return
        try:
            self._provision_on(link, items, outcomes)
        finally:
            with self._lock:
                for name in ("requests", "retries", "reconnects", "rejected_frames"):
                    setattr(
                        self.link_totals, name, getattr(self.link_totals, name) + getattr(link.stats, name)
                    )

    def _provision_on(
        self, link: ControllerLink, items: list[tuple[int, int, ChannelConfig]], outcomes: dict[int, _Outcome]
    ) -> None:
        # no explicit open: every request opens (and reopens) the link itself, with retries
        with contextlib.closing(link):
            try:
                identity = link.identify()
            except ControllerError as error:
                self._fail_all(outcomes, f"identify failed: {error}")
                return
            remaining = []
            for item_id, channel, target in items:
                if channel >= identity.channels:
                    outcome = outcomes[item_id]
                    outcome.status = "failed"
                    outcome.reason = (
                        f"channel {channel} does not exist ({identity.model} has {identity.channels})"
                    )
                else:
                    remaining.append((item_id, channel, target))
            self._write([o for o in outcomes.values() if o.status == "failed"])
            for round_number in range(ROUNDS):
                if not remaining:
                    break
                remaining = self._round(link, remaining, outcomes, first=round_number == 0)
            for item_id, _, _ in remaining:
                outcome = outcomes[item_id]
                outcome.status = "failed"
                outcome.reason = f"not confirmed after {ROUNDS} rounds: {outcome.reason}"
            self._write([outcomes[item_id] for item_id, _, _ in remaining])

    def _round(
        self,
        link: ControllerLink,
        items: list[tuple[int, int, ChannelConfig]],
        outcomes: dict[int, _Outcome],
        *,
        first: bool,
    ) -> list[tuple[int, int, ChannelConfig]]:
        """One set → verify → commit → confirm pass over every item, :data:`COMMIT_BATCH` channels per
        commit; returns the items to go round again."""
        again: list[tuple[int, int, ChannelConfig]] = []
        for start in range(0, len(items), COMMIT_BATCH):
            try:
                again += self._batch(link, items[start : start + COMMIT_BATCH], outcomes, first=first)
            except ControllerError as error:
                # the link gave up (timeouts or a lost connection after every retry) or the controller
                # refused: what was confirmed stays confirmed; the rest fails with the reason, claiming nothing
                self._fail_all({i: outcomes[i] for i, _, _ in items}, str(error))
                return []
        return again

    def _batch(
        self,
        link: ControllerLink,
        items: list[tuple[int, int, ChannelConfig]],
        outcomes: dict[int, _Outcome],
        *,
        first: bool,
    ) -> list[tuple[int, int, ChannelConfig]]:
        """Set → verify → commit → confirm a few channels and record the confirmed ones at once (also when
        the link fails part-way: then the error propagates after the write)."""
        confirmed: list[_Outcome] = []
        to_commit: list[tuple[int, int, ChannelConfig]] = []
        again: list[tuple[int, int, ChannelConfig]] = []
        try:
            for item_id, channel, target in items:
                self._check_abandon()
                outcome = outcomes[item_id]
                if _holds(link.read_channel(channel), target, committed=True):
                    outcome.status, outcome.reason, outcome.already_held = "done", None, first
                    confirmed.append(outcome)
                    continue
                outcome.attempts += 1
                try:
                    link.set_channel(channel, target)
                except ControllerRejected as error:
                    outcome.status, outcome.reason = "failed", str(error)
                    confirmed.append(outcome)  # a refusal of this configuration is final for this LED
                    continue
                readback = link.read_channel(channel)
                if _holds(readback, target, committed=False):
                    to_commit.append((item_id, channel, target))
                else:
                    outcome.reason = f"channel {channel} read back {_describe(readback)} after a set of {_describe_config(target)}"
                    again.append((item_id, channel, target))
            if to_commit:
                self._check_abandon()
                link.commit()
                for item_id, channel, target in to_commit:
                    self._check_abandon()
                    outcome = outcomes[item_id]
                    readback = link.read_channel(channel)
                    if _holds(readback, target, committed=True):
                        outcome.status, outcome.reason = "done", None
                        confirmed.append(outcome)
                    else:
                        outcome.reason = f"channel {channel} read back {_describe(readback)} after the commit"
                        again.append((item_id, channel, target))
        finally:
            self._write(confirmed)
        return again

    # --- leases and writes ----------------------------------------------------------------------

    def _claim_controller(self, job_id: int, controller_id: int) -> bool:
        deadline = utc_now() + timedelta(seconds=LEASE_WAIT_S)
        while True:
            self._check_abandon()
            now = utc_now()
            expires = now + timedelta(seconds=self.lease_s)
            with session_scope(self.factory) as session:
                try:
                    session.execute(
                        insert(ControllerLease).values(
                            controller_id=controller_id,
                            owner=self.worker_id,
                            job_id=job_id,
                            expires_at=expires,
                        )
                    )
                    session.commit()
                    return True
                except IntegrityError:
                    session.rollback()
                taken = session.execute(
                    update(ControllerLease)
                    .where(
                        ControllerLease.controller_id == controller_id,
                        or_(ControllerLease.expires_at < now, ControllerLease.owner == self.worker_id),
                    )
                    .values(owner=self.worker_id, job_id=job_id, expires_at=expires)
                )
                session.commit()
                if taken.rowcount:  # type: ignore[attr-defined]
                    return True
            if now > deadline:
                return False
            if self._stop.wait(0.05):
                self._check_abandon()

    def _release_controller(self, controller_id: int) -> None:
        with session_scope(self.factory) as session:
            session.execute(
                delete(ControllerLease).where(
                    ControllerLease.controller_id == controller_id, ControllerLease.owner == self.worker_id
                )
            )
            session.commit()

    def _check_abandon(self) -> None:
        if self._abandon.is_set():
            raise _Abandoned

    def _write(self, outcomes: Sequence[_Outcome]) -> None:
        if not outcomes or self._abandon.is_set():
            return
        now: datetime = utc_now()
        with session_scope(self.factory) as session:
            for outcome in outcomes:
                session.execute(
                    update(ProvisioningItem)
                    .where(ProvisioningItem.id == outcome.item_id)
                    .values(
                        status=outcome.status,
                        reason=outcome.reason,
                        attempts=ProvisioningItem.attempts + outcome.attempts,
                        already_held=outcome.already_held,
                        confirmed_at=now if outcome.status == "done" else None,
                    )
                )
                outcome.attempts = 0  # counted once
            session.commit()


class _Abandoned(Exception):
    """A worker of an abandoned runner stops (simulated crash)."""


def _holds(readback: ChannelReadback, target: ChannelConfig, *, committed: bool) -> bool:
    """The channel plays ``target`` (and the waveform its beacon encodes), committed if asked."""
    if readback.config != target:
        return False
    if readback.waveform_crc != waveform_crc(target.waveform()):
        return False
    return readback.committed or not committed


def _describe_config(config: ChannelConfig) -> str:
    beacon = "no beacon" if config.scheme is None else f"{config.scheme} {config.value}"
    cdma = "" if config.cdma_code is None else f", CDMA code {config.cdma_code}"
    return beacon + cdma


def _describe(readback: ChannelReadback) -> str:
    state = "committed" if readback.committed else "not committed"
    return f"{_describe_config(readback.config)} ({state}, waveform CRC {readback.waveform_crc:08x})"
