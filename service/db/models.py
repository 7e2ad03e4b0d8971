"""SQLAlchemy 2 models of the store: studies, cases, peaks and time histories."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from ..states import CASE_STATES

# The store refuses any other state (a typo in an UPDATE would otherwise strand a case forever).
CASE_STATE_CHECK = "state IN (" + ", ".join(f"'{state}'" for state in CASE_STATES) + ")"


def new_id() -> str:
    return uuid.uuid4().hex


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map = {dict: JSON, list: JSON}


class Study(Base):
    __tablename__ = "studies"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(200), index=True)
    description: Mapped[str] = mapped_column(Text, default="")
    owner: Mapped[str | None] = mapped_column(String(100), index=True, nullable=True)
    definition: Mapped[dict] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    event_seq: Mapped[int] = mapped_column(Integer, default=0)
    # Who hands the study's cases to an executor. NULL: the deployment's server (the API's reaper and executor, the
    # Celery workers). Else the local `ttbi run` / `ttbi retry` process that runs it (service.runner.claimant()),
    # whose lease is `local_run_heartbeat_at` (NULL once it released the study). The server never runs, re-queues or
    # claims a case of a study it does not own, and a local run never one of the server's (service/studies.py).
    local_run: Mapped[str | None] = mapped_column(String(300), nullable=True)
    local_run_heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class Case(Base):
    __tablename__ = "cases"
    __table_args__ = (
        Index("ix_cases_study_state", "study_id", "state"),
        Index("ix_cases_hash_state", "model_hash", "state"),
        Index("ix_cases_state_queued_at", "state", "queued_at"),
        CheckConstraint(CASE_STATE_CHECK, name="ck_cases_state"),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    study_id: Mapped[str] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"), index=True)
    position: Mapped[int] = mapped_column(Integer)
    params: Mapped[dict] = mapped_column(JSON)  # axis path -> label of its value
    model: Mapped[dict] = mapped_column(JSON)  # the fully resolved solver model
    model_hash: Mapped[str] = mapped_column(String(64))
    # Indexed copies of the axis values most used in filters.
    speed: Mapped[float] = mapped_column(Float, index=True)
    defect: Mapped[str] = mapped_column(String(100), index=True)
    seed: Mapped[int] = mapped_column(Integer, default=0)
    is_baseline: Mapped[bool] = mapped_column(Boolean, default=False)
    added_baseline: Mapped[bool] = mapped_column(Boolean, default=False)
    baseline_case_id: Mapped[str | None] = mapped_column(String(32), index=True, nullable=True)
    # The case whose peaks and series this case reports: itself, or the case it reused.
    result_case_id: Mapped[str | None] = mapped_column(String(32), index=True, nullable=True)
    state: Mapped[str] = mapped_column(String(16), default="queued")
    deliveries: Mapped[int] = mapped_column(Integer, default=0)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    # When the case was last handed to the executor: a queued case whose message is older than this and that no
    # broker holds any more (Redis restarted, the API's local pool stopped) is handed over again by the reaper.
    queued_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), default=utcnow, nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    # Who runs the case (host name and process id), so that a claim whose process is gone is taken over at once.
    claimed_by: Mapped[str | None] = mapped_column(String(300), nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    wall_time: Mapped[float | None] = mapped_column(Float, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    meta: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    # solver.solver_fingerprint() of the run that computed this case's result (for a reused case: of the result it
    # reports). NULL for results stored before fingerprints existed: never reused, still readable.
    solver_fingerprint: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # The X-Request-ID of the request that submitted (or last retried) the case: every message sent for it, the
    # reaper's re-sends included, carries it to the worker's log lines.
    request_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    # The Celery worker (node name) whose process claimed the case; NULL for a local pool.
    worker: Mapped[str | None] = mapped_column(String(200), nullable=True)


class Lease(Base):
    """A named lease held by one process until `expires_at` unless renewed (the reaper's: service/studies.py).
    Taken over by another process once expired, so a frozen or partitioned holder cannot keep it."""

    __tablename__ = "leases"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    holder: Mapped[str] = mapped_column(String(300))
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    acquired_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class Worker(Base):
    """A Celery worker of the fleet, written by its main process every heartbeat (GET /api/v1/workers)."""

    __tablename__ = "workers"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)  # the node name, e.g. worker@host
    host: Mapped[str] = mapped_column(String(300))  # host and pid namespace (service.runner.claimant's first part)
    pid: Mapped[int] = mapped_column(Integer)
    version: Mapped[str] = mapped_column(String(100))
    solver_fingerprint: Mapped[str | None] = mapped_column(String(64), nullable=True)
    concurrency: Mapped[int] = mapped_column(Integer)
    state: Mapped[str] = mapped_column(String(16))  # running, draining (shutting down: takes no new case)
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    heartbeat_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class Peak(Base):
    __tablename__ = "peaks"
    __table_args__ = (Index("ix_peaks_metric_case", "metric", "case_id"),)

    case_id: Mapped[str] = mapped_column(ForeignKey("cases.id", ondelete="CASCADE"), primary_key=True)
    metric: Mapped[str] = mapped_column(String(100), primary_key=True)
    value: Mapped[float] = mapped_column(Float)


class Series(Base):
    __tablename__ = "series"

    case_id: Mapped[str] = mapped_column(ForeignKey("cases.id", ondelete="CASCADE"), primary_key=True)
    channel: Mapped[str] = mapped_column(String(100), primary_key=True)
    points: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)  # zlib-compressed little-endian float32


class ApiToken(Base):
    """A bearer token of the API. Only the SHA-256 of the secret is stored; the secret is shown once."""

    __tablename__ = "api_tokens"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(100), unique=True)  # also the owner of the studies it creates
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))  # first characters, to recognise a token without the secret
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class EventTicket(Base):
    """A short-lived, single-use permission to open one study's event stream (a browser's EventSource sends no
    bearer header). Made by the holder of an API token; only the SHA-256 of the random ticket is stored. The stream
    it opens belongs to that token: revoking the token ends it."""

    __tablename__ = "event_tickets"

    ticket_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    token_id: Mapped[str] = mapped_column(String(32), ForeignKey("api_tokens.id", ondelete="CASCADE"))
    study_id: Mapped[str] = mapped_column(String(32))
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), index=True)
