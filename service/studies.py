"""Study operations used by the API and the CLI: submit, cancel, retry, reap."""

from __future__ import annotations

import logging
import time
from datetime import UTC, datetime, timedelta

from sqlalchemy import Connection, func, select, text, update
from sqlalchemy.orm import Session

from .config import Settings
from .db.models import Case, Study, utcnow
from .db.queries import (
    create_study,
    lost_queued,
    refresh_study_state,
    requeue,
    server_cases,
    stale_running,
    unsent_queued,
)
from .db.session import session_factory, session_scope
from .executor import Executor
from .runner import claimant_alive, claimant_gone
from .study import StudyDefinition, expand

log = logging.getLogger("ttbi.studies")


def hand_over(settings: Settings, executor: Executor, case_ids: list[str], urgent: bool = False) -> bool:
    """Give cases to the executor (`urgent`: ahead of the queued ones); if it cannot take them (broker down), mark
    them unsent so the reaper sends them as soon as the broker answers again. Returns whether they were handed
    over."""
    try:
        executor.submit(case_ids, urgent=urgent)
        return True
    except Exception as error:  # kombu/redis raise many types for an unreachable broker
        log.warning("%d case(s) not handed to the executor (%s: %s); the reaper sends them later", len(case_ids),
                    type(error).__name__, error)
        with session_scope(settings.database_url) as session:
            for chunk in range(0, len(case_ids), 500):
                session.execute(update(Case).where(Case.id.in_(case_ids[chunk : chunk + 500]), Case.state == "queued")
                                .values(queued_at=None))
        return False


def submit_study(settings: Settings, definition: StudyDefinition, executor: Executor | None,
                 owner: str | None = None, local_run: str | None = None) -> str:
    """Expand, store and enqueue a study; returns its id. Raises StudyError for invalid studies.

    `local_run`: the local `ttbi run` that runs it (its lease starts in the same transaction, so the server never
    sees its cases unowned); None: the server runs it."""
    specs = expand(definition, settings.max_cases_per_study, settings.max_steps_per_case)
    with session_scope(settings.database_url) as session:
        study = create_study(session, definition, specs, owner)
        if local_run is not None:
            study.local_run, study.local_run_heartbeat_at = local_run, utcnow()
        study_id = study.id
        queued = list(session.execute(
            select(Case.id).where(Case.study_id == study_id, Case.state == "queued").order_by(Case.position)
        ).scalars())
    if executor is not None and queued:
        hand_over(settings, executor, queued)  # stored either way: the id is valid, the cases run later if not now
    return study_id


def queued_cases(settings: Settings, study_id: str) -> list[str]:
    with session_scope(settings.database_url) as session:
        return list(session.execute(
            select(Case.id).where(Case.study_id == study_id, Case.state == "queued").order_by(Case.position)
        ).scalars())


def cancel_study(settings: Settings, study_id: str) -> None:
    """Queued cases are cancelled at once; running ones stop at their next progress check, and those whose process
    is gone (no heartbeat for the stale-after time, or its process no longer exists on this host) at once."""
    with session_scope(settings.database_url) as session:
        session.execute(update(Study).where(Study.id == study_id).values(cancel_requested=True))
        session.execute(update(Case).where(Case.study_id == study_id, Case.state == "queued")
                        .values(state="cancelled"))
        lost = _lost_running(session, study_id, settings.stale_after_seconds)
        if lost:
            session.execute(update(Case).where(Case.id.in_(lost), Case.state == "running")
                            .values(state="cancelled", finished_at=utcnow()))
        refresh_study_state(session, study_id)


class StudyBusy(Exception):
    """The study's cases are run by another process (a live local run, or the server): nothing was changed."""


def _aware(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)  # SQLite returns naive UTC datetimes


def local_run_alive(study: Study, stale_after: float) -> bool:
    """Whether the local run that owns the study still runs it: it has not released its lease, and its process
    exists (judged exactly on this host) or, from another host, it renewed the lease within `stale_after` s."""
    if study.local_run is None or study.local_run_heartbeat_at is None:
        return False
    alive = claimant_alive(study.local_run)
    if alive is not None:
        return alive
    return _aware(study.local_run_heartbeat_at) >= utcnow() - timedelta(seconds=stale_after)


def describe_local_run(local_run: str) -> str:
    host, pid = local_run.split("|")[0].split("/")[0], local_run.split("|")[1]
    return f"a local 'ttbi run' (process {pid} on {host})"


