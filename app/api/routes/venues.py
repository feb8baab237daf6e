"""Venues."""

from __future__ import annotations

from fastapi import APIRouter, Request, status

from app.api.deps import AdminKey, DbId, PageQueryDep, SessionDep, ViewerKey
from app.api.http_semantics import add_head_routes
from app.api.key_cache import forget_cached_keys
from app.api.schemas.common import Page
from app.api.schemas.venues import VenueCreate, VenueRead, VenueUpdate
from app.services import venues as venue_service

router = APIRouter(prefix="/venues", tags=["venues"])


@router.get("", response_model=Page[VenueRead], summary="List venues")
def list_venues(session: SessionDep, _key: ViewerKey, page: PageQueryDep) -> Page[VenueRead]:
    return Page[VenueRead].of(venue_service.list_venues(session, limit=page.limit, offset=page.offset))


@router.post("", response_model=VenueRead, status_code=status.HTTP_201_CREATED, summary="Create a venue")
def create_venue(body: VenueCreate, session: SessionDep, _key: AdminKey) -> VenueRead:
    return VenueRead.model_validate(venue_service.create_venue(session, body.model_dump()))


@router.get("/{venue_id:id}", response_model=VenueRead, summary="Read a venue")
def get_venue(venue_id: DbId, session: SessionDep, _key: ViewerKey) -> VenueRead:
    return VenueRead.model_validate(venue_service.get_venue(session, venue_id))


@router.patch("/{venue_id:id}", response_model=VenueRead, summary="Change a venue")
def update_venue(venue_id: DbId, body: VenueUpdate, session: SessionDep, _key: AdminKey) -> VenueRead:
    changes = body.model_dump(exclude_unset=True)
    return VenueRead.model_validate(venue_service.update_venue(session, venue_id, changes))


@router.delete(
    "/{venue_id:id}", status_code=status.HTTP_204_NO_CONTENT, summary="Delete a venue with its LEDs and paths"
)
def delete_venue(request: Request, venue_id: DbId, session: SessionDep, _key: AdminKey) -> None:
    venue_service.delete_venue(session, venue_id)
    # the venue left every key's scope (ON DELETE CASCADE); its id may be reused (SQLite), so no worker
    # may keep a cached grant that still names it
    forget_cached_keys(request)


add_head_routes(router)
