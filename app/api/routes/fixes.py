"""Position fixes from receiver measurements."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, TypeVar

import anyio.to_thread
from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

import app.api.http_semantics  # noqa: F401 -- registers the {…:id} path convertor used below
from app.algorithms.camera.pipeline import CameraSpec, ImuReading, StatedAccuracy
from app.algorithms.fix import Fix
from app.algorithms.photodiode.channel import Receiver
from app.algorithms.photodiode.pipeline import PdOptions, SampleStream
from app.api.auth_gate import heavy_work, keeps_map
from app.api.deps import DbId, DeviceKey, SessionDep, SettingsDep
from app.api.schemas.camera_fixes import CameraFixRequest
from app.api.schemas.fixes import FixRead
from app.api.schemas.pd_fixes import PdFixRequest
from app.api.schemas.stereo_fixes import StereoFixRequest
from app.services import camera_fixes, pd_fixes, stereo_fixes, tracking
from app.services.snapshots import VenueSnapshotCache

#: ``{venue_id:id}`` matches digits only, as on every venue route: a non-numeric venue id is 404
router = APIRouter(prefix="/venues/{venue_id:id}/fixes", tags=["fixes"])
T = TypeVar("T")


@router.post(
    "/camera",
    response_model=FixRead,
    summary="Fix from a camera frame of rolling-shutter LED beacons",
    description=(
        "Multipart body with two parts: `frame` (JPEG, PNG, or raw 8-bit grey with `width_px`/`height_px` "
        "in params) and `params`, a JSON object (`CameraFixRequest`: `camera_profile_id` or an inline "
        "`camera`, optional `imu`, method choices). A frame in which nothing decodes is a 200 with "
        "`position: null` and `no_fix_reason`."
    ),
)
@heavy_work
@keeps_map
async def camera_fix(
    http_request: Request,
    venue_id: DbId,
    session: SessionDep,
    settings: SettingsDep,
    _key: DeviceKey,
    frame: Annotated[
        UploadFile, File(description="The camera frame: JPEG, PNG, or raw 8-bit grey (row-major bytes).")
    ],
    params: Annotated[
        str,
        Form(description="The fix request as a JSON object (`CameraFixRequest`): the camera and the IMU."),
    ],
) -> FixRead:
    try:
        request = CameraFixRequest.model_validate_json(params)
    except ValidationError as error:
        raise RequestValidationError(
            [{**e, "loc": ("body", "params", *e["loc"])} for e in error.errors(include_url=False)]
        ) from error

    def solve() -> FixRead:
        fix = camera_fixes.locate_from_upload(
            session, venue_id, frame.file.read(), camera_params_from(request),
            max_pixels=settings.max_image_pixels, snapshots=snapshot_cache(http_request),
        )  # fmt: skip
        publish_fix(http_request, venue_id, fix)
        return FixRead.from_fix(fix)

    return await off_the_loop(solve)


def stereo_params_from(request: StereoFixRequest) -> stereo_fixes.StereoFixParams:
    """The service's parameters of a stereo fix request (REST and device streams)."""
    imu = request.imu
    gravity = imu.gravity
    heard = (
        None if request.heard_beacons is None else tuple((b.scheme, b.value) for b in request.heard_beacons)
    )
    return stereo_fixes.StereoFixParams(
        stereo_rig_id=request.stereo_rig_id,
        imu=ImuReading(heading_deg=imu.heading_deg, pitch_deg=imu.pitch_deg, roll_deg=imu.roll_deg,
                       gravity=None if gravity is None else (gravity[0], gravity[1], gravity[2])),
        heading_sigma_deg=imu.heading_sigma_deg, tilt_sigma_deg=imu.tilt_sigma_deg, heard_beacons=heard,
        method=request.method, centre=request.centre, pixel_sigma_px=request.pixel_sigma_px,
        left_timestamp_s=request.left_timestamp_s, right_timestamp_s=request.right_timestamp_s,
        device_id=request.device_id,
    )  # fmt: skip


def camera_params_from(request: CameraFixRequest) -> camera_fixes.CameraFixParams:
    """The service's parameters of a camera fix request (REST and device streams)."""
    camera = None if request.camera is None else CameraSpec.from_profile(request.camera)
    imu = None
    if request.imu is not None:
        gravity = request.imu.gravity
        imu = ImuReading(
            heading_deg=request.imu.heading_deg,
            pitch_deg=request.imu.pitch_deg,
            roll_deg=request.imu.roll_deg,
            gravity=None if gravity is None else (gravity[0], gravity[1], gravity[2]),
        )
    accuracy = StatedAccuracy(
        pixel_sigma_px=request.pixel_sigma_px,
        heading_sigma_deg=None if request.imu is None else request.imu.heading_sigma_deg,
        tilt_sigma_deg=None if request.imu is None else request.imu.tilt_sigma_deg,
    )
    return camera_fixes.CameraFixParams(
        camera_profile_id=request.camera_profile_id, camera=camera, imu=imu, decoder=request.decoder,
        solver=request.solver, centre=request.centre, raw_width_px=request.width_px,
        raw_height_px=request.height_px, device_id=request.device_id, timestamp=request.timestamp,
        accuracy=accuracy, rotation_deg=request.rotation_deg,
    )  # fmt: skip


