"""Provisioning: push a venue's LED map to its transmitter controllers; identify a controller.

A job runs on the server's provisioning workers (never on the event loop); ``POST`` answers 202 at once
with the queued job and its ``Location``, and ``GET`` shows per-LED and per-controller progress.
"""

from __future__ import annotations

import anyio
from fastapi import APIRouter, Request, Response, status

from app.api.deps import AdminKey, DbId, PageQueryDep, SessionDep
from app.api.http_semantics import add_head_routes
from app.api.schemas.common import Page
from app.api.schemas.provisioning import ControllerIdentity, ProvisioningJobRead, ProvisioningRequest
from app.services import provisioning as provisioning_service

router = APIRouter(tags=["provisioning"])


@router.post(
    "/venues/{venue_id:id}/provisioning",
    response_model=ProvisioningJobRead,
    status_code=status.HTTP_202_ACCEPTED,
    summary="Push the venue's LED map (or some LEDs) to their controllers (admin)",
    description=(
        "Creates a job with one item per LED and starts it: for each controller, set → read back → verify "
        "(configuration and waveform CRC) → commit → read back again. An LED is `done` only once its controller "
        "confirmed it holds the configuration, committed; a channel that already holds it is not written again "
        "(re-running is idempotent). Poll the job at its `Location`."
    ),
)
def create_provisioning_job(
    request: Request, venue_id: DbId, session: SessionDep, _key: AdminKey, response: Response,
    body: ProvisioningRequest | None = None,
) -> ProvisioningJobRead:  # fmt: skip
    led_ids = None if body is None else body.led_ids
    job = provisioning_service.create_job(session, venue_id, led_ids)
    read = ProvisioningJobRead.of(job)
    request.app.state.provisioning.submit(job.id)
    response.headers["Location"] = f"/v1/venues/{venue_id}/provisioning/{job.id}"
    return read


@router.get(
    "/venues/{venue_id:id}/provisioning",
    response_model=Page[ProvisioningJobRead],
    summary="List the venue's provisioning jobs, newest first (admin)",
)
def list_provisioning_jobs(
    venue_id: DbId, session: SessionDep, _key: AdminKey, page: PageQueryDep
) -> Page[ProvisioningJobRead]:
    result = provisioning_service.list_jobs(session, venue_id, limit=page.limit, offset=page.offset)
    jobs = [ProvisioningJobRead.of(job, with_items=False) for job in result.items]
    return Page[ProvisioningJobRead](items=jobs, total=result.total, limit=result.limit, offset=result.offset)


@router.get(
    "/venues/{venue_id:id}/provisioning/{job_id:id}",
    response_model=ProvisioningJobRead,
    summary="Read a provisioning job with every LED's outcome (admin)",
)
def get_provisioning_job(
    venue_id: DbId, job_id: DbId, session: SessionDep, _key: AdminKey
) -> ProvisioningJobRead:
    return ProvisioningJobRead.of(provisioning_service.get_job(session, venue_id, job_id))


@router.post(
    "/controllers/{controller_id:id}/identify",
    response_model=ControllerIdentity,
    summary="Ask a controller for its model, firmware and channel count (admin)",
)
async def identify_controller(request: Request, controller_id: DbId, _key: AdminKey) -> ControllerIdentity:
    app = request.app

    def identify() -> provisioning_service.IdentifyResult:
        return provisioning_service.identify_controller(
            app.state.session_factory, app.state.settings, controller_id, opener=app.state.provisioning.opener
        )

    return ControllerIdentity.of(await anyio.to_thread.run_sync(identify))


add_head_routes(router)
