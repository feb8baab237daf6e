"""The OpenAPI document: FastAPI's, completed with what generated clients and readers need.

FastAPI's document is post-processed here, in this one module, from the routes as they are when the
document is built (so it follows the routes, dependencies and middleware as they change):

* **operationIds**: :data:`OPERATION_IDS` names every route with a camelCase verb-noun id
  (``listVenues``, ``createCameraFix``); a ``HEAD`` operation of a route gets ``head…``.
* **errors**: every operation declares the statuses it can answer, each ``application/problem+json``
  with the ``Problem`` schema. Most follow from the route itself (:func:`route_error_statuses`): an
  API-key dependency → 401 (and 403 unless every role may call it), path ids → 404, the If-Match /
  If-None-Match dependency → 412, a request body → 400 / 408 / 413, any input → 422, a database session
  → 503 with ``Retry-After``. What only a service knows (409 conflicts, 415, 428) is in
  :data:`SERVICE_ERRORS`.
* **headers**: ``ETag`` on the LED-map and path-graph responses (:data:`ETAG_RESPONSES`), typed
  ``If-Match`` / ``If-None-Match`` parameters (``If-Match`` required where a missing one is 428),
  ``Retry-After`` on 503, ``WWW-Authenticate`` on 401.
* **schemas**: readable names for FastAPI's generated body schemas (:data:`BODY_SCHEMA_NAMES`), the
  camera upload's JSON ``params`` part (:func:`_multipart_parts`), PATCH fields nullable only where the
  update model accepts null, typed health bodies (:data:`UNTYPED_BODIES`), the LED map as CSV, and the
  "exactly one of these fields" rules of request models (:data:`EXACTLY_ONE_OF`).

``tests/api/test_openapi_contract.py`` checks each of these against the running service, and
``tests/api/test_generated_client.py`` that a client generated from the document works.
"""

from __future__ import annotations

import copy
import itertools
import re
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import fastapi.routing
from fastapi import FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel, Field
from pydantic.json_schema import models_json_schema

PROBLEM_MEDIA_TYPE = "application/problem+json"
SCHEMA_REF = "#/components/schemas/{model}"

#: route name (the endpoint function's name) -> operationId; a route missing here gets its name in camelCase
OPERATION_IDS: dict[str, str] = {
    # health
    "healthz": "getLiveness",
    "readyz": "getReadiness",
    "metrics": "getMetrics",
    # API keys
    "list_keys": "listApiKeys",
    "create_key": "createApiKey",
    "get_key": "getApiKey",
    "revoke_key": "revokeApiKey",
    # venues
    "list_venues": "listVenues",
    "create_venue": "createVenue",
    "get_venue": "getVenue",
    "update_venue": "updateVenue",
    "delete_venue": "deleteVenue",
    # LED maps
    "get_led_map": "getLedMap",
    "replace_led_map": "replaceLedMap",
    "create_led": "createLed",
    "calibrate_leds": "calibrateLeds",
    "get_led": "getLed",
    "update_led": "updateLed",
    "delete_led": "deleteLed",
    # controllers
    "list_controllers": "listControllers",
    "create_controller": "createController",
    "get_controller": "getController",
    "update_controller": "updateController",
    "delete_controller": "deleteController",
    # camera profiles and stereo rigs
    "list_profiles": "listCameraProfiles",
    "create_profile": "createCameraProfile",
    "get_profile": "getCameraProfile",
    "update_profile": "updateCameraProfile",
    "delete_profile": "deleteCameraProfile",
    "list_rigs": "listStereoRigs",
    "create_rig": "createStereoRig",
    "get_rig": "getStereoRig",
    "update_rig": "updateStereoRig",
    "delete_rig": "deleteStereoRig",
    "calibrate_profile": "calibrateCameraProfile",
    # fixes
    "camera_fix": "createCameraFix",
    "pd_fix": "createPdFix",
    "stereo_fix": "createStereoFix",
    # navigation
    "get_paths": "getPathGraph",
    "put_paths": "replacePathGraph",
    "generate_paths": "generatePathGraph",
    "plan_route": "planRoute",
    # live positioning
    "venue_events": "watchLocationEvents",
    "venue_devices": "listDevices",
    "smooth_track": "smoothTrack",
    # provisioning
    "create_provisioning_job": "createProvisioningJob",
    "list_provisioning_jobs": "listProvisioningJobs",
    "get_provisioning_job": "getProvisioningJob",
    "identify_controller": "identifyController",
}

