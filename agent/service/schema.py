"""The service's tables (SQLAlchemy 2): users and tokens, approvals, schedules, the run
catalog, the model catalog, leases, service instances and the audit log.

The run directory on disk stays the audit record of a test; its row here is the
catalog entry every instance sharing the database can list. Times are timezone-aware
UTC. Migrations (``agent/service/migrations``) create and change these tables; this
module is what the code and the migrations agree on.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Float, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

__all__ = [
    "ApprovalRow",
    "AuditRow",
    "Base",
    "InstanceRow",
    "LeaseRow",
    "ModelRow",
    "MonitorRow",
    "RetestRow",
    "RunRow",
    "ScheduleRow",
    "SpendRow",
    "TokenRow",
    "UserRow",
    "as_utc",
    "iso",
]

UtcDateTime = DateTime(timezone=True)


def as_utc(t: datetime) -> datetime:
    """A time read back from a ``UtcDateTime`` column, aware: SQLite gives it back naive
    (it was stored as UTC), PostgreSQL aware."""
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


def iso(t: datetime | None) -> str | None:
    """A ``UtcDateTime`` column's value as ISO 8601 with its offset (``None`` stays)."""
    return None if t is None else as_utc(t).isoformat()


class Base(DeclarativeBase):
    """The tables' common base."""


class UserRow(Base):
    """A person who may use the service, with one role."""

    __tablename__ = "users"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(80), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    created_at: Mapped[datetime] = mapped_column(UtcDateTime)


class TokenRow(Base):
    """A bearer token (only its SHA-256 is kept) and until when it is good."""

    __tablename__ = "tokens"

    digest: Mapped[str] = mapped_column(String(64), primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    expires_at: Mapped[datetime] = mapped_column(UtcDateTime)


class ApprovalRow(Base):
    """A signed approval: for one manual trigger, or standing (scheduled runs between two
    dates, at most ``max_runs`` of them). The columns are copies for listing; what
    decides is the signed ``doc`` and the signed spend records (``spends``)."""

    __tablename__ = "approvals"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    instance: Mapped[str] = mapped_column(String(80))
    plan: Mapped[str] = mapped_column(String(120))
    kind: Mapped[str] = mapped_column(String(16))  # "manual" or "standing"
    approved_by: Mapped[str] = mapped_column(String(80))
    valid_from: Mapped[datetime] = mapped_column(UtcDateTime)
    valid_until: Mapped[datetime] = mapped_column(UtcDateTime)
    max_runs: Mapped[int] = mapped_column(Integer)
    runs_used: Mapped[int] = mapped_column(Integer, default=0)
    doc: Mapped[dict[str, Any]] = mapped_column(JSON)  # the signed approval
    created_at: Mapped[datetime] = mapped_column(UtcDateTime)
    spends: Mapped[list[SpendRow]] = relationship(order_by="SpendRow.n", viewonly=True)


class SpendRow(Base):
    """One run's signed use of an approval: run ``n`` of its ``max_runs`` (one row per
    ``n``, so two starts never both spend the same run of it)."""

    __tablename__ = "approval_spends"

    approval_id: Mapped[int] = mapped_column(
        ForeignKey("approvals.id", ondelete="CASCADE"), primary_key=True
    )
    n: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(String(32))
    at: Mapped[datetime] = mapped_column(UtcDateTime)
    doc: Mapped[dict[str, Any]] = mapped_column(JSON)  # the signed spend record


class ScheduleRow(Base):
    """When a plan may be tested unattended: a trigger, windows, blackouts; disabled
    (never given to the scheduler) when its spec no longer validates at a start."""

    __tablename__ = "schedules"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    instance: Mapped[str] = mapped_column(String(80))
    plan: Mapped[str] = mapped_column(String(120))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)  # trigger, windows, blackouts
    created_by: Mapped[str] = mapped_column(String(80))
    created_at: Mapped[datetime] = mapped_column(UtcDateTime)
    last_fire_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
    last_result: Mapped[str] = mapped_column(Text, default="")
    disabled_reason: Mapped[str | None] = mapped_column(Text, nullable=True)


