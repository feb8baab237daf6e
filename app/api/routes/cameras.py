"""Camera profiles and stereo rigs."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from app.api.deps import AdminKey, DbId, PageQueryDep, SessionDep, ViewerKey
from app.api.http_semantics import add_head_routes
from app.api.schemas.cameras import (
    CameraProfileCreate,
    CameraProfileRead,
    CameraProfileUpdate,
    StereoRigCreate,
    StereoRigRead,
    StereoRigUpdate,
)
from app.api.schemas.common import Page
from app.services import cameras as camera_service

profiles = APIRouter(prefix="/camera-profiles", tags=["camera profiles"])
rigs = APIRouter(prefix="/stereo-rigs", tags=["stereo rigs"])


@profiles.get("", response_model=Page[CameraProfileRead], summary="List camera profiles")
def list_profiles(session: SessionDep, _key: ViewerKey, page: PageQueryDep) -> Page[CameraProfileRead]:
    return Page[CameraProfileRead].of(
        camera_service.list_camera_profiles(session, limit=page.limit, offset=page.offset)
    )


@profiles.post(
    "", response_model=CameraProfileRead, status_code=status.HTTP_201_CREATED, summary="Add a camera profile"
)
def create_profile(body: CameraProfileCreate, session: SessionDep, _key: AdminKey) -> CameraProfileRead:
    return CameraProfileRead.model_validate(camera_service.create_camera_profile(session, body.model_dump()))


@profiles.get("/{profile_id:id}", response_model=CameraProfileRead, summary="Read a camera profile")
def get_profile(profile_id: DbId, session: SessionDep, _key: ViewerKey) -> CameraProfileRead:
    return CameraProfileRead.model_validate(camera_service.get_camera_profile(session, profile_id))


@profiles.patch("/{profile_id:id}", response_model=CameraProfileRead, summary="Change a camera profile")
def update_profile(
    profile_id: DbId, body: CameraProfileUpdate, session: SessionDep, _key: AdminKey
) -> CameraProfileRead:
    changed = camera_service.update_camera_profile(session, profile_id, body.model_dump(exclude_unset=True))
    return CameraProfileRead.model_validate(changed)


@profiles.delete(
    "/{profile_id:id}", status_code=status.HTTP_204_NO_CONTENT, summary="Delete a camera profile"
)
def delete_profile(profile_id: DbId, session: SessionDep, _key: AdminKey) -> Response:
    camera_service.delete_camera_profile(session, profile_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@rigs.get("", response_model=Page[StereoRigRead], summary="List stereo rigs")
def list_rigs(session: SessionDep, _key: ViewerKey, page: PageQueryDep) -> Page[StereoRigRead]:
    return Page[StereoRigRead].of(
        camera_service.list_stereo_rigs(session, limit=page.limit, offset=page.offset)
    )


@rigs.post("", response_model=StereoRigRead, status_code=status.HTTP_201_CREATED, summary="Add a stereo rig")
def create_rig(body: StereoRigCreate, session: SessionDep, _key: AdminKey) -> StereoRigRead:
    return StereoRigRead.model_validate(camera_service.create_stereo_rig(session, body.model_dump()))


@rigs.get("/{rig_id:id}", response_model=StereoRigRead, summary="Read a stereo rig")
def get_rig(rig_id: DbId, session: SessionDep, _key: ViewerKey) -> StereoRigRead:
    return StereoRigRead.model_validate(camera_service.get_stereo_rig(session, rig_id))


@rigs.patch("/{rig_id:id}", response_model=StereoRigRead, summary="Change a stereo rig")
def update_rig(rig_id: DbId, body: StereoRigUpdate, session: SessionDep, _key: AdminKey) -> StereoRigRead:
    changed = camera_service.update_stereo_rig(session, rig_id, body.model_dump(exclude_unset=True))
    return StereoRigRead.model_validate(changed)


@rigs.delete("/{rig_id:id}", status_code=status.HTTP_204_NO_CONTENT, summary="Delete a stereo rig")
def delete_rig(rig_id: DbId, session: SessionDep, _key: AdminKey) -> Response:
    camera_service.delete_stereo_rig(session, rig_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


add_head_routes(profiles)
add_head_routes(rigs)