def _lost_running(session: Session, study_id: str, stale_after: float) -> list[str]:
    """Running cases of the study whose process is gone: no heartbeat for `stale_after` s, or its process no longer
    exists on this host."""
    rows = session.execute(select(Case.id, Case.claimed_by).where(Case.study_id == study_id,
                                                                  Case.state == "running")).all()
    stale = set(stale_running(session, stale_after, Case.study_id == study_id))
    return [case_id for case_id, claimed_by in rows if case_id in stale or claimant_gone(claimed_by)]


def _take_over(session: Session, study_id: str, local_run: str | None, stale_after: float) -> bool:
    """Make `local_run` (None: the server) the owner of the study, in the caller's transaction; returns whether the
    study changed hands. Raises StudyBusy, changing nothing, while another owner runs it: a local run whose process
    lives, or the server while it has queued or running cases of the study."""
    study = session.execute(select(Study).where(Study.id == study_id).with_for_update()
                            .execution_options(populate_existing=True)).scalar_one()
    short = study_id[:8]
    if study.local_run == local_run:
        if local_run is not None:
            study.local_run_heartbeat_at = utcnow()
        return False
    if study.local_run is not None and local_run_alive(study, stale_after):
        raise StudyBusy(f"study {short} is being run by {describe_local_run(study.local_run)}: wait for it to "
                        f"finish, or stop it (Ctrl-C there, or 'ttbi cancel {short}') and try again")
    if study.local_run is None and local_run is not None:
        active = session.execute(select(func.count()).where(Case.study_id == study_id,
                                                            Case.state.in_(("queued", "running")))).scalar_one()
        if active:
            raise StudyBusy(f"study {short} is run by the server ({active} case(s) queued or running): follow it "
                            f"with 'ttbi status {short} --server URL'; to run it here instead, cancel it ('ttbi cancel "
                            f"{short}') and then 'ttbi retry {short}'")
    study.local_run = local_run
    study.local_run_heartbeat_at = utcnow() if local_run is not None else None
    return True


def requeue_study(settings: Settings, study_id: str, executor: Executor | None, states: tuple[str, ...],
                  local_run: str | None = None) -> int:
    """Take the study over for `local_run` (None: the server) and queue its cases in `states` again from scratch;
    returns how many cases were handed to the executor.

    A study that changed hands also brings the previous owner's unfinished cases: queued ones, and running ones
    whose process is gone. Raises StudyBusy while another owner runs the study."""
    with session_scope(settings.database_url) as session:
        changed = _take_over(session, study_id, local_run, settings.stale_after_seconds)
        if changed:
            requeue(session, _lost_running(session, study_id, settings.stale_after_seconds))
        rows = session.execute(select(Case.id, Case.state).where(Case.study_id == study_id)
                               .order_by(Case.position)).all()
        again = [case_id for case_id, state in rows if state in states]
        # The previous owner's queued cases are in no queue of the new one; the current owner's are.
        ids = [case_id for case_id, state in rows if state in states or (changed and state == "queued")]
        if again:
            session.execute(update(Case).where(Case.id.in_(again))
                            .values(state="queued", deliveries=0, error=None, progress=0.0, finished_at=None,
                                    heartbeat_at=None))
            session.execute(update(Study).where(Study.id == study_id)
                            .values(cancel_requested=False, finished_at=None))
        if ids:
            session.execute(update(Case).where(Case.id.in_(ids)).values(queued_at=utcnow()))
        refresh_study_state(session, study_id)
    if executor is not None and ids:
        hand_over(settings, executor, ids)
    return len(ids)


RETRIED = ("failed", "cancelled")


def retry_study(settings: Settings, study_id: str, executor: Executor | None, local_run: str | None = None) -> int:
    """Queue the failed and cancelled cases of a study again (for `local_run`, or the server if None); returns how
    many cases were handed over. Raises StudyBusy while another owner runs the study."""
    return requeue_study(settings, study_id, executor, RETRIED, local_run)


