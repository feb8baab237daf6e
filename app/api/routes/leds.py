"""A venue's LED map: one LED at a time, or the whole map (JSON or CSV) with ETag / If-Match."""

from __future__ import annotations

import json
from functools import partial
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import TypeAdapter, ValidationError
from sqlalchemy.orm import Session

from app.api.deps import AdminKey, DbId, SessionDep, SettingsDep, ViewerKey
from app.api.http_semantics import ConditionsDep, add_head_routes, map_etag
from app.api.schemas.leds import LedCreate, LedMapPut, LedMapRead, LedRead, LedUpdate
from app.api.schemas.pd_fixes import CalibrationRead, CalibrationRequest
from app.errors import InvalidInput, UnsupportedMediaType
from app.services import leds as led_service
from app.services.led_csv import leds_to_csv, parse_led_csv
from app.services.venues import get_venue, locked_map

router = APIRouter(prefix="/venues/{venue_id:id}/leds", tags=["leds"])

_LED_MAP_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/LedMapPut"}},
            "text/csv": {
                "schema": {"type": "string"},
                "example": "label,x_m,y_m,z_m,diameter_m,beacon_scheme,beacon_value\nLED 1,0.465,0.578,2.65,0.2,manchester,1\n",
            },
        },
    }
}


#: the LED map's conditional routes: a stale If-Match or a matching If-None-Match (never without either)
_PRECONDITION_FAILED: dict[int | str, dict[str, Any]] = {
    412: {"description": "If-Match or If-None-Match failed: the map is not (or is) at that version"}
}
#: a conditional read: 304 while If-None-Match names the representation's ETag, 412 for a stale If-Match
_CONDITIONAL_READ: dict[int | str, dict[str, Any]] = {
    304: {"description": "Not modified (If-None-Match names the current ETag)"},
    **_PRECONDITION_FAILED,
}


def _map_read(venue_id: int, map_version: int, leds: list[Any]) -> LedMapRead:
    return LedMapRead(
        venue_id=venue_id, map_version=map_version, leds=[LedRead.model_validate(led) for led in leds]
    )


@router.get(
    "",
    response_model=LedMapRead,
    summary="Read (export) the LED map",
    description='ETag `"m<map_version>-json"` for JSON, `"m<map_version>-csv"` for CSV; either works in a '
    "write's If-Match.",
    responses={200: {"content": {"text/csv": {}}}, **_CONDITIONAL_READ},
)
def get_led_map(
    venue_id: DbId,
    session: SessionDep,
    _key: ViewerKey,
    conditions: ConditionsDep,
    format: Annotated[Literal["json", "csv"], Query(description="Export format.")] = "json",
) -> Response:
    venue, leds = led_service.get_led_map(session, venue_id)
    etag = map_etag(venue.map_version, format)
    what = f"the LED map of venue {venue_id}"
    if conditions.not_modified(what=what, map_version=venue.map_version, representation=format):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers={"ETag": etag})
    if format == "csv":
        return Response(
            leds_to_csv(leds),
            media_type="text/csv; charset=utf-8",
            headers={
                "ETag": etag,
                "Content-Disposition": f'attachment; filename="venue-{venue_id}-leds-v{venue.map_version}.csv"',
            },
        )
    body = _map_read(venue_id, venue.map_version, leds)
    return Response(body.model_dump_json(), media_type="application/json", headers={"ETag": etag})


@router.put(
    "",
    response_model=LedMapRead,
    summary="Replace (import) the whole LED map atomically — JSON or CSV; needs If-Match",
    openapi_extra=_LED_MAP_BODY,
    responses={**_PRECONDITION_FAILED, 428: {"description": "If-Match missing"}},
)
async def replace_led_map(
    venue_id: DbId,
    request: Request,
    response: Response,
    session: SessionDep,
    settings: SettingsDep,
    _key: AdminKey,
    conditions: ConditionsDep,
) -> LedMapRead:
    raw = await request.body()
    content_type = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    max_leds = settings.max_leds_per_venue
    leds = await run_in_threadpool(_parse_led_map_body, raw, content_type, session, venue_id, max_leds)
    venue, stored = await run_in_threadpool(
        partial(led_service.replace_led_map, max_leds=max_leds),
        session,
        venue_id,
        leds,
        conditions.for_write(),
    )
    response.headers["ETag"] = map_etag(venue.map_version)
    return _map_read(venue_id, venue.map_version, stored)