@router.post(
    "/stereo",
    response_model=FixRead,
    summary="Fix from a stereo pair (left + right frames) of ceiling LEDs and the IMU attitude",
    description=(
        "Multipart body with three parts: `left` and `right` (JPEG or PNG at the sizes of the rig's cameras) and "
        "`params`, a JSON object (`StereoFixRequest`: `stereo_rig_id`, `imu`, optional `heard_beacons`, method "
        "choices, capture timestamps). The position is the baseline midpoint's; the heading is the IMU's "
        "corrected by the lamps. No lamp paired and identified is a 200 with `position: null` and the reason."
    ),
)
@heavy_work
@keeps_map
async def stereo_fix(
    http_request: Request,
    venue_id: DbId,
    session: SessionDep,
    settings: SettingsDep,
    _key: DeviceKey,
    left: Annotated[UploadFile, File(description="The left camera's frame: JPEG or PNG.")],
    right: Annotated[UploadFile, File(description="The right camera's frame: JPEG or PNG.")],
    params: Annotated[str, Form(description="The fix request as a JSON object (`StereoFixRequest`).")],
) -> FixRead:
    try:
        request = StereoFixRequest.model_validate_json(params)
    except ValidationError as error:
        raise RequestValidationError(
            [{**e, "loc": ("body", "params", *e["loc"])} for e in error.errors(include_url=False)]
        ) from error

    def solve() -> FixRead:
        fix = stereo_fixes.locate_from_pair(
            session, venue_id, left.file.read(), right.file.read(), stereo_params_from(request),
            max_pixels=settings.max_image_pixels, snapshots=snapshot_cache(http_request),
        )  # fmt: skip
        publish_fix(http_request, venue_id, fix)
        return FixRead.from_fix(fix)

    return await off_the_loop(solve)


@router.post(
    "/pd",
    response_model=FixRead,
    summary="Fix from photodiode powers (or a raw CDMA sample stream)",
    description="Too few usable LEDs or an ambiguous geometry is a 200 with `position: null` and the reason.",
)
@keeps_map
async def pd_fix(
    request: Request, venue_id: DbId, body: PdFixRequest, session: SessionDep, _key: DeviceKey
) -> FixRead:
    def solve() -> FixRead:
        fix = pd_fixes.locate_from_pd(
            session, venue_id, pd_params_from(body), snapshots=snapshot_cache(request)
        )
        publish_fix(request, venue_id, fix)
        return FixRead.from_fix(fix)

    return await off_the_loop(solve)


def pd_params_from(body: PdFixRequest, device_id: str | None = None) -> pd_fixes.PdFixParams:
    """The service's photodiode fix parameters from a request body (REST or a device stream)."""
    readings = [m.to_reading() for m in body.measurements or []]
    stream = None
    if body.samples is not None:
        s = body.samples
        stream = SampleStream(
            s.sample_rate_hz, s.chip_rate_hz, s.values, s.code_scheme, s.code_length, s.asynchronous
        )
    r = body.receiver
    receiver = Receiver(
        area_m2=r.area_m2, fov_deg=r.fov_deg, filter_gain=r.filter_gain, concentrator_index=r.concentrator_index,
        responsivity_a_per_w=r.responsivity_a_per_w,
    )  # fmt: skip
    options = PdOptions(
        receiver=receiver, solver=body.solver, known_height_m=body.known_height_m, max_height_m=body.max_height_m,
        pitch_deg=None if body.imu is None else body.imu.pitch_deg,
        roll_deg=None if body.imu is None else body.imu.roll_deg, seed=body.seed, loss=body.loss,
        consensus=body.consensus,
    )  # fmt: skip
    return pd_fixes.PdFixParams(
        readings=readings, stream=stream, options=options, device_id=device_id or body.device_id,
        timestamp=body.timestamp,
    )  # fmt: skip


async def off_the_loop(work: Callable[[], T]) -> T:
    """Run a fix's whole service call (database reads, decode, solve, publish) in one worker thread.

    The fix endpoints are ``async`` and hand their work over here themselves: a sync endpoint costs
    FastAPI a second thread hop, to validate the returned model in the pool.
    """
    return await anyio.to_thread.run_sync(work)


def snapshot_cache(request: Request) -> VenueSnapshotCache | None:
    """The worker's venue snapshot cache (None in an app built without the lifespan)."""
    return getattr(request.app.state, "snapshots", None)


def publish_fix(request: Request, venue_id: int, fix: Fix) -> None:
    """Track the fix (by its device) and publish its location update to the venue's watchers."""
    broker = getattr(request.app.state, "broker", None)
    if broker is not None:
        tracking.publish_fix(broker, request.app.state.tracks, venue_id, fix)