class LocalLease:
    """A local run's hold on its study, on the same heartbeat as its cases': renewed every TTBI_HEARTBEAT_SECONDS
    while it runs, released when it stops. The server skips the study's cases whatever the lease says; another
    process may take the study over only once the lease is released or its process is gone (see local_run_alive).
    """

    def __init__(self, settings: Settings, study_id: str, local_run: str):
        self.settings, self.study_id, self.local_run = settings, study_id, local_run

    def renew(self, executor: Executor) -> list[str]:
        """Renew the lease and recover this run's lost cases: running ones whose pool process is gone, and queued
        ones while the pool holds nothing (a pool process died and took the queue with it). Returns the cases handed
        to the pool again; raises StudyBusy if the study has been taken over (this run must stop)."""
        with session_scope(self.settings.database_url) as session:
            held = session.execute(update(Study).where(Study.id == self.study_id, Study.local_run == self.local_run)
                                   .values(local_run_heartbeat_at=utcnow())).rowcount
            if not held:
                raise StudyBusy(f"study {self.study_id[:8]} was taken over by another process; this run stops")
            lost = _lost_running(session, self.study_id, self.settings.stale_after_seconds)
            requeue(session, lost)
            if executor.backlog() == 0:
                lost += [i for i in session.execute(select(Case.id).where(
                    Case.study_id == self.study_id, Case.state == "queued").order_by(Case.position)).scalars()
                    if i not in lost]
            if lost:
                refresh_study_state(session, self.study_id)
        if lost:
            log.warning("%d case(s) of study %s lost by the pool, handed to it again", len(lost), self.study_id[:8])
            executor.submit(lost)
        return lost

    def release(self) -> None:
        """The run stops (its pool's processes are stopped): its running cases go back to queued for the next run,
        and the lease is released at once."""
        with session_scope(self.settings.database_url) as session:
            held = session.execute(update(Study).where(Study.id == self.study_id, Study.local_run == self.local_run)
                                   .values(local_run_heartbeat_at=None)).rowcount
            if held:  # never another owner's cases (this run may have been refused the study)
                requeue(session, _lost_running(session, self.study_id, self.settings.stale_after_seconds))
                refresh_study_state(session, self.study_id)


def reap(settings: Settings, executor: Executor | None, judge_stale: bool = True) -> list[str]:
    """Hand cases to the executor again when their message is gone; returns their ids.

    - running cases whose heartbeat is stale (their worker died): back to queued (unless `judge_stale` is False);
    - queued cases never handed over (the broker was down when they were submitted), once the broker answers;
    - queued cases handed over long ago while the executor holds no message at all (Redis restarted and lost its
      queue, or the API that owned the local pool stopped). A message that still exists somewhere only leads to a
      duplicate delivery, which run_case skips.

    Only the server's studies: a study owned by a local `ttbi run` (Study.local_run) is never touched, whether that
    run lives or not (a stopped run's study waits for `ttbi run FILE` or a retry).
    """
    mine = server_cases()
    with session_scope(settings.database_url) as session:
        stale = stale_running(session, settings.stale_after_seconds, mine) if judge_stale else []
        requeue(session, stale)
        for study_id in {session.get(Case, i).study_id for i in stale}:
            refresh_study_state(session, study_id)
        backlog = executor.backlog() if executor is not None else None
        ids: list[str] = []
        if backlog is not None:
            ids += [i for i in unsent_queued(session, mine) if i not in stale]
        if backlog == 0:
            ids += [i for i in lost_queued(session, settings.lost_message_after_seconds, mine)
                    if i not in stale + ids]
    if executor is not None and stale:
        hand_over(settings, executor, stale, urgent=True)  # their worker died mid-case: next, not last
    if executor is not None and ids:
        hand_over(settings, executor, ids)
    return stale + ids