def _parse_led_map_body(
    raw: bytes, content_type: str, session: Session, venue_id: int, max_leds: int
) -> list[dict[str, Any]]:
    """The LEDs of a whole-map body, JSON or CSV, validated by :class:`LedCreate` (422 naming each error).

    A map longer than ``max_leds`` is refused before its LEDs are validated one by one.
    """
    if content_type in ("application/json", "application/merge-patch+json") or content_type.endswith("+json"):
        try:
            data = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise InvalidInput(f"the body is not valid JSON: {error}") from error
        if isinstance(data, list):  # a bare list of LEDs is accepted too
            data = {"leds": data}
        if isinstance(data, dict) and isinstance(data.get("leds"), list):
            led_service.check_map_size(len(data["leds"]), max_leds, venue_id=venue_id)
        try:
            parsed = LedMapPut.model_validate(data)
        except ValidationError as error:
            raise RequestValidationError(
                [{**e, "loc": ("body", *e["loc"])} for e in error.errors()]
            ) from error
        return [led.model_dump() for led in parsed.leds]
    if content_type in ("text/csv", "application/csv", "text/plain"):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as error:
            raise InvalidInput(f"the CSV is not UTF-8 text (byte {error.start})") from error
        default_scheme = get_venue(session, venue_id).default_beacon_scheme
        rows = parse_led_csv(text, default_scheme=default_scheme, max_rows=max_leds, venue_id=venue_id)
        adapter = TypeAdapter(LedCreate)
        leds, errors = [], []
        for line, fields in rows:
            try:
                leds.append(adapter.validate_python(fields).model_dump())
            except ValidationError as error:
                for item in error.errors():
                    column = ".".join(str(p) for p in item["loc"]) or "row"
                    errors.append({"line": line, "column": column, "message": item["msg"]})
        if errors:
            summary = "; ".join(f"line {e['line']}, {e['column']}: {e['message']}" for e in errors[:5])
            raise InvalidInput(f"{len(errors)} error(s) in the CSV: {summary}", errors=errors)
        return leds
    raise UnsupportedMediaType(f"send the LED map as application/json or text/csv, not {content_type!r}")


@router.post(
    "",
    response_model=LedRead,
    status_code=status.HTTP_201_CREATED,
    summary="Add one LED (If-Match optional)",
    responses=_PRECONDITION_FAILED,
)
def create_led(
    venue_id: DbId,
    body: LedCreate,
    response: Response,
    session: SessionDep,
    settings: SettingsDep,
    _key: AdminKey,
    conditions: ConditionsDep,
) -> LedRead:
    led, map_version = led_service.create_led(
        session, venue_id, body.model_dump(), conditions.for_write(), max_leds=settings.max_leds_per_venue
    )
    response.headers["ETag"] = map_etag(map_version)
    return LedRead.model_validate(led)


@router.post(
    "/calibrate",
    response_model=CalibrationRead,
    responses=_PRECONDITION_FAILED,
    summary="Fit each LED's photodiode gain K and order m from a survey at known positions",
    description="Stores the fit (bumping the map version) when `apply` and every LED could be fitted.",
)
def calibrate_leds(
    venue_id: DbId,
    body: CalibrationRequest,
    session: SessionDep,
    _key: AdminKey,
    conditions: ConditionsDep,
    response: Response,
) -> CalibrationRead:
    from app.services import pd_fixes

    survey = [
        pd_fixes.SurveyPoint(
            position_m=(p.x_m, p.y_m, p.z_m),
            readings=[m.to_reading() for m in p.measurements],
        )
        for p in body.survey
    ]
    preconditions = conditions.for_write()
    # The map stays locked from before the LEDs are read until the fit is stored, so the fit is made
    # from the map it is stored in (a concurrent write waits; none can slip in between): 412/404 come
    # first, and a write without If-Match is serialised, never refused.
    with locked_map(session, venue_id, preconditions):
        result = pd_fixes.calibrate_venue(
            session, venue_id, survey, fov_deg=body.fov_deg, apply=body.apply, if_match=preconditions
        )
        session.rollback()  # ends the transaction if nothing was stored (calibrate_venue commits a fit)
    response.headers["ETag"] = map_etag(result.map_version)
    return CalibrationRead.model_validate(result)


@router.get(
    "/{led_id:id}",
    response_model=LedRead,
    summary="Read one LED",
    description='ETag `"m<map_version>-json"`: the version of the map the LED is in; send it back in a '
    "PATCH's or DELETE's If-Match.",
    responses=_CONDITIONAL_READ,
)
def get_led(
    venue_id: DbId, led_id: DbId, session: SessionDep, _key: ViewerKey, conditions: ConditionsDep
) -> Response:
    led, map_version = led_service.read_led(session, venue_id, led_id)
    etag = map_etag(map_version)
    what = f"LED {led_id} of venue {venue_id}"
    if conditions.not_modified(what=what, map_version=map_version, representation="json"):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers={"ETag": etag})
    body = LedRead.model_validate(led)
    return Response(body.model_dump_json(), media_type="application/json", headers={"ETag": etag})


@router.patch(
    "/{led_id:id}",
    response_model=LedRead,
    summary="Change one LED (If-Match optional)",
    description="A change that changes nothing keeps the map version (and its ETags); a stale If-Match is "
    "412 for it all the same.",
    responses=_PRECONDITION_FAILED,
)
def update_led(
    venue_id: DbId,
    led_id: DbId,
    body: LedUpdate,
    response: Response,
    session: SessionDep,
    _key: AdminKey,
    conditions: ConditionsDep,
) -> LedRead:
    changes = body.model_dump(exclude_unset=True)
    led, map_version = led_service.update_led(session, venue_id, led_id, changes, conditions.for_write())
    response.headers["ETag"] = map_etag(map_version)
    return LedRead.model_validate(led)


@router.delete(
    "/{led_id:id}",
    status_code=status.HTTP_204_NO_CONTENT,
    summary="Remove one LED (If-Match optional)",
    responses=_PRECONDITION_FAILED,
)
def delete_led(
    venue_id: DbId, led_id: DbId, session: SessionDep, _key: AdminKey, conditions: ConditionsDep
) -> Response:
    led_service.delete_led(session, venue_id, led_id, conditions.for_write())
    return Response(status_code=status.HTTP_204_NO_CONTENT)


add_head_routes(router)
