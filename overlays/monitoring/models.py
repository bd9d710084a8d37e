"""ORM of the monitoring store (SQLAlchemy 2): sites, epochs, subjects, measurements.

A *subject* is anything watched: a marker ``pair``, a ``crack`` (fine-crack widths),
a ``sensor`` or a single ``marker``. A *measurement* is one value of one quantity of a
subject at one time, with its standard uncertainty and unit, and where it came from
(``source``: ``markers``, ``cracks``, ``sensor``...). An *assessment* is the verdict of
the baseline model on one measurement (expected value, residual, status).

Times are stored as naive UTC (portable between SQLite and PostgreSQL) and returned
as timezone-aware UTC datetimes. The schema is created and upgraded by the Alembic
migrations shipped in `overlays/monitoring/migrations/` (run by `store.open_store`);
change a model → add a migration.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import (
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

SUBJECT_KINDS = ("pair", "crack", "sensor", "marker")
STATUSES = ("normal", "watch", "alert")


class UTCDateTime(TypeDecorator):
    """A datetime stored as naive UTC, returned timezone-aware (UTC).

    Naive inputs are taken as UTC (the sensor CSV convention).
    """

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is not None:
            value = value.astimezone(dt.UTC).replace(tzinfo=None)
        return value

    def process_result_value(self, value: dt.datetime | None, dialect) -> dt.datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=dt.UTC)


class Base(DeclarativeBase):
    pass


class SiteRow(Base):
    """One heritage site. A store normally holds one; a shared PostgreSQL many."""

    __tablename__ = "sites"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key: Mapped[str] = mapped_column(String(200), unique=True)
    """Stable key: the site's name in site.toml."""
    name: Mapped[str] = mapped_column(String(400), default="")
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())

    subjects: Mapped[list[SubjectRow]] = relationship(back_populates="site")
    epochs: Mapped[list[EpochRow]] = relationship(back_populates="site")


class EpochRow(Base):
    """An acquisition epoch (ISO date of its photos folder)."""

    __tablename__ = "epochs"
    __table_args__ = (UniqueConstraint("site_id", "name", name="uq_epoch_site_name"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(10))
    """ISO date, e.g. "2026-03-01"."""
    time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    """Time assigned to the epoch's measures (noon UTC of its date)."""
    status: Mapped[str] = mapped_column(String(20), default="ok")
    """"ok" or "n.a." (as written by the markers step)."""

    site: Mapped[SiteRow] = relationship(back_populates="epochs")


class SubjectRow(Base):
    """Something watched: a pair, a crack, a sensor or a marker."""

    __tablename__ = "subjects"
    __table_args__ = (UniqueConstraint("site_id", "kind", "key", name="uq_subject_site_kind_key"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(20))
    """One of SUBJECT_KINDS."""
    key: Mapped[str] = mapped_column(String(200))
    """Its id in site.toml (pair "27-20", crack "C1", sensor "TH1", marker "27")."""
    name: Mapped[str] = mapped_column(String(400), default="")
    crack: Mapped[str | None] = mapped_column(String(200), nullable=True)
    """Crack the subject belongs to (pairs, crackmeters), if any."""
    detail: Mapped[str | None] = mapped_column(Text, nullable=True)
    """Free JSON (sensor kind, marker ids...)."""

    site: Mapped[SiteRow] = relationship(back_populates="subjects")
    measurements: Mapped[list[MeasurementRow]] = relationship(back_populates="subject")


class MeasurementRow(Base):
    """One value of one quantity of a subject at one time."""

    __tablename__ = "measurements"
    __table_args__ = (
        UniqueConstraint(
            "subject_id", "quantity", "time", "source", name="uq_measurement_identity"
        ),
        Index("ix_measurement_series", "subject_id", "quantity", "time"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id", ondelete="CASCADE"))
    epoch_id: Mapped[int | None] = mapped_column(
        ForeignKey("epochs.id", ondelete="SET NULL"), nullable=True
    )
    time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    quantity: Mapped[str] = mapped_column(String(100))
    """E.g. "opening_mm", "max_width_mm", "temperature"."""
    value: Mapped[float] = mapped_column(Float)
    sigma: Mapped[float | None] = mapped_column(Float, nullable=True)
    """Standard uncertainty (1 σ), same unit as `value`; None when unknown."""
    unit: Mapped[str] = mapped_column(String(20), default="")
    source: Mapped[str] = mapped_column(String(200), default="")
    """Where it came from: "markers", "cracks", "sensor:sensors/TH1.csv"..."""

    subject: Mapped[SubjectRow] = relationship(back_populates="measurements")


class AssessmentRow(Base):
    """The baseline model's verdict on one measured value (rewritten by each run)."""

    __tablename__ = "assessments"
    __table_args__ = (
        UniqueConstraint("subject_id", "quantity", "time", name="uq_assessment_identity"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id", ondelete="CASCADE"))
    quantity: Mapped[str] = mapped_column(String(100))
    time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    value: Mapped[float] = mapped_column(Float)
    expected: Mapped[float | None] = mapped_column(Float, nullable=True)
    """Value the seasonal model predicts (None under fixed limits)."""
    residual: Mapped[float | None] = mapped_column(Float, nullable=True)
    """value - expected."""
    sigma: Mapped[float | None] = mapped_column(Float, nullable=True)
    """Standard deviation of the residual (measurement ⊕ model scatter)."""
    limit: Mapped[float | None] = mapped_column(Float, nullable=True)
    """The limit crossed or compared against (alert level)."""
    status: Mapped[str] = mapped_column(String(10))
    """One of STATUSES."""
    method: Mapped[str] = mapped_column(String(20))
    """"seasonal" (residual of the seasonal model) or "limits" (site.toml thresholds)."""
    message: Mapped[str] = mapped_column(Text, default="")
    onset: Mapped[bool] = mapped_column(Boolean, default=False)
    """True when this value starts an episode (a status worse than the previous
    value's, a criterion newly in alert, a level change, an outlier); False while a
    status merely persists."""
    findings: Mapped[str | None] = mapped_column(Text, nullable=True)
    """JSON list of every criterion's finding (`alerts.Finding.to_json`)."""


class NotificationRow(Base):
    """One alert event told (or tried) to one target: what makes notifying idempotent."""

    __tablename__ = "notifications"
    __table_args__ = (
        UniqueConstraint("site_id", "event", "target", name="uq_notification_event_target"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    event: Mapped[str] = mapped_column(String(400))
    """``onset|end kind/subject/quantity@time`` (ISO UTC)."""
    target: Mapped[str] = mapped_column(String(400))
    """``email:<host>:<recipients>`` or ``webhook:<url>`` (no secret)."""
    status: Mapped[str] = mapped_column(String(10))
    """"sent" or "failed" (tried again on the next run)."""
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