#: operationId -> name of the request-body schema FastAPI generates for it (``Body_<unique id>``)
BODY_SCHEMA_NAMES: dict[str, str] = {
    "createCameraFix": "CameraFixUpload",
    "createStereoFix": "StereoFixUpload",
}

_DUPLICATE_NAME = "A {what} with this name already exists"
#: what a service refuses beyond what the route's shape implies: operationId -> {status: why}. A status
#: listed here that the route also implies (404, 413 …) takes this, more specific, description.
SERVICE_ERRORS: dict[str, dict[int, str]] = {
    "createVenue": {409: _DUPLICATE_NAME.format(what="venue")},
    "updateVenue": {
        409: "A venue with this name already exists, or the new size would leave LEDs or path nodes outside it",
    },
    "replaceLedMap": {
        409: "Two LEDs share a beacon, CDMA code or controller channel (or one is in use elsewhere)",
        415: "The body is neither application/json nor text/csv",
        422: "Invalid input: a field, an LED outside the venue, a broken CSV line (each listed in `errors`) "
        "or more LEDs than VLP_MAX_LEDS_PER_VENUE",
        428: "If-Match missing: replacing a whole map needs the map's ETag (or `*`)",
    },
    "createLed": {
        409: "The beacon, CDMA code or controller channel is taken, or the venue already holds "
        "VLP_MAX_LEDS_PER_VENUE LEDs"
    },
    "updateLed": {409: "The beacon, CDMA code or controller channel is taken"},
    "calibrateLeds": {404: "No such venue, or a survey reading names an LED the venue does not have"},
    "createController": {409: _DUPLICATE_NAME.format(what="controller")},
    "updateController": {409: _DUPLICATE_NAME.format(what="controller")},
    "deleteController": {409: "LEDs are still wired to the controller"},
    "createCameraProfile": {409: _DUPLICATE_NAME.format(what="camera profile")},
    "updateCameraProfile": {409: _DUPLICATE_NAME.format(what="camera profile")},
    "deleteCameraProfile": {409: "A stereo rig uses the camera profile"},
    "createStereoRig": {409: _DUPLICATE_NAME.format(what="stereo rig")},
    "updateStereoRig": {409: _DUPLICATE_NAME.format(what="stereo rig")},
    "calibrateCameraProfile": {
        404: "No such camera profile",
        409: "The profile's image size or readout changed while the photos were processed",
        412: "If-Match names none of the profile's current ETags; nothing was written",
        413: "Body over VLP_MAX_UPLOAD_BYTES, too many parts, or an image over VLP_MAX_IMAGE_PIXELS",
        422: "Invalid input: a field (listed in `errors`), images of different sizes, a part that does not "
        "decode, no usable frame (`frames` lists each one's reason) or too few chessboard views (`chessboards`)",
    },
    "createCameraFix": {
        404: "No such venue or camera profile",
        413: "Body over VLP_MAX_UPLOAD_BYTES, or an image over VLP_MAX_IMAGE_PIXELS",
    },
    "createPdFix": {404: "No such venue, or a measurement names an LED the venue does not have"},
    "createStereoFix": {
        404: "No such venue or stereo rig",
        413: "Body over VLP_MAX_UPLOAD_BYTES, or an image over VLP_MAX_IMAGE_PIXELS",
        422: "Invalid input: a field, a frame that does not decode, frames of different sizes or not the rig's "
        "cameras' sizes, or capture times further apart than the rig's max_sync_skew_ms",
    },
    "createApiKey": {
        404: "A venue of `venue_ids` does not exist",
        422: "Invalid input: a field, an expiry not in the future, or a venue scope on an admin key",
    },
    "revokeApiKey": {409: "It is the last active admin key: create another admin key first"},
    "getPathGraph": {404: "No such venue, or it has no path graph yet"},
    "planRoute": {404: "No such venue or target LED, beacon or node, or the venue has no path graph"},
    "createProvisioningJob": {422: "Invalid input: a field, or an LED id that is not one of the venue's"},
    "getProvisioningJob": {404: "No such venue, or no such job of the venue"},
    "identifyController": {
        502: "The controller cannot be reached (connection refused or lost, address refused by this server's "
        "VLP_CONTROLLER_* allowlist) or answered with nonsense or a refusal",
        504: "The controller did not answer within VLP_CONTROLLER_REPLY_TIMEOUT_S, after every retry",
    },
}