class Reaper:
    """The reaper of a deployment: one at a time, however many API processes run.

    On PostgreSQL the process holding a session-level advisory lock reaps; the others try to take the lock at each
    tick, so another takes over within one interval when the holder stops (its connection closes and the lock goes
    with it). The embedded SQLite store has one API process, which always reaps.

    Stale heartbeats are judged only once this reaper has reached the store for a whole stale-after period: after an
    outage of the store (or a start) the running cases' heartbeats are old because nobody could write them, not
    because their workers are gone, and they get that long to beat again.
    """

    LOCK_KEY = 0x7474_6269_7265_6170  # "ttbireap"; any constant shared by every process of the deployment

    def __init__(self, settings: Settings, executor: Executor | None):
        self.settings = settings
        self.executor = executor
        self.connection: Connection | None = None
        self.elected = not settings.database_url.startswith("postgres")
        self.reachable_since: float | None = None  # time.monotonic() of the first tick since the store answered

    def _store_answered(self) -> None:
        if self.reachable_since is None:
            self.reachable_since = time.monotonic()

    def _hold_lock(self) -> bool:
        if not self.settings.database_url.startswith("postgres"):
            self._store_answered()  # not asked yet: reap() below tells, and forgets it if the store does not answer
            return True
        engine = session_factory(self.settings.database_url).kw["bind"]
        try:
            if self.connection is None:
                connection = engine.connect()
                got = connection.execute(text("SELECT pg_try_advisory_lock(:key)"),
                                         {"key": self._key()})
                if not got.scalar():
                    connection.rollback()
                    connection.close()
                    self._store_answered()
                    return False
                connection.commit()
                self.connection = connection
                log.info("this process is the reaper (advisory lock %x)", self.LOCK_KEY)
            else:
                self.connection.execute(text("SELECT 1"))  # the lock lives as long as this connection
                self.connection.commit()
            self._store_answered()
            return True
        except Exception as error:  # connection lost: so is the lock; try again next tick
            log.warning("reaper lock lost (%s)", type(error).__name__)
            self.reachable_since = None
            if self.connection is not None:
                self.connection.invalidate()
                self.connection = None
            return False

    def tick(self) -> list[str]:
        self.elected = self._hold_lock()
        if not self.elected or self.reachable_since is None:
            return []
        try:
            return reap(self.settings, self.executor,
                        judge_stale=time.monotonic() - self.reachable_since >= self.settings.stale_after_seconds)
        except Exception:
            self.reachable_since = None
            raise

    def close(self) -> None:
        if self.connection is not None:
            try:
                # Released now rather than when the server notices the closed connection: the next process takes
                # over at its next tick.
                self.connection.execute(text("SELECT pg_advisory_unlock(:key)"), {"key": self._key()})
                self.connection.commit()
            except Exception:  # the connection is gone already, and the lock with it
                pass
            finally:
                self.connection.invalidate()
                self.connection = None

    def _key(self) -> int:
        return self.LOCK_KEY - 2**64 if self.LOCK_KEY >= 2**63 else self.LOCK_KEY  # PostgreSQL's bigint


def delete_study(settings: Settings, study_id: str) -> dict[str, int]:
    """Delete a study, its cases, peaks and time histories in one transaction.

    Results that other studies reuse are kept: they move to one of the reusing cases, which then owns them.
    Running cases of the deleted study find no row when they finish and store nothing.
    """
    from sqlalchemy import delete, func

    from .db.models import Peak, Series

    with session_scope(settings.database_url) as session:
        own = select(Case.id).where(Case.study_id == study_id)
        heirs = session.execute(
            select(Case.result_case_id, func.min(Case.id))
            .where(Case.result_case_id.in_(own), Case.study_id != study_id)
            .group_by(Case.result_case_id)
        ).all()
        for source, heir in heirs:
            source_case = session.get(Case, source)
            session.execute(update(Peak).where(Peak.case_id == source).values(case_id=heir))
            session.execute(update(Series).where(Series.case_id == source).values(case_id=heir))
            session.execute(update(Case).where(Case.result_case_id == source, Case.study_id != study_id)
                            .values(result_case_id=heir))
            session.execute(update(Case).where(Case.id == heir)
                            .values(meta=source_case.meta, wall_time=source_case.wall_time))
        own_ids = list(session.execute(own).scalars())
        counts = {"cases": len(own_ids), "results_kept_for_other_studies": len(heirs)}
        for chunk in range(0, len(own_ids), 500):
            ids = own_ids[chunk : chunk + 500]
            session.execute(delete(Series).where(Series.case_id.in_(ids)))
            session.execute(delete(Peak).where(Peak.case_id.in_(ids)))
            session.execute(delete(Case).where(Case.id.in_(ids)))
        session.execute(delete(Study).where(Study.id == study_id))
    return counts


def unfinished_study(settings: Settings, definition: StudyDefinition) -> str | None:
    """The newest study with exactly this definition that has not finished (an interrupted `ttbi run`)."""
    wanted = definition.model_dump(mode="json")
    with session_scope(settings.database_url) as session:
        candidates = session.execute(
            select(Study.id, Study.definition).where(Study.name == definition.name,
                                                     Study.state.in_(("queued", "running")))
            .order_by(Study.created_at.desc())
        ).all()
    return next((sid for sid, stored in candidates if stored == wanted), None)


def resume_study(settings: Settings, study_id: str, executor: Executor, local_run: str,
                 cancelled: bool = False) -> int:
    """Carry on a study in this local run: its unfinished cases (those of a stopped run), and its cancelled ones if
    `cancelled`; returns how many were handed to the executor. Raises StudyBusy while another owner runs it."""
    return requeue_study(settings, study_id, executor, ("cancelled",) if cancelled else (), local_run)
