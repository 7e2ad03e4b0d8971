"""The worker fleet in the store: each Celery worker's main process writes its row (`workers`) every heartbeat,
and GET /api/v1/workers lists the rows with each worker's running cases (cases.worker)."""

from __future__ import annotations

import logging
import os
import threading
from datetime import UTC, datetime, timedelta
from importlib.metadata import PackageNotFoundError, version

from sqlalchemy import delete, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from .config import Settings
from .db.models import Case, Worker, utcnow
from .db.session import session_scope

log = logging.getLogger("ttbi.fleet")

# A worker row silent this long is removed from the fleet (a worker killed without its clean stop).
FORGET_AFTER_SECONDS = 3600.0


def ttbi_version() -> str:
    try:
        return version("ttbi")
    except PackageNotFoundError:  # run from a source tree without installing
        return "unknown"


def _aware(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)  # SQLite returns naive UTC datetimes


class WorkerHeartbeat:
    """A thread of a worker's main process that keeps its row current: state, concurrency, version, heartbeat."""

    def __init__(self, settings: Settings, name: str, concurrency: int):
        from solver.fingerprint import solver_fingerprint

        from .runner import _host

        self.settings, self.name = settings, name
        self.row = {"name": name, "host": _host(), "pid": os.getpid(), "version": ttbi_version(),
                    "solver_fingerprint": solver_fingerprint(), "concurrency": concurrency, "state": "running",
                    "started_at": utcnow()}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fleet-heartbeat", daemon=True)

    def start(self) -> WorkerHeartbeat:
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            try:
                self.beat()
            except Exception as error:  # the store briefly unreachable: the next beat tries again
                log.warning("worker heartbeat not stored (%s)", type(error).__name__)
            if self._stop.wait(self.settings.heartbeat_seconds):
                return

    def beat(self) -> None:
        with session_scope(self.settings.database_url) as session:
            values = {**self.row, "heartbeat_at": utcnow()}
            if not session.execute(update(Worker).where(Worker.name == self.name).values(**values)).rowcount:
                try:
                    with session.begin_nested():
                        session.execute(insert(Worker).values(**values))
                except IntegrityError:  # inserted meanwhile by a worker of the same name
                    pass

    def drain(self) -> None:
        """The worker is shutting down: it takes no new case and finishes (or hands back) its running ones."""
        self.row["state"] = "draining"
        try:
            self.beat()
        except Exception as error:
            log.warning("worker state not stored (%s)", type(error).__name__)

    def stop(self) -> None:
        """A clean stop: the row is removed."""
        self._stop.set()
        try:
            with session_scope(self.settings.database_url) as session:
                session.execute(delete(Worker).where(Worker.name == self.name, Worker.pid == self.row["pid"]))
        except Exception as error:  # forgotten after FORGET_AFTER_SECONDS instead
            log.warning("worker not removed from the fleet (%s)", type(error).__name__)


def fleet(session: Session, stale_after: float) -> tuple[list[dict], list[dict]]:
    """Every worker with its running cases, and the running cases of no listed worker (a local pool's, or of a
    worker gone from the fleet); heartbeat ages in seconds. A worker silent longer than `stale_after` is `lost`
    (killed, frozen or cut off); one silent for FORGET_AFTER_SECONDS is no longer listed."""
    now = utcnow()
    workers = session.execute(select(Worker).where(
        Worker.heartbeat_at >= now - timedelta(seconds=FORGET_AFTER_SECONDS)).order_by(Worker.name)).scalars().all()
    running = session.execute(select(Case.id, Case.study_id, Case.worker, Case.progress, Case.deliveries,
                                     Case.started_at, Case.heartbeat_at)
                              .where(Case.state == "running").order_by(Case.started_at)).all()

    def age(moment: datetime | None) -> float | None:
        return round((now - _aware(moment)).total_seconds(), 3) if moment is not None else None

    cases: dict[str | None, list[dict]] = {}
    for case_id, study_id, worker, progress, deliveries, started_at, heartbeat_at in running:
        cases.setdefault(worker, []).append({
            "id": case_id, "study_id": study_id, "progress": progress, "deliveries": deliveries,
            "started_at": started_at, "heartbeat_age_seconds": age(heartbeat_at)})
    out = []
    for w in workers:
        heartbeat_age = age(w.heartbeat_at)
        out.append({"name": w.name, "host": w.host.split("/")[0], "pid": w.pid, "version": w.version,
                    "solver_fingerprint": w.solver_fingerprint, "concurrency": w.concurrency,
                    "state": "lost" if heartbeat_age > stale_after else w.state, "started_at": w.started_at,
                    "heartbeat_at": w.heartbeat_at, "heartbeat_age_seconds": heartbeat_age,
                    "running_cases": cases.pop(w.name, [])})
    orphans = [case for cases_of in cases.values() for case in cases_of]
    return out, orphans
