"""Load the three papers' rooms as demo venues, and make keys to use them."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.persistence.models import Venue
from app.services import api_keys
from app.services.leds import replace_led_map
from app.services.venues import create_venue
from app.simulation.scenes import Scene, demo_scenes


@dataclass(frozen=True)
class DemoResult:
    venues_created: list[str]
    venues_present: list[str]
    keys: dict[str, str]


def load_demo(session: Session, *, make_keys: bool = True) -> DemoResult:
    """Create the demo venues that do not exist yet (idempotent) and, optionally, one key per role."""
    created, present = [], []
    for scene in demo_scenes():
        if session.scalar(select(Venue.id).where(Venue.name == scene.name)) is not None:
            present.append(scene.name)
            continue
        _load_scene(session, scene)
        created.append(scene.name)
    keys: dict[str, str] = {}
    if make_keys:
        for role in api_keys.ROLES:
            _, key = api_keys.create_key(session, name=f"demo {role}", role=role)
            keys[role] = key
    return DemoResult(venues_created=created, venues_present=present, keys=keys)


def _load_scene(session: Session, scene: Scene) -> None:
    venue = create_venue(
        session,
        {
            "name": scene.name,
            "description": scene.description,
            "size_x_m": scene.size_x_m,
            "size_y_m": scene.size_y_m,
            "size_z_m": scene.size_z_m,
            "y_axis_azimuth_deg": scene.y_axis_azimuth_deg,
            "pd_model_error_rel": scene.pd_model_error_rel,
        },
    )
    leds = []
    for led in scene.leds:
        fields = {k: v for k, v in asdict(led).items() if v is not None}
        scheme, value = fields.pop("beacon_scheme", None), fields.pop("beacon_value", None)
        # a scene LED without a beacon (scheme and value None) is a photodiode-only LED
        fields["beacon"] = None if scheme is None or value is None else {"scheme": scheme, "value": value}
        leds.append(fields)
    replace_led_map(session, venue.id, leds, "*")
