"""Live positioning: device streams and watchers (WebSocket, SSE), devices' recent fixes, batch tracks.

* ``WS /v1/venues/{venue_id}/stream`` — a device (key role ``device``) sends JSON messages
  ``{"type": "pd", …PdFixRequest…}``, ``{"type": "camera", "params": {…CameraFixRequest…}}`` followed by one
  binary message (the frame), ``{"type": "stereo", "params": {…StereoFixRequest…}, "left_bytes": n}`` followed
  by one binary message (the left frame's n bytes, then the right frame's), and
  ``{"type": "imu", "heading_deg", "speed_m_s", "sigma_m_s"}``, and
  gets back, in order, ``{"type": "fix", "seq", "fix": <Fix>, "location": <Location>}`` (the raw fix and the
  tracked state) or ``{"type": "error", "seq", "status", "detail"}`` for a bad message (the stream stays
  open). ``device_id`` is the stream's (query ``device_id``).
* ``WS /v1/ws`` — watchers (role ``viewer``), omlox hub style: ``{"event": "subscribe", "topic":
  "location_updates", "params": {"venue_id", "device_id"?, "bbox"?: [x0, y0, x1, y1]}}`` →
  ``{"event": "subscribed", "topic", "subscription_id"}``; updates arrive as ``{"event": "message", "topic",
  "subscription_id", "payload": [<Location>, …], "params": {"dropped": n}}`` — one update, or every update
  queued for a watcher that fell behind (up to :data:`WATCH_BATCH`, oldest first); ``{"event":
  "unsubscribe", "subscription_id"}`` ends one.
* ``GET /v1/venues/{venue_id}/events`` — the same updates as Server-Sent Events (``event:
  location_updates``), filters ``device_id`` and ``bbox``.

WebSocket keys come in the ``X-API-Key`` / ``Authorization: Bearer`` header or, for browsers, in the first
message ``{"event": "auth", "api_key": "…"}`` — never in the URL. Every fix made over REST with a
``device_id`` is tracked and published too.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
from collections.abc import AsyncIterator, Callable
from typing import Any

import anyio.to_thread
from fastapi import APIRouter, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import StreamingResponse
from pydantic import ValidationError
from starlette.datastructures import Headers

from app.algorithms.fix import Fix
from app.api.auth_gate import admit, keeps_map, presented_key
from app.api.deps import DbId, DeviceKey, ViewerKey
from app.api.problems import status_for
from app.api.routes.fixes import camera_params_from, pd_params_from, stereo_params_from
from app.api.schemas.camera_fixes import CameraFixRequest
from app.api.schemas.fixes import FixRead
from app.api.schemas.live import DeviceRead, DevicesRead, TrackRequest, TrackResponse
from app.api.schemas.pd_fixes import PdFixRequest
from app.api.schemas.stereo_fixes import StereoFixRequest
from app.errors import InvalidInput, VlpError
from app.persistence.session import session_scope
from app.services import api_keys, camera_fixes, pd_fixes, stereo_fixes, tracking, venues
from app.services.api_keys import KeyGrant
from app.services.broker import Broker, Subscription, venue_topic

router = APIRouter(tags=["live"])

#: SSE comment sent when nothing happened for this long (keeps proxies from closing the stream)
SSE_HEARTBEAT_S = 15.0
#: how long a WebSocket client has to authenticate in its first message
AUTH_TIMEOUT_S = 10.0
#: at most this many location updates in one watcher message (the ones queued by the time it is sent)
WATCH_BATCH = 100
#: messages waiting to be sent to one watcher (beyond its subscriptions' queues of DEFAULT_QUEUE_SIZE updates)
WATCH_OUTBOX = 4


def _location_filter(device_id: str | None, bbox: list[float] | None) -> Any:
    if bbox is not None and (len(bbox) != 4 or not all(math.isfinite(v) for v in bbox)):
        raise ValueError("bbox must be four finite numbers [x_min, y_min, x_max, y_max] (m)")

    def accept(message: dict[str, Any]) -> bool:
        if device_id is not None and message.get("provider_id") != device_id:
            return False
        if bbox is not None:
            position = message.get("position")
            if position is None:
                return False
            x, y = position["coordinates"][:2]
            return bbox[0] <= x <= bbox[2] and bbox[1] <= y <= bbox[3]
        return True

    return accept


@router.get(
    "/venues/{venue_id:id}/events",
    summary="Location updates of a venue as Server-Sent Events",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {
                "text/event-stream": {
                    "schema": {
                        "type": "string",
                        "description": "Server-Sent Events: `event: location_updates` with `data:` one omlox Location "
                        "(JSON) plus `dropped`; `: heartbeat` comments every 15 s.",
                    }
                }
            },
            "description": "An endless event stream.",
        }
    },
)
async def venue_events(
    request: Request,
    venue_id: DbId,
    _key: ViewerKey,
    device_id: str | None = Query(None, max_length=200, description="Only this device's updates."),
    bbox: str | None = Query(None, description="Only updates inside x_min,y_min,x_max,y_max (venue metres)."),
) -> StreamingResponse:
    box = None
    if bbox is not None:
        try:
            box = [float(v) for v in bbox.split(",")]
            accept = _location_filter(device_id, box)
        except ValueError as error:
            raise InvalidInput(f"bbox: {error}") from error
    else:
        accept = _location_filter(device_id, None)
    await anyio.to_thread.run_sync(_require_venue, request, venue_id)  # 404 for a venue that does not exist
    broker: Broker = request.app.state.broker
    subscription = broker.subscribe(venue_topic(venue_id), accept)

    async def events() -> AsyncIterator[bytes]:
        try:
            yield b": subscribed\n\n"
            while True:
                message = await subscription.get(timeout_s=SSE_HEARTBEAT_S)
                if message is None:
                    yield b": heartbeat\n\n"
                    continue
                body = {**message, "dropped": subscription.dropped}
                yield f"event: location_updates\ndata: {json.dumps(body)}\n\n".encode()
        finally:
            broker.unsubscribe(subscription)

    return StreamingResponse(events(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"})


def _require_venue(request: Request, venue_id: int) -> None:
    with session_scope(request.app.state.session_factory) as session:
        venues.get_venue(session, venue_id)


@router.get(
    "/venues/{venue_id:id}/devices",
    response_model=DevicesRead,
    summary="Devices of a venue and their recent fixes",
)
def venue_devices(request: Request, venue_id: DbId, _key: ViewerKey) -> DevicesRead:
    _require_venue(request, venue_id)
    broker: Broker = request.app.state.broker
    devices = [
        DeviceRead(device_id=device, last=history[-1], trail=history)
        for device, history in sorted(broker.devices(venue_id).items())
        if device and history
    ]
    return DevicesRead(venue_id=venue_id, devices=devices)


@router.post(
    "/venues/{venue_id:id}/tracks",
    response_model=TrackResponse,
    summary="Smooth a trajectory of fixes (forward Kalman filter + RTS smoother)",
)
@keeps_map
def smooth_track(request: Request, venue_id: DbId, body: TrackRequest, _key: DeviceKey) -> TrackResponse:
    _require_venue(request, venue_id)
    points = [
        tracking.TrackPoint(
            p.t_s, None if p.position is None else (p.position.x_m, p.position.y_m, p.position.z_m),
            None if p.covariance_m2 is None else tuple(tuple(r) for r in p.covariance_m2),
        )
        for p in body.points
    ]  # fmt: skip
    smoothed = tracking.smooth_track(points, body.tracker_params())
    return TrackResponse.from_points(venue_id, smoothed)


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no NaN; browsers reject it)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _json_text(value: Any) -> str:
    """Strict JSON of a location update (the fix half is pydantic's, which writes null for NaN too)."""
    try:
        return json.dumps(value, allow_nan=False)
    except ValueError:
        return json.dumps(_finite(value), allow_nan=False)


async def _authenticate(websocket: WebSocket, role: str, venue_id: int | None = None) -> KeyGrant | None:
    """The key's grant (an open grant with auth off) from the headers, else from the first message.

    None (the socket is closed: 4401 unknown key, 4403 wrong role or another venue's scoped key) when the
    key does not admit ``role`` on ``venue_id``.
    """
    settings = websocket.app.state.settings
    if not settings.auth_enabled:
        return api_keys.OPEN_GRANT
    key = presented_key(Headers(scope=websocket.scope))
    if key is None:
        try:
            first = await asyncio.wait_for(websocket.receive_json(), AUTH_TIMEOUT_S)
        except WebSocketDisconnect:
            return (
                None  # the client left before authenticating (a dashboard switching venues): nothing to close
            )
        except (TimeoutError, ValueError, KeyError):  # KeyError: a binary message, where JSON text belongs
            await websocket.close(
                code=4401, reason='authenticate: send {"event": "auth", "api_key": …} first'
            )
            return None
        key = first.get("api_key") if isinstance(first, dict) and first.get("event") == "auth" else None
    try:
        grant = await admit(websocket.app, key, role)
        if venue_id is not None:
            api_keys.check_venue(grant, venue_id)
    except VlpError as error:
        await websocket.close(code=4403 if status_for(error) == 403 else 4401, reason=error.detail[:120])
        return None
    return grant


@router.websocket("/ws")
async def watch(websocket: WebSocket) -> None:
    """Watchers' subscriptions (module docstring)."""
    await websocket.accept()
    grant = await _authenticate(websocket, "viewer")
    if grant is None:
        return
    broker: Broker = websocket.app.state.broker
    subscriptions: dict[int, Subscription] = {}
    ids = itertools.count(1)
    # a few messages only: a watcher that stops reading makes the pumps wait here, so its updates back up in
    # the subscriptions' bounded queues, which drop the oldest (a deep outbox of batches would hold minutes)
    outbox: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=WATCH_OUTBOX)

    async def pump(sid: int, subscription: Subscription) -> None:
        while True:
            # omlox's wrapper carries a payload array: the updates queued by now go out in one message
            batch = await subscription.get_batch(WATCH_BATCH)
            if batch:
                await outbox.put({"event": "message", "topic": "location_updates", "subscription_id": sid,
                                  "payload": batch, "params": {"dropped": subscription.dropped}})  # fmt: skip

    async def sender() -> None:
        while True:
            await websocket.send_json(await outbox.get())

    tasks: dict[int, asyncio.Task[None]] = {}
    send_task = asyncio.create_task(sender())
    try:
        while True:
            try:
                request = await websocket.receive_json()
            except (ValueError, KeyError):  # KeyError: starlette's receive_json on a binary message
                await outbox.put({"event": "error", "detail": "messages must be JSON objects (text)"})
                continue
            event = request.get("event") if isinstance(request, dict) else None
            if event == "subscribe" and request.get("topic") == "location_updates":
                params = request.get("params") or {}
                try:
                    venue_id = int(params["venue_id"])
                    accept = _location_filter(params.get("device_id"), params.get("bbox"))
                except (KeyError, TypeError, ValueError) as error:
                    await outbox.put(
                        {
                            "event": "error",
                            "detail": f"subscribe needs params.venue_id (and a valid bbox): {error}",
                        }
                    )
                    continue
                if not grant.reaches_venue(venue_id):
                    await outbox.put({"event": "error", "detail": f"this key may not watch venue {venue_id}"})
                    continue
                sid = next(ids)
                subscriptions[sid] = broker.subscribe(venue_topic(venue_id), accept)
                tasks[sid] = asyncio.create_task(pump(sid, subscriptions[sid]))
                await outbox.put({"event": "subscribed", "topic": "location_updates", "subscription_id": sid})
            elif event == "unsubscribe" and request.get("subscription_id") in subscriptions:
                sid = request["subscription_id"]
                tasks.pop(sid).cancel()
                broker.unsubscribe(subscriptions.pop(sid))
                await outbox.put({"event": "unsubscribed", "subscription_id": sid})
            else:
                await outbox.put(
                    {
                        "event": "error",
                        "detail": "unknown event: use subscribe (topic location_updates) or unsubscribe",
                    }
                )
    except WebSocketDisconnect:
        pass
    finally:
        send_task.cancel()
        for task in tasks.values():
            task.cancel()
        for subscription in subscriptions.values():
            broker.unsubscribe(subscription)


