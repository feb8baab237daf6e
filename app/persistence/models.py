"""Database models (SQLAlchemy 2 typed ORM). The schema is created only by Alembic migrations.

Coordinates are in the venue frame (right-handed, metres, z up, floor z = 0, origin at a venue
corner); see the README's "Conventions" section.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    false,
    func,
    select,
)
from sqlalchemy.orm import Mapped, column_property, mapped_column, relationship

from app.persistence.base import Base, RecordIdType, TimestampMixin, UtcDateTime


class Venue(TimestampMixin, Base):
    """A room, hall or corridor with ceiling LEDs.

    ``map_version`` increases by one on every change to the venue's LEDs or path graph; it is the
    ETag of the LED map.
    """

    __tablename__ = "venue"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    size_x_m: Mapped[float] = mapped_column(Float)
    size_y_m: Mapped[float] = mapped_column(Float)
    size_z_m: Mapped[float] = mapped_column(Float)
    #: compass heading (deg, clockwise from magnetic north) of the venue's +y axis
    y_axis_azimuth_deg: Mapped[float] = mapped_column(Float, default=0.0)
    #: the beacon scheme new LEDs get when none is given
    default_beacon_scheme: Mapped[str] = mapped_column(String(32), default="manchester")
    #: 1-σ error of a surveyed LED position (m); widens the camera solver's per-LED tolerance
    map_sigma_m: Mapped[float] = mapped_column(Float, default=0.01, server_default="0.01")
    #: relative 1-σ of a lamp's apparent size as a range cue (exposure, threshold, diffuser)
    lamp_size_sigma_rel: Mapped[float] = mapped_column(Float, default=0.1, server_default="0.1")
    #: how much larger (fraction) the lamps image than their lampshade (a halo, a diffuser's glow)
    lamp_size_bias: Mapped[float] = mapped_column(Float, default=0.0, server_default="0")
    #: photodiode model-error fraction ε of the LEDs that state none (``Led.model_error_rel``)
    pd_model_error_rel: Mapped[float] = mapped_column(Float, default=0.1, server_default="0.1")
    map_version: Mapped[int] = mapped_column(Integer, default=1)

    leds: Mapped[list[Led]] = relationship(
        back_populates="venue", cascade="all, delete-orphan", passive_deletes=True, order_by="Led.id"
    )
    path_graph: Mapped[PathGraph | None] = relationship(
        back_populates="venue", cascade="all, delete-orphan", passive_deletes=True, uselist=False
    )

    __table_args__ = (
        CheckConstraint("size_x_m > 0 AND size_y_m > 0 AND size_z_m > 0", name="positive_size"),
        CheckConstraint("pd_model_error_rel >= 0", name="nonnegative_pd_model_error"),
    )


class Controller(TimestampMixin, Base):
    """A transmitter controller box that drives LEDs; reached by one URL-style address.

    ``address`` is what ``serial.serial_for_url`` opens: ``/dev/ttyUSB0``, ``socket://10.0.0.7:4001``,
    ``loop://`` …
    """

    __tablename__ = "controller"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    address: Mapped[str] = mapped_column(String(500))
    settings: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)

    leds: Mapped[list[Led]] = relationship(back_populates="controller", passive_deletes=True)


class Led(TimestampMixin, Base):
    """One ceiling LED of a venue: where it is, what it sends, how it radiates.

    An LED without a camera beacon (``beacon_scheme`` and ``beacon_value`` both NULL) serves photodiode
    fixes only; one without ``diameter_m`` names a decoded lamp but is not solved from by a camera.

    The columns after ``venue_id`` are the LED's fields (:data:`LED_FIELD_COLUMNS`); their order here is
    the column order of the LED-map CSV.
    """

    __tablename__ = "led"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    venue_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("venue.id", ondelete="CASCADE"), index=True
    )
    label: Mapped[str] = mapped_column(String(100), default="")
    x_m: Mapped[float] = mapped_column(Float)
    y_m: Mapped[float] = mapped_column(Float)
    z_m: Mapped[float] = mapped_column(Float)
    #: lampshade (emitting disc) diameter, metres; NULL: unknown (the camera cannot solve from the LED)
    diameter_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: NULL together with ``beacon_value``: the LED sends no camera beacon (photodiode fixes only)
    beacon_scheme: Mapped[str | None] = mapped_column(String(32), nullable=True)
    #: Manchester id, extended id, or tone frequency in Hz, by scheme
    beacon_value: Mapped[int | None] = mapped_column(Integer, nullable=True)
    #: unit normal of the emitting face in the venue frame; (0, 0, -1) is straight down
    facing_x: Mapped[float] = mapped_column(Float, default=0.0)
    facing_y: Mapped[float] = mapped_column(Float, default=0.0)
    facing_z: Mapped[float] = mapped_column(Float, default=-1.0)
    # photodiode (Lambertian) model ------------------------------------------------------
    tx_power_w: Mapped[float | None] = mapped_column(Float, nullable=True)
    lambertian_order: Mapped[float | None] = mapped_column(Float, nullable=True)
    half_power_angle_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: calibrated gain K in RSS = K cos^m(phi) cos(psi) / d^2; overrides the physical constants
    calibrated_gain: Mapped[float | None] = mapped_column(Float, nullable=True)
    calibrated_order: Mapped[float | None] = mapped_column(Float, nullable=True)
    cdma_code_index: Mapped[int | None] = mapped_column(Integer, nullable=True)
    #: photodiode model-error fraction ε: the 1-σ of measured/model − 1 that the noise does not explain,
    #: so σ² = σ_noise² + (ε·P)²; NULL: the venue's ``pd_model_error_rel``
    model_error_rel: Mapped[float | None] = mapped_column(Float, nullable=True)
    # provisioning --------------------------------------------------------------------------
    controller_id: Mapped[int | None] = mapped_column(
        RecordIdType, ForeignKey("controller.id", ondelete="SET NULL"), nullable=True, index=True
    )
    channel: Mapped[int | None] = mapped_column(Integer, nullable=True)

    venue: Mapped[Venue] = relationship(back_populates="leds")
    controller: Mapped[Controller | None] = relationship(back_populates="leds")

    @property
    def facing(self) -> list[float]:
        return [self.facing_x, self.facing_y, self.facing_z]

    @property
    def beacon(self) -> dict[str, Any] | None:
        """The camera beacon as the API nests it, or None for an LED without one."""
        if self.beacon_scheme is None or self.beacon_value is None:
            return None
        return {"scheme": self.beacon_scheme, "value": self.beacon_value}

    __table_args__ = (
        UniqueConstraint("venue_id", "beacon_scheme", "beacon_value"),
        UniqueConstraint("venue_id", "cdma_code_index"),
        UniqueConstraint("controller_id", "channel"),
        CheckConstraint("diameter_m > 0", name="positive_diameter"),
        CheckConstraint(
            "(beacon_scheme IS NULL AND beacon_value IS NULL) OR "
            "(beacon_scheme IS NOT NULL AND beacon_value IS NOT NULL)",
            name="beacon_both_or_neither",
        ),
        CheckConstraint("model_error_rel >= 0", name="nonnegative_model_error"),
    )


#: columns that identify an LED or record its history rather than describe it
_LED_BOOKKEEPING_COLUMNS = frozenset({"id", "venue_id", "created_at", "updated_at"})
#: every column that describes an LED, in table order. The single list behind the LED service's
#: column handling and the CSV codec's columns: a column added to :class:`Led` reaches both.
LED_FIELD_COLUMNS: tuple[str, ...] = tuple(
    column.key for column in Led.__table__.columns if column.key not in _LED_BOOKKEEPING_COLUMNS
)


def led_column_type(name: str) -> type:
    """The Python type (``float``, ``int`` or ``str``) stored in the LED column ``name``."""
    return Led.__table__.columns[name].type.python_type


def led_column_default(name: str) -> Any:
    """The value an LED column takes when a new LED does not give it (``None`` if it has no default)."""
    default = Led.__table__.columns[name].default
    return None if default is None else default.arg


def led_column_required(name: str) -> bool:
    """True when a new LED must give column ``name``: not nullable and without a default."""
    column = Led.__table__.columns[name]
    return not column.nullable and column.default is None


class CameraProfile(TimestampMixin, Base):
    """Intrinsics and rolling-shutter timing of one camera model (or one calibrated unit)."""

    __tablename__ = "camera_profile"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    width_px: Mapped[int] = mapped_column(Integer)
    height_px: Mapped[int] = mapped_column(Integer)
    fx_px: Mapped[float] = mapped_column(Float)
    fy_px: Mapped[float] = mapped_column(Float)
    cx_px: Mapped[float] = mapped_column(Float)
    cy_px: Mapped[float] = mapped_column(Float)
    #: OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]])
    distortion: Mapped[list[float]] = mapped_column(JSON, default=list)
    row_time_us: Mapped[float] = mapped_column(Float)
    exposure_us: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: "rows": the shutter reads image rows (v) one after another; "columns" for a sensor mounted sideways
    readout_axis: Mapped[str] = mapped_column(String(16), default="rows")
    #: 3x3 rotation taking camera-frame vectors to the device (IMU) frame, row-major
    R_device_cam: Mapped[list[list[float]]] = mapped_column(JSON)
    mirrored: Mapped[bool] = mapped_column(Boolean, default=False)


class StereoRig(TimestampMixin, Base):
    """Two camera profiles and the rigid transforms between them and the IMU."""

    __tablename__ = "stereo_rig"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    left_camera_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("camera_profile.id", ondelete="RESTRICT")
    )
    right_camera_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("camera_profile.id", ondelete="RESTRICT")
    )
    #: rotation and translation taking left-camera coordinates to right-camera coordinates (OpenCV R, T)
    R_right_left: Mapped[list[list[float]]] = mapped_column(JSON)
    t_right_left_m: Mapped[list[float]] = mapped_column(JSON)
    #: rotation taking rig (left-camera) vectors to the IMU frame
    R_imu_rig: Mapped[list[list[float]]] = mapped_column(JSON)
    #: a left and a right frame whose capture times differ by more than this are not a stereo pair (ms)
    max_sync_skew_ms: Mapped[float] = mapped_column(Float, default=5.0, server_default="5.0")

    left_camera: Mapped[CameraProfile] = relationship(foreign_keys=[left_camera_id])
    right_camera: Mapped[CameraProfile] = relationship(foreign_keys=[right_camera_id])


class PathGraph(TimestampMixin, Base):
    """A venue's network of safe paths for navigation (one per venue)."""

    __tablename__ = "path_graph"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    venue_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("venue.id", ondelete="CASCADE"), unique=True
    )
    #: "uploaded" or "led_grid"
    source: Mapped[str] = mapped_column(String(32), default="uploaded")

    venue: Mapped[Venue] = relationship(back_populates="path_graph")
    nodes: Mapped[list[PathNode]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, order_by="PathNode.id"
    )
    edges: Mapped[list[PathEdge]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, order_by="PathEdge.id"
    )


