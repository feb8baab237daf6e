"""Named records' commit: a name clash (also one lost to a concurrent writer) is 409, a reference to a row
deleted meanwhile is 409 saying so, and any other refused constraint is a bug that propagates — it used to
pass for "a … named … already exists". On SQLite and, with VLP_TEST_POSTGRES_URL, PostgreSQL."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict
from app.persistence.models import CameraProfile, StereoRig
from app.persistence.session import make_session_factory
from app.services.cameras import create_camera_profile
from app.services.unique_names import commit_named
from tests.helpers.database import Database


@pytest.fixture
def session(database: Database) -> Iterator[Session]:
    with make_session_factory(database.engine)() as session:
        yield session


def _profile(name: str, **changes: Any) -> dict[str, Any]:
    fields: dict[str, Any] = {
        "name": name, "width_px": 1920, "height_px": 1080, "fx_px": 1500.0, "fy_px": 1500.0, "cx_px": 959.5,
        "cy_px": 539.5, "row_time_us": 15.0, "R_device_cam": [[1, 0, 0], [0, -1, 0], [0, 0, -1]],
    }  # fmt: skip
    return {**fields, **changes}


def _profiles(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(CameraProfile)) or 0)


def test_a_name_taken_by_a_concurrent_writer_is_a_conflict(session: Session) -> None:
    create_camera_profile(session, _profile("phone"))
    # the name check passed before the other writer committed: the unique key refuses the second row
    session.add(CameraProfile(**_profile("phone")))
    with pytest.raises(Conflict, match="named 'phone' already exists"):
        commit_named(session, "camera profile", "phone")
    assert _profiles(session) == 1


def test_a_reference_to_a_deleted_row_is_a_conflict_that_says_so(session: Session) -> None:
    left = create_camera_profile(session, _profile("left"))
    session.add(StereoRig(name="rig", left_camera_id=left.id, right_camera_id=left.id + 1000,
                          R_right_left=[[1, 0, 0], [0, 1, 0], [0, 0, 1]], t_right_left_m=[-0.17, 0, 0],
                          R_imu_rig=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]))  # fmt: skip
    with pytest.raises(Conflict, match="refers to a record that was deleted meanwhile"):
        commit_named(session, "stereo rig", "rig")
    assert session.scalar(select(func.count()).select_from(StereoRig)) == 0


def test_any_other_refused_constraint_propagates_and_stores_nothing(session: Session) -> None:
    # a NOT NULL the service should have filled is a bug, not a name clash
    with pytest.raises(IntegrityError):
        create_camera_profile(
            session, {k: v for k, v in _profile("no-rotation").items() if k != "R_device_cam"}
        )
    assert _profiles(session) == 0