@router.websocket("/venues/{venue_id:id}/stream")
async def device_stream(
    websocket: WebSocket, venue_id: int, device_id: str = Query(..., min_length=1, max_length=200)
) -> None:
    """A device's measurement stream (module docstring): fixes back in order, raw and tracked."""
    await websocket.accept()
    if await _authenticate(websocket, "device", venue_id) is None:
        return
    app = websocket.app
    factory = app.state.session_factory
    tracks: tracking.DeviceTracks = app.state.tracks
    settings = app.state.settings
    snapshots = getattr(app.state, "snapshots", None)
    seq = 0

    async def reply_error(status: int, detail: Any) -> None:
        await websocket.send_json({"type": "error", "seq": seq, "status": status, "detail": detail})

    async def receive() -> str | bytes:
        raw = await websocket.receive()
        if raw["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(raw.get("code", 1000))
        if raw.get("bytes") is not None:
            return bytes(raw["bytes"])
        return str(raw.get("text") or "")

    async def solve_and_reply(solve: Callable[[], Fix]) -> None:
        def run(seq: int) -> str:
            fix = solve()
            location = tracking.publish_fix(app.state.broker, tracks, venue_id, fix)
            # the reply is encoded in the worker thread, the fix by pydantic's own JSON encoder: a dict dump
            # plus json.dumps cost 0.25 ms of a streamed fix's ~2 ms, this a fifth of that
            fix_json = FixRead.from_fix(fix).model_dump_json()
            return f'{{"type":"fix","seq":{seq},"fix":{fix_json},"location":{_json_text(location)}}}'

        try:
            reply = await anyio.to_thread.run_sync(run, seq, limiter=app.state.stream_solves)
        except VlpError as error:
            await reply_error(status_for(error), error.detail)
            return
        await websocket.send_text(reply)

    try:
        while True:
            raw = await receive()
            seq += 1
            if isinstance(raw, bytes):
                await reply_error(
                    422, 'a binary message must follow a {"type": "camera" | "stereo", …} header'
                )
                continue
            try:
                message = json.loads(raw)
            except ValueError:
                await reply_error(422, "messages must be JSON")
                continue
            kind = message.get("type") if isinstance(message, dict) else None
            if kind == "pd":
                body = {k: v for k, v in message.items() if k != "type"}
                try:
                    request = PdFixRequest.model_validate({**body, "device_id": device_id})
                except ValidationError as error:
                    await reply_error(422, error.errors(include_url=False, include_context=False))
                    continue

                def solve_pd(request: PdFixRequest = request) -> Fix:
                    with session_scope(factory) as session:
                        return pd_fixes.locate_from_pd(
                            session, venue_id, pd_params_from(request, device_id), snapshots=snapshots
                        )

                await solve_and_reply(solve_pd)
            elif kind in ("camera", "stereo"):
                # the frame(s) follow as the next, binary, message (read even when the header is bad, so
                # the stream stays in step)
                payload = await receive()
                if not isinstance(payload, bytes):
                    await reply_error(
                        422, f"a {kind} header must be followed by one binary message with the frame bytes"
                    )
                    continue
                if len(payload) > settings.max_upload_bytes:
                    await reply_error(413, f"frames of {len(payload)} bytes exceed VLP_MAX_UPLOAD_BYTES")
                    continue
                params = message.get("params")
                try:
                    if kind == "camera":
                        camera_request = CameraFixRequest.model_validate(
                            {**(params or {}), "device_id": device_id}
                        )
                    else:
                        stereo_request = StereoFixRequest.model_validate(
                            {**(params or {}), "device_id": device_id}
                        )
                except (ValidationError, TypeError) as error:
                    detail = error.errors(include_url=False, include_context=False) if isinstance(error, ValidationError) else str(error)  # fmt: skip
                    await reply_error(422, detail)
                    continue
                if kind == "camera":

                    def solve_camera(
                        request: CameraFixRequest = camera_request, frame: bytes = payload
                    ) -> Fix:
                        with session_scope(factory) as session:
                            return camera_fixes.locate_from_upload(
                                session, venue_id, frame, camera_params_from(request),
                                max_pixels=settings.max_image_pixels, snapshots=snapshots,
                            )  # fmt: skip

                    await solve_and_reply(solve_camera)
                    continue
                left_bytes = message.get("left_bytes")
                if (
                    not isinstance(left_bytes, int)
                    or isinstance(left_bytes, bool)
                    or not 0 < left_bytes < len(payload)
                ):
                    await reply_error(
                        422, "left_bytes: the length of the left frame at the start of the binary message"
                    )
                    continue

                def solve_stereo(
                    request: StereoFixRequest = stereo_request, pair: bytes = payload, cut: int = left_bytes
                ) -> Fix:
                    with session_scope(factory) as session:
                        return stereo_fixes.locate_from_pair(
                            session, venue_id, pair[:cut], pair[cut:], stereo_params_from(request),
                            max_pixels=settings.max_image_pixels, snapshots=snapshots,
                        )  # fmt: skip

                await solve_and_reply(solve_stereo)
            elif kind == "imu":
                try:
                    state = tracks.observe_velocity(venue_id, device_id, float(message["heading_deg"]),
                                                    float(message["speed_m_s"]), float(message.get("sigma_m_s", 0.1)))  # fmt: skip
                except (KeyError, TypeError, ValueError) as error:
                    await reply_error(422, f"imu: {error}")
                    continue
                await websocket.send_json({"type": "state", "seq": seq, "tracked": state is not None})
            else:
                await reply_error(
                    422, 'unknown message type: send {"type": "pd" | "camera" | "stereo" | "imu", …}'
                )
    except WebSocketDisconnect:
        return