class PathNode(Base):
    __tablename__ = "path_node"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    graph_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("path_graph.id", ondelete="CASCADE"), index=True
    )
    #: the client's name for the node, unique within the graph
    key: Mapped[str] = mapped_column(String(100))
    x_m: Mapped[float] = mapped_column(Float)
    y_m: Mapped[float] = mapped_column(Float)

    __table_args__ = (UniqueConstraint("graph_id", "key"),)


class PathEdge(Base):
    __tablename__ = "path_edge"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    graph_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("path_graph.id", ondelete="CASCADE"), index=True
    )
    from_key: Mapped[str] = mapped_column(String(100))
    to_key: Mapped[str] = mapped_column(String(100))
    one_way: Mapped[bool] = mapped_column(Boolean, default=False)


class ApiKey(Base):
    """An API key; only its SHA-256 hash is stored."""

    __tablename__ = "api_key"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(16))
    #: the first characters of the key, shown in listings so a key can be recognised
    prefix: Mapped[str] = mapped_column(String(32), index=True)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime())
    revoked_at: Mapped[datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    #: presented after this instant, the key is refused like a revoked one
    expires_at: Mapped[datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    #: the key's request budget per minute (None: the service default, VLP_RATE_LIMIT_PER_MINUTE)
    rate_limit_per_minute: Mapped[int | None] = mapped_column(Integer, nullable=True)
    #: True: the key may act only on the venues in ``scope`` (an empty scope reaches none)
    venue_scoped: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    scope: Mapped[list[ApiKeyVenue]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, order_by="ApiKeyVenue.venue_id"
    )

    __table_args__ = (CheckConstraint("role IN ('admin', 'device', 'viewer')", name="known_role"),)


class ApiKeyVenue(Base):
    """One venue a venue-scoped API key may act on."""

    __tablename__ = "api_key_venue"

    key_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("api_key.id", ondelete="CASCADE"), primary_key=True
    )
    venue_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("venue.id", ondelete="CASCADE"), primary_key=True, index=True
    )


