"""HTTP semantics the routes share: the map's entity tags, conditional requests, HEAD, id path segments.

**Entity tags** (RFC 9110 §8.8.3). A venue's map (its LEDs and path graph) has one version,
``map_version``; each representation gets its own strong ETag made from the version and the media
type: ``"m42-json"`` for JSON, ``"m42-csv"`` for CSV (:func:`map_etag`). Both name map version 42.

**Conditional requests** (RFC 9110 §13). :class:`Conditions` holds a request's If-Match and
If-None-Match as parsed entity tags and evaluates them two ways:

* a *read* (GET, HEAD) compares with the ETag of the representation it would send: If-Match strongly
  (a stale or weak tag → 412), then If-None-Match weakly (a listed current tag or ``*`` → 304). A
  client holding the CSV's tag is not told "not modified" for the JSON, whose bytes it never had.
* a *write* (:meth:`Conditions.for_write`) reduces them to the map versions they name, so the ETag
  of either representation works in If-Match: exporting the CSV and putting it back with the CSV's
  ETag is the normal way to edit a map.

A well-formed tag that is not one of ours (``"42"``, ``"abc"``) never matches; a malformed If-Match
(``7`` without quotes) is 422; a malformed If-None-Match is ignored.

**HEAD** (RFC 9110 §9.3.2): :func:`add_head_routes` gives every GET route of a router a HEAD twin with
the same endpoint, so HEAD answers with the same status and headers (ETag, Content-Type,
Content-Length); the server sends no body.

**Id path segments**: ``{venue_id:id}`` matches digits only, so ``/leds/calibrate`` never reaches
``/leds/{led_id:id}`` (a wrong method there is 405 with ``Allow``, a non-numeric id 404). An id too
large for the database converts to a number just out of range, which the id's validation refuses (422).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header
from fastapi.routing import APIRoute
from starlette.convertors import Convertor, register_url_convertor

from app.api.schemas.common import MAX_DB_ID
from app.errors import InvalidInput, PreconditionFailed
from app.services.venues import ETagList, Preconditions

#: a representation of the map: its ETag ends in the media type's short name
Representation = Literal["json", "csv"]

#: one entity-tag: optional weakness prefix, then a quoted opaque tag of etagc characters (RFC 9110 §8.8.3)
_ENTITY_TAG = re.compile(r'(W/)?"([\x21\x23-\x7e\x80-\xff]*)"')
#: the opaque tags :func:`map_etag` makes: a map version (1 … 2**53 - 1) and a representation
_MAP_TAG = re.compile(r"m([1-9][0-9]{0,18})-(json|csv)")
#: what may stand between (and around) the elements of a list: optional whitespace and commas (§5.6.1)
_LIST_SEPARATOR = re.compile(r"[ \t]*(?:,[ \t]*)*")


def _skip_separators(text: str, position: int) -> int:
    """The position after the list separators (whitespace, commas) at ``position``."""
    match = _LIST_SEPARATOR.match(text, position)
    return position if match is None else match.end()


def map_etag(map_version: int, representation: Representation = "json") -> str:
    """The strong ETag of one representation of a venue's map (or of an LED in it) at ``map_version``."""
    return f'"m{map_version}-{representation}"'


@dataclass(frozen=True)
class EntityTag:
    """One entity-tag of a conditional header: its opaque tag (between the quotes) and whether it is weak."""

    opaque: str
    weak: bool = False

    @property
    def map_version(self) -> int | None:
        """The map version this tag names, when it is one of ours (:func:`map_etag`); else None."""
        match = _MAP_TAG.fullmatch(self.opaque)
        if match is None:
            return None
        version = int(match.group(1))
        return version if version <= MAX_DB_ID else None


#: a parsed If-Match / If-None-Match: None (absent), "*" or the entity-tags listed
TagList = None | Literal["*"] | tuple[EntityTag, ...]


def parse_entity_tags(header: str, value: str | None, *, strict: bool) -> TagList:
    """Parse ``"*"`` or a comma-separated list of entity-tags (RFC 9110 §13.1.1, §5.6.1 lists).

    ``strict`` (If-Match): a malformed value is 422 (:class:`~app.errors.InvalidInput`). Otherwise
    (If-None-Match) a malformed value is ignored, as if the header were absent.
    """
    if value is None:
        return None
    text = value.strip(" \t")
    if text == "*":
        return "*"
    tags: list[EntityTag] = []
    position = _skip_separators(text, 0)
    while position < len(text):
        match = _ENTITY_TAG.match(text, position)
        following = _skip_separators(text, match.end()) if match else position
        if match is None or (following < len(text) and "," not in text[match.end() : following]):
            if strict:
                raise InvalidInput(
                    f'{header} must be "*" or a list of quoted ETags such as "m7-json", not {value!r}'
                )
            return None
        tags.append(EntityTag(opaque=match.group(2), weak=match.group(1) is not None))
        position = following
    return tuple(tags)


