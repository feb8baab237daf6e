"""Transmitter-controller records (the provisioning issue adds talking to them)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.errors import Conflict, NotFound
from app.persistence.models import Controller, Led
from app.services.unique_names import commit_named, ensure_name_free


def get_controller(session: Session, controller_id: int) -> Controller:
    controller = session.get(Controller, controller_id)
    if controller is None:
        raise NotFound(f"controller {controller_id} does not exist", controller_id=controller_id)
    return controller


def list_controllers(session: Session, *, limit: int, offset: int) -> tuple[list[Controller], int]:
    total = session.scalar(select(func.count(Controller.id))) or 0
    rows = list(session.scalars(select(Controller).order_by(Controller.id).limit(limit).offset(offset)))
    return rows, total


def create_controller(session: Session, fields: Mapping[str, Any]) -> Controller:
    ensure_name_free(session, Controller, fields["name"], "controller")
    controller = Controller(**fields)
    session.add(controller)
    commit_named(session, "controller", fields["name"])
    session.refresh(controller)
    return controller


def update_controller(session: Session, controller_id: int, changes: Mapping[str, Any]) -> Controller:
    controller = get_controller(session, controller_id)
    if "name" in changes and changes["name"] != controller.name:
        ensure_name_free(session, Controller, changes["name"], "controller")
    for key, value in changes.items():
        setattr(controller, key, value)
    commit_named(session, "controller", controller.name)
    session.refresh(controller)
    return controller


def delete_controller(session: Session, controller_id: int) -> None:
    controller = get_controller(session, controller_id)
    wired = session.scalar(select(func.count(Led.id)).where(Led.controller_id == controller_id)) or 0
    if wired:
        raise Conflict(
            f"controller {controller_id} still drives {wired} LED(s); reassign them (PATCH controller_id) first",
            led_count=wired,
        )
    session.delete(controller)
    session.commit()
