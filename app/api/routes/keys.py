"""API keys (admin): create, list, read and revoke — the same keys ``vlp keys …`` manages."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status

from app.api.deps import AdminKey, DbId, PageQueryDep, SessionDep
from app.api.http_semantics import add_head_routes
from app.api.key_cache import forget_revoked_key
from app.api.schemas.common import Page
from app.api.schemas.keys import KeyCreate, KeyCreated, KeyRead
from app.services import api_keys

router = APIRouter(prefix="/keys", tags=["keys"])


@router.get("", response_model=Page[KeyRead], summary="List API keys (admin); never the keys themselves")
def list_keys(session: SessionDep, _key: AdminKey, page: PageQueryDep) -> Page[KeyRead]:
    result = api_keys.list_keys_page(session, limit=page.limit, offset=page.offset)
    return Page[KeyRead](
        items=[KeyRead.from_row(row) for row in result.items], total=result.total, limit=result.limit,
        offset=result.offset,
    )  # fmt: skip


@router.post(
    "",
    response_model=KeyCreated,
    status_code=status.HTTP_201_CREATED,
    summary="Create an API key; the answer is the only time the key is shown",
)
def create_key(
    request: Request, body: KeyCreate, session: SessionDep, _key: AdminKey, response: Response
) -> KeyCreated:
    row, key = api_keys.create_key(
        session, name=body.name, role=body.role, expires_at=body.expires_at, venue_ids=body.venue_ids,
        rate_limit_per_minute=body.rate_limit_per_minute,
    )  # fmt: skip
    response.headers["Location"] = str(request.url_for("get_key", key_id=row.id).path)
    response.headers["Cache-Control"] = "no-store"
    return KeyCreated(**KeyRead.from_row(row).model_dump(), key=key)


@router.get("/{key_id:id}", response_model=KeyRead, summary="Read an API key's record (admin)")
def get_key(key_id: DbId, session: SessionDep, _key: AdminKey) -> KeyRead:
    return KeyRead.from_row(api_keys.get_key(session, key_id))


@router.delete(
    "/{key_id:id}",
    status_code=status.HTTP_204_NO_CONTENT,
    summary="Revoke an API key: every worker refuses it from now on (401)",
)
def revoke_key(request: Request, key_id: DbId, session: SessionDep, _key: AdminKey) -> Response:
    row = api_keys.revoke_key(session, str(key_id), keep_an_admin=True)
    forget_revoked_key(request, row)  # this worker at once; the others through the broker
    return Response(status_code=status.HTTP_204_NO_CONTENT)


add_head_routes(router)