class ControllerLease(Base):
    """Who is talking to a controller now: one provisioning run at a time per controller box.

    A run claims the lease by inserting the row (or taking over an expired one with a conditional UPDATE),
    renews ``expires_at`` while it works and deletes the row when done, so concurrent jobs on one
    controller are serialised across threads, workers and replicas, and a crashed worker's lease lapses.
    """

    __tablename__ = "controller_lease"

    controller_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("controller.id", ondelete="CASCADE"), primary_key=True
    )
    owner: Mapped[str] = mapped_column(String(100))
    job_id: Mapped[int | None] = mapped_column(RecordIdType, nullable=True)
    expires_at: Mapped[datetime] = mapped_column(UtcDateTime())


#: a provisioning job's states: queued → running → succeeded | failed
JOB_STATUSES = ("queued", "running", "succeeded", "failed")
#: a provisioning item's states; ``done`` only once the controller confirmed the committed configuration
ITEM_STATUSES = ("pending", "done", "failed", "skipped")


class ProvisioningJob(TimestampMixin, Base):
    """One push of (part of) a venue's LED map to its controllers."""

    __tablename__ = "provisioning_job"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    venue_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("venue.id", ondelete="CASCADE"), index=True
    )
    status: Mapped[str] = mapped_column(String(16), default="queued")
    #: the LED ids asked for; NULL: every LED of the venue
    requested_led_ids: Mapped[list[int] | None] = mapped_column(JSON, nullable=True)
    #: the venue's map version when the job was created (the configurations it pushes)
    map_version: Mapped[int] = mapped_column(Integer)
    #: why the job failed, or what happened to it (an interruption it resumed from)
    detail: Mapped[str | None] = mapped_column(Text, nullable=True)
    resumed_count: Mapped[int] = mapped_column(Integer, default=0)
    #: the worker running the job and until when its claim holds (renewed while it runs)
    lease_owner: Mapped[str | None] = mapped_column(String(100), nullable=True)
    lease_expires_at: Mapped[datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UtcDateTime(), nullable=True)

    items: Mapped[list[ProvisioningItem]] = relationship(
        back_populates="job", passive_deletes=True, order_by="ProvisioningItem.id"
    )

    __table_args__ = (
        CheckConstraint("status IN ('queued', 'running', 'succeeded', 'failed')", name="known_status"),
    )


