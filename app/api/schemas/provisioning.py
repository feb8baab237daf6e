"""Schemas of provisioning jobs and controller identification."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

from app.api.schemas.common import InputModel, RecordId
from app.persistence.models import ProvisioningItem, ProvisioningJob
from app.services.provisioning import MAX_REQUESTED_LEDS, IdentifyResult


class ProvisioningRequest(InputModel):
    led_ids: list[RecordId] | None = Field(
        None,
        min_length=1,
        max_length=MAX_REQUESTED_LEDS,
        description="The LEDs to push (ids of this venue's LEDs); omitted or null: every LED of the venue.",
    )


class ItemBeacon(BaseModel):
    scheme: str
    value: int


class ProvisioningItemRead(BaseModel):
    led_id: int | None = Field(description="null once the LED was deleted")
    led_label: str
    controller_id: int | None
    channel: int | None
    beacon: ItemBeacon | None = Field(description="The camera beacon pushed (null: none)")
    slot_time_ns: int | None = Field(description="The beacon's slot time pushed to the controller (ns)")
    cdma_code_index: int | None
    status: Literal["pending", "done", "failed", "skipped"] = Field(
        description="done: the controller read back this configuration, committed. failed and skipped say why "
        "in `reason`; pending: not confirmed yet."
    )
    reason: str | None
    attempts: int = Field(description="Sets written to the controller for this LED (0: it already held it)")
    already_held: bool
    confirmed_at: datetime | None

    @classmethod
    def of(cls, item: ProvisioningItem) -> ProvisioningItemRead:
        beacon = (
            None
            if item.beacon_scheme is None or item.beacon_value is None
            else ItemBeacon(scheme=item.beacon_scheme, value=item.beacon_value)
        )
        return cls(
            led_id=item.led_id, led_label=item.led_label, controller_id=item.controller_id, channel=item.channel,
            beacon=beacon, slot_time_ns=item.slot_time_ns, cdma_code_index=item.cdma_code_index,
            status=item.status, reason=item.reason, attempts=item.attempts, already_held=item.already_held,
            confirmed_at=item.confirmed_at,
        )  # fmt: skip


class StatusCounts(BaseModel):
    pending: int = 0
    done: int = 0
    failed: int = 0
    skipped: int = 0


class ControllerProgress(StatusCounts):
    controller_id: int | None


class ProvisioningJobRead(BaseModel):
    id: int
    venue_id: int
    status: Literal["queued", "running", "succeeded", "failed"]
    map_version: int = Field(description="The venue's map version whose configurations the job pushes")
    requested_led_ids: list[int] | None
    detail: str | None
    resumed_count: int = Field(description="How often the job was resumed after its worker stopped")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    counts: StatusCounts
    controllers: list[ControllerProgress] = Field(description="Progress per controller")
    items: list[ProvisioningItemRead] | None = Field(description="Every LED's outcome (null in listings)")

    @classmethod
    def of(cls, job: ProvisioningJob, *, with_items: bool = True) -> ProvisioningJobRead:
        counts = StatusCounts()
        per_controller: dict[int | None, ControllerProgress] = {}
        for item in job.items:
            setattr(counts, item.status, getattr(counts, item.status) + 1)
            progress = per_controller.setdefault(
                item.controller_id, ControllerProgress(controller_id=item.controller_id)
            )
            setattr(progress, item.status, getattr(progress, item.status) + 1)
        return cls(
            id=job.id, venue_id=job.venue_id, status=job.status, map_version=job.map_version,
            requested_led_ids=job.requested_led_ids, detail=job.detail, resumed_count=job.resumed_count,
            created_at=job.created_at, started_at=job.started_at, finished_at=job.finished_at, counts=counts,
            controllers=sorted(per_controller.values(), key=lambda p: (p.controller_id is None, p.controller_id or 0)),
            items=[ProvisioningItemRead.of(item) for item in job.items] if with_items else None,
        )  # fmt: skip


class ControllerIdentity(BaseModel):
    controller_id: int
    address: str
    model: str
    firmware: str
    channels: int
    round_trip_ms: float = Field(description="Time to open the link and get the answer (ms)")

    @classmethod
    def of(cls, result: IdentifyResult) -> ControllerIdentity:
        return cls(
            controller_id=result.controller_id, address=result.address, model=result.identity.model,
            firmware=result.identity.firmware, channels=result.identity.channels,
            round_trip_ms=round(result.round_trip_ms, 3),
        )  # fmt: skip
