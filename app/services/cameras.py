"""Camera profiles and stereo rigs."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from app.errors import Conflict, InvalidInput, NotFound
from app.persistence.models import CameraProfile, StereoRig
from app.services.unique_names import commit_named, ensure_name_free


def get_camera_profile(session: Session, profile_id: int) -> CameraProfile:
    profile = session.get(CameraProfile, profile_id)
    if profile is None:
        raise NotFound(f"camera profile {profile_id} does not exist", camera_profile_id=profile_id)
    return profile


def list_camera_profiles(session: Session, *, limit: int, offset: int) -> tuple[list[CameraProfile], int]:
    total = session.scalar(select(func.count(CameraProfile.id))) or 0
    rows = list(session.scalars(select(CameraProfile).order_by(CameraProfile.id).limit(limit).offset(offset)))
    return rows, total


def create_camera_profile(session: Session, fields: Mapping[str, Any]) -> CameraProfile:
    ensure_name_free(session, CameraProfile, fields["name"], "camera profile")
    profile = CameraProfile(**fields)
    session.add(profile)
    commit_named(session, "camera profile", fields["name"])
    session.refresh(profile)
    return profile


def update_camera_profile(session: Session, profile_id: int, changes: Mapping[str, Any]) -> CameraProfile:
    profile = get_camera_profile(session, profile_id)
    if "name" in changes and changes["name"] != profile.name:
        ensure_name_free(session, CameraProfile, changes["name"], "camera profile")
    for key, value in changes.items():
        setattr(profile, key, value)
    if not (0 <= profile.cx_px <= profile.width_px and 0 <= profile.cy_px <= profile.height_px):
        session.rollback()
        raise InvalidInput("the principal point (cx_px, cy_px) must lie inside the image")
    commit_named(session, "camera profile", profile.name)
    session.refresh(profile)
    return profile


def delete_camera_profile(session: Session, profile_id: int) -> None:
    profile = get_camera_profile(session, profile_id)
    rigs = list(
        session.scalars(
            select(StereoRig.id).where(
                or_(StereoRig.left_camera_id == profile_id, StereoRig.right_camera_id == profile_id)
            )
        )
    )
    if rigs:
        raise Conflict(f"camera profile {profile_id} is part of stereo rig(s) {rigs}; delete those first")
    session.delete(profile)
    session.commit()


def get_stereo_rig(session: Session, rig_id: int) -> StereoRig:
    rig = session.get(StereoRig, rig_id)
    if rig is None:
        raise NotFound(f"stereo rig {rig_id} does not exist", stereo_rig_id=rig_id)
    return rig


def list_stereo_rigs(session: Session, *, limit: int, offset: int) -> tuple[list[StereoRig], int]:
    total = session.scalar(select(func.count(StereoRig.id))) or 0
    rows = list(session.scalars(select(StereoRig).order_by(StereoRig.id).limit(limit).offset(offset)))
    return rows, total


def create_stereo_rig(session: Session, fields: Mapping[str, Any]) -> StereoRig:
    ensure_name_free(session, StereoRig, fields["name"], "stereo rig")
    _cameras_exist(session, fields["left_camera_id"], fields["right_camera_id"])
    rig = StereoRig(**fields)
    session.add(rig)
    commit_named(session, "stereo rig", fields["name"])
    session.refresh(rig)
    return rig


def update_stereo_rig(session: Session, rig_id: int, changes: Mapping[str, Any]) -> StereoRig:
    rig = get_stereo_rig(session, rig_id)
    if "name" in changes and changes["name"] != rig.name:
        ensure_name_free(session, StereoRig, changes["name"], "stereo rig")
    _cameras_exist(
        session,
        changes.get("left_camera_id", rig.left_camera_id),
        changes.get("right_camera_id", rig.right_camera_id),
    )
    for key, value in changes.items():
        setattr(rig, key, value)
    commit_named(session, "stereo rig", rig.name)
    session.refresh(rig)
    return rig


def delete_stereo_rig(session: Session, rig_id: int) -> None:
    session.delete(get_stereo_rig(session, rig_id))
    session.commit()


def _cameras_exist(session: Session, left_id: int, right_id: int) -> None:
    if left_id == right_id:
        raise InvalidInput("a stereo rig needs two different camera profiles")
    for role, profile_id in (("left", left_id), ("right", right_id)):
        if session.get(CameraProfile, profile_id) is None:
            raise InvalidInput(f"{role}_camera_id {profile_id}: camera profile does not exist")