class RunRow(Base):
    """One test run of any instance: the catalog entry for its run directory."""

    __tablename__ = "runs"
    __table_args__ = (Index("ix_runs_created", "created_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    instance: Mapped[str] = mapped_column(String(80))
    plan: Mapped[str] = mapped_column(String(120))
    trigger: Mapped[str] = mapped_column(String(40))  # "manual", "schedule 3", "recovery"
    requested_by: Mapped[str] = mapped_column(String(80))
    state: Mapped[str] = mapped_column(String(20))
    reason: Mapped[str] = mapped_column(Text, default="")
    cause: Mapped[str | None] = mapped_column(String(40), nullable=True)
    run_dir: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime)
    ended_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
    returns: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list)
    progress: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class ModelRow(Base):
    """One fitted model: what an MPC tool pulls, newest first per CV/MV pair; approved
    for use by an engineer (who, when), and then its pair's current model until another
    is approved or it is withdrawn (``current_pair``: the pair's digest while it is, so
    the database itself keeps one current model per pair)."""

    __tablename__ = "models"
    __table_args__ = (
        Index("ix_models_pair", "pv", "mv", "created_at"),
        Index("ux_models_current_pair", "current_pair", unique=True),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    instance: Mapped[str] = mapped_column(String(80))
    pv: Mapped[str] = mapped_column(String(120))
    mv: Mapped[str] = mapped_column(String(120))
    type: Mapped[str] = mapped_column(String(20))
    gain: Mapped[float] = mapped_column(Float)
    deadtime_s: Mapped[float] = mapped_column(Float)
    lag_s: Mapped[float] = mapped_column(Float)
    grade: Mapped[str] = mapped_column(String(2))
    conditions: Mapped[dict[str, Any]] = mapped_column(JSON)
    doc: Mapped[dict[str, Any]] = mapped_column(JSON)  # the entry of models.json
    created_at: Mapped[datetime] = mapped_column(UtcDateTime)
    approved_by: Mapped[str | None] = mapped_column(String(80), nullable=True)
    approved_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
    withdrawn_by: Mapped[str | None] = mapped_column(String(80), nullable=True)
    withdrawn_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
    current_pair: Mapped[str | None] = mapped_column(String(64), nullable=True)


class LeaseRow(Base):
    """A lease on one node of one DCS (an MV or a watchdog), held by a run or recovery of
    one instance."""

    __tablename__ = "leases"

    key: Mapped[str] = mapped_column(String(400), primary_key=True)
    holder: Mapped[str] = mapped_column(String(200))
    instance: Mapped[str] = mapped_column(String(80))
    acquired_at: Mapped[datetime] = mapped_column(UtcDateTime)


class InstanceRow(Base):
    """A service instance sharing the database: its DCS and when it was last seen."""

    __tablename__ = "instances"

    name: Mapped[str] = mapped_column(String(80), primary_key=True)
    endpoint: Mapped[str] = mapped_column(Text)
    boot: Mapped[str] = mapped_column(String(32))  # which start of it
    started_at: Mapped[datetime] = mapped_column(UtcDateTime)
    seen_at: Mapped[datetime] = mapped_column(UtcDateTime)


class AuditRow(Base):
    """One API action: who, what, on which target, with what answer."""

    __tablename__ = "audit"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(UtcDateTime)
    instance: Mapped[str] = mapped_column(String(80))
    user: Mapped[str] = mapped_column(String(80))
    action: Mapped[str] = mapped_column(String(200))
    status: Mapped[int] = mapped_column(Integer)
    detail: Mapped[str] = mapped_column(Text, default="")


class MonitorRow(Base):
    """One window's judgement of a model in use (model-quality monitoring): the window,
    the figures, and the pair's verdict after it (``state``: the rule's counters)."""

    __tablename__ = "monitor_verdicts"
    __table_args__ = (Index("ix_monitor_model", "model_id", "window_end"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    instance: Mapped[str] = mapped_column(String(80))
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"))
    window_start: Mapped[datetime] = mapped_column(UtcDateTime)
    window_end: Mapped[datetime] = mapped_column(UtcDateTime)
    checked_by: Mapped[str] = mapped_column(String(80))
    verdict: Mapped[str] = mapped_column(String(16))
    check: Mapped[dict[str, Any]] = mapped_column(JSON)
    state: Mapped[dict[str, Any]] = mapped_column(JSON)


class RetestRow(Base):
    """A re-test the monitoring proposed: the plan file written for the drifting MVs
    (approved and run as any plan is, never by itself), and why."""

    __tablename__ = "retests"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    instance: Mapped[str] = mapped_column(String(80))
    plan_id: Mapped[str] = mapped_column(String(200))
    source_plan: Mapped[str] = mapped_column(String(200))
    model_ids: Mapped[list[int]] = mapped_column(JSON)
    reason: Mapped[str] = mapped_column(Text)
    proposed_at: Mapped[datetime] = mapped_column(UtcDateTime)