#: operationId -> the 2xx/3xx statuses whose response carries the venue map's ETag
ETAG_RESPONSES: dict[str, tuple[int, ...]] = {
    "getLedMap": (200, 304),
    "getLed": (200, 304),
    "replaceLedMap": (200,),
    "createLed": (201,),
    "updateLed": (200,),
    "calibrateLeds": (200,),
    "getPathGraph": (200, 304),
    "replacePathGraph": (200,),
    "generatePathGraph": (200,),
}

#: generic description of each error status an operation may declare
ERROR_DESCRIPTIONS: dict[int, str] = {
    400: "Malformed body: not parseable (bad JSON bytes, a broken multipart body) or nested too deeply",
    401: "Missing, unknown or revoked API key",
    403: "The key's role may not do this",
    404: "No such record",
    408: "The request body did not arrive within VLP_REQUEST_BODY_TIMEOUT_S",
    409: "Conflicts with stored data",
    412: "If-Match or If-None-Match failed: the map is not (or is) at that version; nothing was written",
    413: "Body over VLP_MAX_BODY_BYTES",
    415: "Unsupported body media type",
    422: "Invalid input: each bad field is listed in `errors`",
    428: "Precondition header required",
    502: "A transmitter controller could not be reached or answered wrongly",
    504: "A transmitter controller did not answer in time",
    503: "The database is unavailable (unreachable, locked, too slow or out of connections); retry after "
    "`Retry-After` seconds",
    429: "The API key is over its rate limit (VLP_RATE_LIMIT_PER_MINUTE or the key's own); retry after "
    "`Retry-After` seconds",
}
_WORKER_BUSY = (
    "The database is unavailable, or this worker already runs VLP_MAX_HEAVY_REQUESTS image fixes or "
    "calibrations (refused before the body is read); retry after `Retry-After` seconds"
)
_UPLOAD_TOO_LARGE = "Body over VLP_MAX_UPLOAD_BYTES"
#: descriptions FastAPI writes by itself: a route that leaves one of these has not described the status
_FASTAPI_DESCRIPTIONS = frozenset({"", "Validation Error", "Successful Response", "Additional Response"})

HEADERS: dict[str, dict[str, Any]] = {
    "ETag": {
        "description": "The entity tag of the venue map's representation (it names the map version): send "
        "it back in If-Match (a write) or If-None-Match (a read).",
        "required": True,
        "schema": {"type": "string"},
    },
    "Retry-After": {
        "description": "Seconds to wait before retrying (VLP_DATABASE_RETRY_AFTER_S after a database fault, "
        "VLP_HEAVY_RETRY_AFTER_S for a full worker, the rest of the minute for a rate limit).",
        "schema": {"type": "integer", "minimum": 0},
    },
    "WWW-Authenticate": {
        "description": 'The authentication scheme: `ApiKey header="X-API-Key"`.',
        "schema": {"type": "string"},
    },
}


# --- bodies FastAPI cannot type by itself -------------------------------------------------------------


class Liveness(BaseModel):
    """``GET /healthz``: the process answers."""

    status: Literal["ok"]
    version: str = Field(description="The service version.")


class Readiness(BaseModel):
    """``GET /readyz`` when ready: the database answers and is migrated."""

    status: Literal["ready"]
    database: str = Field(description="The database dialect, e.g. `sqlite` or `postgresql`.")
    schema_revision: str = Field(description="The Alembic revision of the database schema.")


class NotReady(BaseModel):
    """``GET /readyz`` when not ready (503): what failed. Probes read the status; it is not a problem+json."""

    status: Literal["unavailable"]
    database: str = Field(description="`unreachable`, `not migrated` or `timeout`.")
    reason: str | None = Field(None, description="Why the service is not ready.")


#: (operationId, status) -> the model of a JSON body the route returns untyped (a dict, a JSONResponse).
#: A 2xx entry applies only while the route's own schema is untyped (a route that declares a model keeps
#: it); an error entry declares that status with this body instead of a problem.
UNTYPED_BODIES: dict[tuple[str, int], type[BaseModel]] = {
    ("getLiveness", 200): Liveness,
    ("getReadiness", 200): Readiness,
    ("getReadiness", 503): NotReady,
}


