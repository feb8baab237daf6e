"""API-key schemas: what an admin sends to create a key, and what listings show (never the key itself)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import AwareDatetime, Field

from app.api.schemas.common import InputModel, ReadModel, RecordId, RecordName
from app.persistence.models import ApiKey

#: most venues one key may be limited to
MAX_SCOPED_VENUES = 1000


class KeyCreate(InputModel):
    name: RecordName = Field(description="Who or what uses the key (a device, a dashboard, a person).")
    role: Literal["admin", "device", "viewer"] = Field(
        description="admin ⊇ device ⊇ viewer: device keys post measurements, viewer keys read and watch."
    )
    expires_at: AwareDatetime | None = Field(
        None,
        description="After this instant the key is refused (401). Leave out for a key that never expires.",
    )
    venue_ids: Annotated[list[RecordId], Field(max_length=MAX_SCOPED_VENUES)] | None = Field(
        None,
        description="Limit a device or viewer key to these venues (403 on any other). Leave out for all "
        "venues; admin keys cannot be limited.",
    )
    rate_limit_per_minute: int | None = Field(
        None, ge=1, le=1_000_000, description="This key's request budget per minute (default: the service's)."
    )


class KeyRead(ReadModel):
    id: int
    name: str
    role: str
    prefix: str = Field(description="The first characters of the key: enough to recognise it, not to use it.")
    created_at: datetime
    revoked_at: datetime | None
    expires_at: datetime | None
    venue_ids: list[int] | None = Field(description="The venues the key is limited to; null: every venue.")
    rate_limit_per_minute: int | None

    @classmethod
    def from_row(cls, row: ApiKey) -> KeyRead:
        return cls(
            id=row.id, name=row.name, role=row.role, prefix=row.prefix, created_at=row.created_at,
            revoked_at=row.revoked_at, expires_at=row.expires_at,
            venue_ids=[v.venue_id for v in row.scope] if row.venue_scoped else None,
            rate_limit_per_minute=row.rate_limit_per_minute,
        )  # fmt: skip


class KeyCreated(KeyRead):
    key: str = Field(description="The key itself. Shown only in this answer: it is stored hashed.")
