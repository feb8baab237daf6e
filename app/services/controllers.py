"""Transmitter-controller records (the provisioning issue adds talking to them)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.errors import Conflict
from app.persistence.models import Controller, Led
from app.persistence.queries import ResultPage, get_or_404, lock_row, not_found, paginate
from app.services.unique_names import create_named, delete_row, update_named


def get_controller(session: Session, controller_id: int) -> Controller:
    return get_or_404(session, Controller, controller_id)


def list_controllers(session: Session, *, limit: int, offset: int) -> ResultPage[Controller]:
    return paginate(session, Controller, limit=limit, offset=offset)


def create_controller(session: Session, fields: Mapping[str, Any]) -> Controller:
    return create_named(session, Controller, fields, "controller")


def update_controller(session: Session, controller_id: int, changes: Mapping[str, Any]) -> Controller:
    return update_named(session, get_controller(session, controller_id), changes, "controller")


def delete_controller(session: Session, controller_id: int) -> None:
    """Delete a controller no LED uses (409 otherwise).

    The controller is locked before its LEDs are counted, so an LED assigned to it concurrently is
    either counted (409) or refused (the controller is gone); it never silently loses its controller to
    the foreign key's ``ON DELETE SET NULL`` behind its venue's map version.
    """
    get_controller(session, controller_id)
    if not lock_row(session, Controller, controller_id):
        session.rollback()
        raise not_found(Controller, controller_id)
    wired = session.scalar(select(func.count(Led.id)).where(Led.controller_id == controller_id)) or 0
    if wired:
        session.rollback()
        raise Conflict(
            f"controller {controller_id} still drives {wired} LED(s); reassign them (PATCH controller_id) first",
            led_count=wired,
        )
    delete_row(session, Controller, controller_id, "controller")