#: request schemas whose model validator wants exactly one of some fields given (not null): schema name ->
#: the fields (their JSON names). JSON Schema's ``oneOf`` would say it too, but code generators turn a
#: ``oneOf`` into a union of partial models; a ``not`` is ignored by them and enforced by validators.
EXACTLY_ONE_OF: dict[str, tuple[str, ...]] = {
    "CameraFixRequest": ("camera_profile_id", "camera"),
    "PdFixRequest": ("measurements", "samples"),
    "PowerMeasurement": ("led_id", "beacon"),
    "RouteRequest": ("from", "from_fix"),
    "RouteTargetIn": ("led_id", "beacon", "node", "point"),
}


def exactly_one_of(fields: tuple[str, ...]) -> dict[str, Any]:
    """A JSON schema (a ``not``) admitting objects in which exactly one of ``fields`` is given and not null."""
    given = {"not": {"type": "null"}}
    neither: dict[str, Any] = {"properties": {field: {"type": "null"} for field in fields}}
    pairs = [
        {"required": [a, b], "properties": {a: given, b: given}} for a, b in itertools.combinations(fields, 2)
    ]
    return {"not": {"anyOf": [neither, *pairs]}}


def _multipart_parts() -> dict[str, dict[str, type[BaseModel] | str]]:
    """operationId -> multipart part -> its JSON model, or the content types a file part may carry."""
    from app.api.schemas.camera_fixes import CameraFixRequest
    from app.api.schemas.stereo_fixes import StereoFixRequest

    return {
        "createCameraFix": {
            "params": CameraFixRequest,
            "frame": "image/jpeg, image/png, application/octet-stream",
        },
        "createStereoFix": {
            "params": StereoFixRequest,
            "left": "image/jpeg, image/png",
            "right": "image/jpeg, image/png",
        },
    }