@dataclass(frozen=True)
class Conditions:
    """A request's If-Match and If-None-Match (RFC 9110 §13.1.1, §13.1.2), parsed."""

    if_match: TagList = None
    if_none_match: TagList = None

    def for_write(self) -> Preconditions:
        """The map versions the headers name, whatever the representation, for a write's preconditions.

        If-Match compares strongly, so its weak tags are left out (they never match); If-None-Match
        compares weakly, so its weak tags count.
        """
        return Preconditions(
            if_match=_versions(self.if_match, strong=True),
            if_none_match=_versions(self.if_none_match, strong=False),
        )

    def not_modified(self, *, what: str, map_version: int, representation: Representation) -> bool:
        """Evaluate the headers for a read (GET or HEAD) of one representation (RFC 9110 §13.2.2).

        Raises :class:`~app.errors.PreconditionFailed` (412) when If-Match names no current ETag of the
        representation (exact, strong comparison); returns True when If-None-Match names it (weak
        comparison) or is ``*``, i.e. the answer is 304 Not Modified. ``what`` names the resource in the
        412's detail ("the LED map of venue 3").
        """
        current = map_etag(map_version, representation).strip('"')
        if isinstance(self.if_match, tuple) and not any(
            not tag.weak and tag.opaque == current for tag in self.if_match
        ):
            raise PreconditionFailed(
                f'{what} is at version {map_version} (ETag "{current}"); If-Match names none of its '
                "current ETags: GET it again",
                current_version=map_version,
            )
        if self.if_none_match == "*":
            return True
        return isinstance(self.if_none_match, tuple) and any(
            tag.opaque == current for tag in self.if_none_match
        )


def _versions(tags: TagList, *, strong: bool) -> ETagList:
    if tags is None or tags == "*":
        return tags
    versions = (tag.map_version for tag in tags if not (strong and tag.weak))
    return frozenset(version for version in versions if version is not None)


async def read_conditions(
    if_match: Annotated[
        str | None,
        Header(
            description='Only if the map is at this ETag, e.g. "m7-json" (a write takes the ETag of any of '
            "the map's representations, JSON or CSV), or * for any version; else 412."
        ),
    ] = None,
    if_none_match: Annotated[
        str | None,
        Header(
            description="GET: 304 while the representation is at one of these ETags (or *). Writes: 412 if "
            "the map is; * always fails a write (the map exists)."
        ),
    ] = None,
) -> Conditions:
    """The request's If-Match and If-None-Match (RFC 9110 §13.1), parsed; the one reader of both."""
    return Conditions(
        if_match=parse_entity_tags("If-Match", if_match, strict=True),
        if_none_match=parse_entity_tags("If-None-Match", if_none_match, strict=False),
    )


ConditionsDep = Annotated[Conditions, Depends(read_conditions)]


def add_head_routes(router: APIRouter) -> None:
    """Give every GET route of ``router`` a HEAD twin (same endpoint, status and headers; no body sent).

    The twins stay out of the OpenAPI document (HEAD is implied by GET, RFC 9110 §9.3.2). Call it once,
    after the router's routes are defined.
    """
    for route in list(router.routes):
        methods = route.methods if isinstance(route, APIRoute) else None
        if not methods or "GET" not in methods or "HEAD" in methods:
            continue
        assert isinstance(route, APIRoute)
        router.add_api_route(
            route.path.removeprefix(router.prefix),
            route.endpoint,
            methods=["HEAD"],
            include_in_schema=False,
            name=f"{route.name}_head",
            response_model=route.response_model,
            status_code=route.status_code,
            response_class=route.response_class,
            dependencies=route.dependencies,
        )


class IdConvertor(Convertor[int]):
    """Path convertor ``{name:id}``: a record id, digits only (anything else does not match the route)."""

    regex = "[0-9]+"

    def convert(self, value: str) -> int:
        digits = value.lstrip("0") or "0"
        # more digits than any database id: one past the largest, which the id's validation refuses (422);
        # never int() of thousands of digits (Python refuses those with a ValueError)
        return int(digits) if len(digits) <= len(str(MAX_DB_ID)) else MAX_DB_ID + 1

    def to_string(self, value: int) -> str:
        return str(value)


register_url_convertor("id", IdConvertor())
