"""Transmitter controllers."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status

from app.api.deps import AdminKey, DbId, PageQueryDep, SessionDep
from app.api.http_semantics import add_head_routes
from app.api.schemas.common import Page
from app.api.schemas.controllers import ControllerCreate, ControllerRead, ControllerUpdate
from app.services import controllers as controller_service
from app.services.provisioning import check_address

router = APIRouter(prefix="/controllers", tags=["controllers"])


@router.get("", response_model=Page[ControllerRead], summary="List controllers (admin)")
def list_controllers(session: SessionDep, _key: AdminKey, page: PageQueryDep) -> Page[ControllerRead]:
    return Page[ControllerRead].of(
        controller_service.list_controllers(session, limit=page.limit, offset=page.offset)
    )


@router.post(
    "", response_model=ControllerRead, status_code=status.HTTP_201_CREATED, summary="Register a controller"
)
def create_controller(
    request: Request, body: ControllerCreate, session: SessionDep, _key: AdminKey
) -> ControllerRead:
    check_address(request.app.state.settings, body.address)
    return ControllerRead.model_validate(controller_service.create_controller(session, body.model_dump()))


@router.get("/{controller_id:id}", response_model=ControllerRead, summary="Read a controller")
def get_controller(controller_id: DbId, session: SessionDep, _key: AdminKey) -> ControllerRead:
    return ControllerRead.model_validate(controller_service.get_controller(session, controller_id))


@router.patch("/{controller_id:id}", response_model=ControllerRead, summary="Change a controller")
def update_controller(
    request: Request, controller_id: DbId, body: ControllerUpdate, session: SessionDep, _key: AdminKey
) -> ControllerRead:
    if body.address is not None:
        check_address(request.app.state.settings, body.address)
    changed = controller_service.update_controller(
        session, controller_id, body.model_dump(exclude_unset=True)
    )
    return ControllerRead.model_validate(changed)


@router.delete(
    "/{controller_id:id}", status_code=status.HTTP_204_NO_CONTENT, summary="Remove a controller no LED uses"
)
def delete_controller(controller_id: DbId, session: SessionDep, _key: AdminKey) -> Response:
    controller_service.delete_controller(session, controller_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


add_head_routes(router)