class ProvisioningItem(Base):
    """One LED of a job: the configuration to push (copied from the map at job creation) and its outcome."""

    __tablename__ = "provisioning_item"

    id: Mapped[int] = mapped_column(RecordIdType, primary_key=True)
    job_id: Mapped[int] = mapped_column(
        RecordIdType, ForeignKey("provisioning_job.id", ondelete="CASCADE"), index=True
    )
    led_id: Mapped[int | None] = mapped_column(
        RecordIdType, ForeignKey("led.id", ondelete="SET NULL"), nullable=True, index=True
    )
    led_label: Mapped[str] = mapped_column(String(100), default="")
    controller_id: Mapped[int | None] = mapped_column(
        RecordIdType, ForeignKey("controller.id", ondelete="SET NULL"), nullable=True, index=True
    )
    channel: Mapped[int | None] = mapped_column(Integer, nullable=True)
    beacon_scheme: Mapped[str | None] = mapped_column(String(32), nullable=True)
    beacon_value: Mapped[int | None] = mapped_column(Integer, nullable=True)
    slot_time_ns: Mapped[int | None] = mapped_column(Integer, nullable=True)
    cdma_code_index: Mapped[int | None] = mapped_column(Integer, nullable=True)
    status: Mapped[str] = mapped_column(String(16), default="pending")
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    #: the controller already held (committed) this configuration: nothing was written
    already_held: Mapped[bool] = mapped_column(Boolean, default=False)
    confirmed_at: Mapped[datetime | None] = mapped_column(UtcDateTime(), nullable=True)

    job: Mapped[ProvisioningJob] = relationship(back_populates="items")

    __table_args__ = (
        CheckConstraint("status IN ('pending', 'done', 'failed', 'skipped')", name="known_status"),
    )


# Counts shown in listings, computed in the same SELECT (no N+1 queries).
Venue.led_count = column_property(
    select(func.count(Led.id)).where(Led.venue_id == Venue.id).correlate_except(Led).scalar_subquery(),
    deferred=False,
)
Controller.led_count = column_property(
    select(func.count(Led.id))
    .where(Led.controller_id == Controller.id)
    .correlate_except(Led)
    .scalar_subquery(),
    deferred=False,
)