# --- building the document ----------------------------------------------------------------------------


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` build (once) and return the completed document."""
    app.openapi = lambda: build_openapi(app)  # type: ignore[method-assign]


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's OpenAPI document of ``app``, completed as the module docstring lists (cached on the app)."""
    if app.openapi_schema:
        return app.openapi_schema
    from app.api.schemas.common import Problem
    from app.api.schemas.fixes import FixRead
    from app.api.schemas.leds import LedMapPut

    with warnings.catch_warnings():
        # FastAPI's own ids repeat on a route serving GET and HEAD; they are all replaced below
        warnings.filterwarnings("ignore", message="Duplicate Operation ID")
        schema = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
    multipart_parts = _multipart_parts()
    shared: list[tuple[type[BaseModel], Literal["validation", "serialization"]]] = [
        (Problem, "serialization"),
        (FixRead, "serialization"),
        (LedMapPut, "validation"),
        *((model, "serialization") for model in UNTYPED_BODIES.values()),
        *(
            (part, "validation")
            for parts in multipart_parts.values()
            for part in parts.values()
            if isinstance(part, type)
        ),
    ]
    _, extra = models_json_schema(shared, ref_template=SCHEMA_REF)
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, definition in extra.get("$defs", {}).items():
        components.setdefault(name, definition)

    for operation in operations(app, schema):
        _name_operation(schema, operation)
        _complete_parameters(operation)
        _complete_success_responses(operation)
        _declare_errors(operation)
        _describe_multipart(schema, operation, multipart_parts.get(operation.key, {}))
        _drop_refused_nulls(schema, operation)
    _state_exactly_one_of(schema)
    _drop_unused_fastapi_schemas(schema)
    app.openapi_schema = schema
    return schema


@dataclass(frozen=True)
class Operation:
    """One operation of the document with the route that serves it.

    Attributes
    ----------
    path, method
        Where it is in ``paths`` (``method`` in lower case).
    route
        The FastAPI route (or route context) serving it.
    operation_id
        Its operationId; ``key`` is the route's own id, which the tables are keyed by (a ``HEAD``
        operation shares its ``GET`` route's key).
    spec
        The operation object of the document (edited in place).
    """

    path: str
    method: str
    route: Any
    operation_id: str
    key: str
    spec: dict[str, Any]


def operations(app: FastAPI, schema: dict[str, Any]) -> Iterator[Operation]:
    """Every documented operation of ``app`` with its route, in route order."""
    for route in api_routes(app.routes):
        key = route_operation_id(route.name)
        for method in sorted(route.methods):
            spec = schema.get("paths", {}).get(route.path_format, {}).get(method.lower())
            if spec is not None:
                operation_id = key if method != "HEAD" else head_operation_id(key)
                yield Operation(route.path_format, method.lower(), route, operation_id, key, spec)


def api_routes(routes: Iterable[Any]) -> Iterator[Any]:
    """The FastAPI routes in the document, flattened through included routers (FastAPI ≥ 0.16x nests them)."""
    flatten: Callable[[Any], Iterable[Any]] = getattr(fastapi.routing, "iter_route_contexts", iter)
    for route in flatten(list(routes)):
        original = getattr(route, "original_route", route)
        if isinstance(original, fastapi.routing.APIRoute) and route.include_in_schema:
            yield route


def route_operation_id(route_name: str) -> str:
    """The operationId of the route named ``route_name``: :data:`OPERATION_IDS`, else the name in camelCase."""
    if route_name in OPERATION_IDS:
        return OPERATION_IDS[route_name]
    first, *rest = route_name.split("_")
    return first + "".join(part[:1].upper() + part[1:] for part in rest)


def head_operation_id(operation_id: str) -> str:
    """The id of the HEAD operation of a GET route: its verb becomes ``head`` (``getLedMap`` → ``headLedMap``)."""
    verb = re.match(r"[a-z]*", operation_id)
    return "head" + operation_id[verb.end() if verb else 0 :]


def _name_operation(schema: dict[str, Any], operation: Operation) -> None:
    """Set the operationId and rename FastAPI's ``Body_<unique id>`` schema of the operation's body."""
    operation.spec["operationId"] = operation.operation_id
    for media in operation.spec.get("requestBody", {}).get("content", {}).values():
        ref = media.get("schema", {}).get("$ref", "")
        old = ref.rsplit("/", 1)[-1]
        if not old.startswith("Body_"):
            continue
        key = operation.key
        new = BODY_SCHEMA_NAMES.get(key) or key[:1].upper() + key[1:] + "Body"
        _rename_schema(schema, old, new)


def _rename_schema(schema: dict[str, Any], old: str, new: str) -> None:
    components = schema["components"]["schemas"]
    if old not in components:
        return
    definition = components.pop(old)
    definition["title"] = new
    components[new] = definition
    old_ref, new_ref = SCHEMA_REF.format(model=old), SCHEMA_REF.format(model=new)
    for node in _walk(schema):
        if node.get("$ref") == old_ref:
            node["$ref"] = new_ref


def _walk(node: Any) -> Iterator[dict[str, Any]]:
    """Every JSON object inside ``node``, ``node`` included."""
    if isinstance(node, dict):
        yield node
        for value in node.values():
            yield from _walk(value)
    elif isinstance(node, list):
        for value in node:
            yield from _walk(value)


# --- parameters ---------------------------------------------------------------------------------------


def if_match_pattern() -> str | None:
    """A regular expression matching exactly the If-Match values the server reads (``*`` or entity tags).

    :mod:`app.api.http_semantics` reads ``*`` or an RFC 9110 list of entity tags (§5.6.1: elements
    separated by commas with optional whitespace, empty elements allowed); anything else is 422. The
    pattern is ``IF_MATCH_PATTERN`` when that module publishes one, else it is built from the module's
    own expressions of one entity tag and of a list separator, so the document follows the parser.
    None when neither is there.
    """
    from app.api import http_semantics

    published = getattr(http_semantics, "IF_MATCH_PATTERN", None)
    if isinstance(published, str):
        return published
    tag = getattr(http_semantics, "_ENTITY_TAG", None)
    separator = getattr(http_semantics, "_LIST_SEPARATOR", None)
    if not (isinstance(tag, re.Pattern) and isinstance(separator, re.Pattern)):
        return None
    t, s = f"(?:{tag.pattern})", f"(?:{separator.pattern})"
    comma = r"[ \t]*,[ \t]*(?:,[ \t]*)*"  # a separator holding at least one comma: between two tags
    return rf"^[ \t]*(?:\*|{s}(?:{t}{comma})*(?:{t}{s})?)[ \t]*$"


def _complete_parameters(operation: Operation) -> None:
    """Canonical, typed If-Match / If-None-Match headers; If-Match required where its absence is 428."""
    needs_if_match = 428 in SERVICE_ERRORS.get(operation.key, {})
    for parameter in operation.spec.get("parameters", []):
        if parameter.get("in") != "header":
            continue
        name = str(parameter.get("name", "")).lower()
        if name not in ("if-match", "if-none-match"):
            continue
        parameter["name"] = "If-Match" if name == "if-match" else "If-None-Match"
        typed: dict[str, Any] = {"type": "string", "title": parameter["name"]}
        if "description" in parameter:
            typed["description"] = parameter["description"]
        pattern = if_match_pattern() if name == "if-match" else None
        if pattern is not None:
            typed["pattern"] = pattern
        parameter["schema"] = typed
        if name == "if-match" and needs_if_match:
            parameter["required"] = True


# --- success responses --------------------------------------------------------------------------------


def _complete_success_responses(operation: Operation) -> None:
    """ETag headers, typed bodies of untyped routes and a schema for the CSV export."""
    responses = operation.spec.setdefault("responses", {})
    for status in ETAG_RESPONSES.get(operation.key, ()):
        if str(status) in responses:
            responses[str(status)].setdefault("headers", {})["ETag"] = copy.deepcopy(HEADERS["ETag"])
    for (key, status), model in UNTYPED_BODIES.items():
        if key != operation.key or status >= 400:
            continue
        media = responses.get(str(status), {}).get("content", {}).get("application/json")
        if media is not None and "$ref" not in media.get("schema", {}):
            media["schema"] = {"$ref": SCHEMA_REF.format(model=model.__name__)}
    csv_body = operation.spec.get("requestBody", {}).get("content", {}).get("text/csv")
    if csv_body is not None:
        # the bytes of a CSV file: generated clients send it as a file (openapi-python-client with
        # ``content_type_overrides: {text/csv: application/octet-stream}``) rather than as JSON text
        csv_body["schema"] = {
            **csv_body.get("schema", {"type": "string"}),
            "format": "binary",
            "description": "The LED map as a UTF-8 CSV file: a header line naming the columns, one LED a line.",
        }
    csv_example = (csv_body or {}).get("example")
    for status, response in responses.items():
        csv = response.get("content", {}).get("text/csv")
        if status.startswith("2") and csv is not None and not csv.get("schema"):
            csv["schema"] = {"type": "string", "description": "The LED map as CSV (`?format=csv`)."}
            if csv_example:
                csv["example"] = csv_example


# --- error responses ----------------------------------------------------------------------------------


def _dependency_calls(dependant: Dependant) -> Iterator[Any]:
    for sub in dependant.dependencies:
        if sub.call is not None:
            yield sub.call
        yield from _dependency_calls(sub)


def _header_names(dependant: Dependant) -> set[str]:
    """The request headers a route reads through parameters (its own and its dependencies'), lower case."""
    names = {
        str(getattr(f, "alias", None) or f.name).lower().replace("_", "-") for f in dependant.header_params
    }
    for sub in dependant.dependencies:
        names |= _header_names(sub)
    return names


def route_error_statuses(operation: Operation) -> dict[int, str]:
    """The error statuses an operation can answer, with descriptions: what its route implies + services'.

    ===========================================================  ==============================
    the route …                                                  may answer
    ===========================================================  ==============================
    depends on an API key (:func:`app.api.deps.require_role`)    401, 429; 403 unless every role
                                                                 may and it has no ``venue_id``
    has path parameters (record ids)                             404
    reads If-Match or If-None-Match                              412
    takes a request body (malformed, too slow, too large)        400, 408, 413
    takes any parameter or a body                                422
    opens a database session (:func:`app.api.deps.get_session`)  503
    or needs a key (read from the database unless cached)
    is heavy work (:func:`app.api.auth_gate.heavy_work`)          503 (the worker is full)
    ===========================================================  ==============================

    plus the statuses its decorator declares and :data:`SERVICE_ERRORS`.
    """
    from app.api.auth_gate import dependency_role
    from app.api.deps import get_session
    from app.services.api_keys import GRANTS, ROLES

    route, spec = operation.route, operation.spec
    calls = set(_dependency_calls(route.dependant))
    has_body = "requestBody" in spec
    statuses: dict[int, str] = {}
    role = dependency_role(route.dependant)
    if role is not None:
        statuses[401] = ERROR_DESCRIPTIONS[401]
        if set(ROLES) - GRANTS[role]:
            article = "an" if role[:1] in "aeiou" else "a"
            statuses[403] = (
                f"The key's role may not do this: it needs {article} {role} key (or a higher role)"
            )
        if "venue_id" in {p.name for p in route.dependant.path_params}:  # a venue-scoped key elsewhere
            scoped = "the key is limited to other venues"
            statuses[403] = f"{statuses[403]}, or {scoped}" if 403 in statuses else scoped.capitalize()
        statuses[429] = ERROR_DESCRIPTIONS[429]
    if route.dependant.path_params:
        statuses[404] = ERROR_DESCRIPTIONS[404]
    if _header_names(route.dependant) & {"if-match", "if-none-match"}:
        statuses[412] = ERROR_DESCRIPTIONS[412]
    if has_body:
        multipart = "multipart/form-data" in spec["requestBody"].get("content", {})
        statuses[400] = ERROR_DESCRIPTIONS[400]
        statuses[408] = ERROR_DESCRIPTIONS[408]
        statuses[413] = _UPLOAD_TOO_LARGE if multipart else ERROR_DESCRIPTIONS[413]
    if spec.get("parameters") or has_body:
        statuses[422] = ERROR_DESCRIPTIONS[422]
    if get_session in calls or role is not None:  # a key not cached yet is read from the database
        statuses[503] = ERROR_DESCRIPTIONS[503]
    if getattr(route.endpoint, "vlp_heavy_work", False):
        statuses[503] = _WORKER_BUSY
    for status, response in spec.get("responses", {}).items():  # what the route's decorator declares
        if status.isdigit() and int(status) >= 400:
            declared = response.get("description", "")
            if declared not in _FASTAPI_DESCRIPTIONS:
                statuses[int(status)] = declared
            else:
                statuses.setdefault(int(status), ERROR_DESCRIPTIONS.get(int(status), declared))
    statuses.update(SERVICE_ERRORS.get(operation.key, {}))
    for key, status in UNTYPED_BODIES:
        if key == operation.key and status >= 400:
            statuses.setdefault(status, ERROR_DESCRIPTIONS.get(status, "Error"))
    return dict(sorted(statuses.items()))


def _declare_errors(operation: Operation) -> None:
    """Replace the operation's 4xx/5xx responses by :func:`route_error_statuses`, each a problem+json."""
    statuses = route_error_statuses(operation)
    responses = operation.spec.setdefault("responses", {})
    for status in [s for s in responses if s.isdigit() and int(s) >= 400]:
        del responses[status]
    for status, description in statuses.items():
        response: dict[str, Any] = {"description": description}
        model = UNTYPED_BODIES.get((operation.key, status))
        if model is not None:  # a body of its own (readiness probes), not a problem
            response["content"] = {
                "application/json": {"schema": {"$ref": SCHEMA_REF.format(model=model.__name__)}}
            }
        else:
            response["content"] = {
                PROBLEM_MEDIA_TYPE: {"schema": {"$ref": SCHEMA_REF.format(model="Problem")}}
            }
        if status == 401:
            response["headers"] = {"WWW-Authenticate": copy.deepcopy(HEADERS["WWW-Authenticate"])}
        elif status in (429, 503):
            response["headers"] = {"Retry-After": copy.deepcopy(HEADERS["Retry-After"])}
        responses[str(status)] = response


# --- request bodies -----------------------------------------------------------------------------------


def _describe_multipart(
    schema: dict[str, Any], operation: Operation, parts: dict[str, type[BaseModel] | str]
) -> None:
    """Type a multipart body's parts: a JSON part gets its model and ``application/json`` encoding."""
    media = operation.spec.get("requestBody", {}).get("content", {}).get("multipart/form-data")
    if media is None or not parts:
        return
    name = media.get("schema", {}).get("$ref", "").rsplit("/", 1)[-1]
    body = schema["components"]["schemas"].get(name)
    if body is None:
        return
    encoding = media.setdefault("encoding", {})
    for part, kind in parts.items():
        prop = body.get("properties", {}).get(part)
        if prop is None:
            continue
        if isinstance(kind, str):
            encoding[part] = {"contentType": kind}
            continue
        description = prop.get("description")
        body["properties"][part] = {"$ref": SCHEMA_REF.format(model=kind.__name__)}
        if description:
            body["properties"][part]["description"] = description
        encoding[part] = {"contentType": "application/json"}


def _drop_refused_nulls(schema: dict[str, Any], operation: Operation) -> None:
    """PATCH bodies: a field may be null in the document only if the update model accepts null for it.

    An :class:`~app.api.schemas.common.UpdateModel` declares each field ``X | None = None`` (left out =
    unchanged) but refuses an explicit null unless the field is in its ``NULLABLE`` set.
    """
    from app.api.schemas.common import UpdateModel

    body_field = getattr(operation.route, "body_field", None)
    model = getattr(getattr(body_field, "field_info", None), "annotation", None)
    if not (isinstance(model, type) and issubclass(model, UpdateModel)):
        return
    media = operation.spec.get("requestBody", {}).get("content", {}).get("application/json", {})
    name = media.get("schema", {}).get("$ref", "").rsplit("/", 1)[-1]
    definition = schema["components"]["schemas"].get(name)
    if definition is None:
        return
    by_key = {field.alias or field_name: field_name for field_name, field in model.model_fields.items()}
    for key, prop in definition.get("properties", {}).items():
        if by_key.get(key, key) not in model.NULLABLE:
            definition["properties"][key] = without_null(prop)


def without_null(prop: dict[str, Any]) -> dict[str, Any]:
    """The JSON schema ``prop`` with null no longer allowed (and no null default)."""
    result = {k: v for k, v in prop.items() if not (k == "default" and v is None)}
    if isinstance(result.get("type"), list):
        types = [t for t in result["type"] if t != "null"]
        result["type"] = types[0] if len(types) == 1 else types
    if "anyOf" in result:
        branches = [b for b in result.pop("anyOf") if b != {"type": "null"}]
        if len(branches) == 1:
            result = {**branches[0], **result}
        else:
            result["anyOf"] = branches
    return result


def _state_exactly_one_of(schema: dict[str, Any]) -> None:
    """Add :data:`EXACTLY_ONE_OF`'s rules to their schemas (unless a schema states a rule of its own).

    Every such schema says the rule in its description; the machine-readable ``not`` is left out of the
    schemas inside a multipart body (the camera upload's ``params``), whose binary part makes
    Schemathesis 4.32's coverage phase crash on any ``not`` next to it.
    """
    components = schema["components"]["schemas"]
    in_multipart = _schemas_reachable(schema, media_type="multipart/form-data")
    for name, fields in EXACTLY_ONE_OF.items():
        definition = components.get(name)
        if definition is None or {"not", "oneOf", "anyOf"} & set(definition):
            continue
        if not set(fields) <= set(definition.get("properties", {})):
            continue  # the fields changed: better no rule than a wrong one (the contract test notices)
        if name not in in_multipart:
            definition.update(exactly_one_of(fields))
        listed = ", ".join(f"`{field}`" for field in fields)
        rule = f"Give exactly one of {listed}."
        description = definition.get("description")
        definition["description"] = f"{description}\n\n{rule}" if description else rule


def _schemas_reachable(schema: dict[str, Any], *, media_type: str) -> set[str]:
    """The component schemas that request bodies of ``media_type`` refer to, directly or through others."""
    components = schema["components"]["schemas"]
    pending = [
        media
        for item in schema.get("paths", {}).values()
        for operation in item.values()
        for kind, media in operation.get("requestBody", {}).get("content", {}).items()
        if kind == media_type
    ]
    seen: set[str] = set()
    while pending:
        for node in _walk(pending.pop()):
            name = str(node.get("$ref", "")).rsplit("/", 1)[-1]
            if name in components and name not in seen:
                seen.add(name)
                pending.append(components[name])
    return seen


def _drop_unused_fastapi_schemas(schema: dict[str, Any]) -> None:
    """Remove FastAPI's validation-error schemas once nothing refers to them (problems replace them)."""
    components = schema["components"]["schemas"]
    own = ("HTTPValidationError", "ValidationError")
    rest = [
        {k: v for k, v in schema.items() if k != "components"},
        {k: v for k, v in components.items() if k not in own},
    ]
    used = {node["$ref"] for node in _walk(rest) if isinstance(node.get("$ref"), str)}
    for name in own:
        if name in components and SCHEMA_REF.format(model=name) not in used:
            del components[name]
