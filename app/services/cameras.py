"""Camera profiles and stereo rigs."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from app.errors import Conflict, InvalidInput
from app.persistence.models import CameraProfile, StereoRig
from app.persistence.queries import ResultPage, get_or_404, lock_row, not_found, paginate
from app.services.unique_names import create_named, delete_row, update_named


def get_camera_profile(session: Session, profile_id: int) -> CameraProfile:
    return get_or_404(session, CameraProfile, profile_id)


def list_camera_profiles(session: Session, *, limit: int, offset: int) -> ResultPage[CameraProfile]:
    return paginate(session, CameraProfile, limit=limit, offset=offset)


def create_camera_profile(session: Session, fields: Mapping[str, Any]) -> CameraProfile:
    return create_named(session, CameraProfile, fields, "camera profile")


def update_camera_profile(session: Session, profile_id: int, changes: Mapping[str, Any]) -> CameraProfile:
    """Change a profile; the principal point must stay inside the (possibly resized) image (422)."""
    profile = get_camera_profile(session, profile_id)
    return update_named(session, profile, changes, "camera profile", check=_principal_point_inside)


def _principal_point_inside(profile: CameraProfile) -> None:
    if not (0 <= profile.cx_px <= profile.width_px and 0 <= profile.cy_px <= profile.height_px):
        raise InvalidInput("the principal point (cx_px, cy_px) must lie inside the image")


def delete_camera_profile(session: Session, profile_id: int) -> None:
    """Delete a profile no stereo rig uses (409 otherwise; the profile is locked while rigs are counted)."""
    get_camera_profile(session, profile_id)
    if not lock_row(session, CameraProfile, profile_id):
        session.rollback()
        raise not_found(CameraProfile, profile_id)
    rigs = list(
        session.scalars(
            select(StereoRig.id).where(
                or_(StereoRig.left_camera_id == profile_id, StereoRig.right_camera_id == profile_id)
            )
        )
    )
    if rigs:
        session.rollback()
        raise Conflict(f"camera profile {profile_id} is part of stereo rig(s) {rigs}; delete those first")
    delete_row(session, CameraProfile, profile_id, "camera profile")


def get_stereo_rig(session: Session, rig_id: int) -> StereoRig:
    return get_or_404(session, StereoRig, rig_id)


def list_stereo_rigs(session: Session, *, limit: int, offset: int) -> ResultPage[StereoRig]:
    return paginate(session, StereoRig, limit=limit, offset=offset)


def create_stereo_rig(session: Session, fields: Mapping[str, Any]) -> StereoRig:
    """Add a rig of two different, existing camera profiles (422 otherwise)."""
    return create_named(
        session, StereoRig, fields, "stereo rig",
        check=lambda f: _cameras_exist(session, f["left_camera_id"], f["right_camera_id"]),
    )  # fmt: skip


def update_stereo_rig(session: Session, rig_id: int, changes: Mapping[str, Any]) -> StereoRig:
    return update_named(
        session, get_stereo_rig(session, rig_id), changes, "stereo rig",
        check=lambda rig: _cameras_exist(session, rig.left_camera_id, rig.right_camera_id),
    )  # fmt: skip


def delete_stereo_rig(session: Session, rig_id: int) -> None:
    delete_row(session, StereoRig, rig_id, "stereo rig")


def _cameras_exist(session: Session, left_id: int, right_id: int) -> None:
    if left_id == right_id:
        raise InvalidInput("a stereo rig needs two different camera profiles")
    for role, profile_id in (("left", left_id), ("right", right_id)):
        if session.get(CameraProfile, profile_id) is None:
            raise InvalidInput(f"{role}_camera_id {profile_id}: camera profile does not exist")
