"""Study operations used by the API and the CLI: submit, cancel, retry, delete, reap.

Cancel, retry and delete work in the caller's session: the caller checks the study (exists, is the caller's), the
operation locks it and changes it in the same transaction, and the caller commits; cases are handed to the executor
only after that commit (hand_over), so that no worker can claim a case whose change may still roll back.
"""

from __future__ import annotations

import logging
import time
from datetime import UTC, datetime, timedelta

from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from .config import Settings
from .db.models import Study, utcnow
from .db.queries import (
    active_count,
    cancel_running,
    case_states,
    create_study,
    delete_study_rows,
    locked_study,
    lost_queued,
    mark_sent,
    mark_unsent,
    queued_cases,
    refresh_study_state,
    renew_local_run,
    request_cancel,
    requeue,
    requeue_unchanged,
    restart_cases,
    running_claims,
    running_rows,
    sent_counts,
    server_cases,
    stale_running,
    unsent_queued,
)
from .db.session import guarded_session_factory, session_scope
from .executor import Executor
from .lease import StoreLease
from .observability import LOST_MESSAGES, REAPED, count, request_id
from .runner import claimant_alive, claimant_gone
from .states import CASE_RETRIED
from .study import StudyDefinition, expand

log = logging.getLogger("ttbi.studies")


def hand_over(settings: Settings, executor: Executor | None, case_ids: list[str], urgent: bool = False,
              resent: bool = False) -> bool:
    """Give committed cases to the executor (`urgent`: ahead of the queued ones; `resent`: ahead of those sent
    since); if it cannot take them (broker down), mark them unsent so the reaper sends them as soon as the broker
    answers again. Returns whether they were handed over (nothing to do without an executor or cases)."""
    if executor is None or not case_ids:
        return False
    try:
        if resent:
            executor.submit(case_ids, urgent=urgent, resent=True)
        else:
            executor.submit(case_ids, urgent=urgent)
        return True
    except Exception as error:  # kombu/redis raise many types for an unreachable broker
        log.warning("%d case(s) not handed to the executor (%s: %s); the reaper sends them later", len(case_ids),
                    type(error).__name__, error)
        with session_scope(settings.database_url) as session:
            mark_unsent(session, case_ids)
        return False


def submit_study(settings: Settings, definition: StudyDefinition, executor: Executor | None,
                 owner: str | None = None, local_run: str | None = None) -> str:
    """Expand, store and enqueue a study (in a transaction of its own, handed over after its commit); returns its
    id. Raises StudyError for invalid studies.

    `local_run`: the local `ttbi run` that runs it (its lease starts in the same transaction, so the server never
    sees its cases unowned); None: the server runs it."""
    specs = expand(definition, settings.max_cases_per_study, settings.max_steps_per_case)
    with session_scope(settings.database_url) as session:
        study = create_study(session, definition, specs, owner, request_id.get())
        if local_run is not None:
            study.local_run, study.local_run_heartbeat_at = local_run, utcnow()
        study_id = study.id
        queued = queued_cases(session, study_id)
    hand_over(settings, executor, queued)  # stored either way: the id is valid, the cases run later if not now
    return study_id


class StudyNotFound(LookupError):
    """No such study for the caller (deleted meanwhile, or another owner's): nothing was changed."""


class StudyBusy(Exception):
    """The study's cases are run by another process (a live local run, or the server): nothing was changed."""


def _locked(session: Session, study_id: str, owner: str | None) -> Study:
    study = locked_study(session, study_id, owner)
    if study is None:
        raise StudyNotFound(f"no study with id {study_id}")
    return study


def cancel_study(session: Session, settings: Settings, study_id: str, owner: str | None = None) -> None:
    """Queued cases are cancelled at once; running ones stop at their next progress check, and those whose process
    is gone (no heartbeat for the stale-after time, or its process no longer exists on this host) at once.

    In the caller's transaction, on the study locked first; `owner`: only a study of this owner (None: any). Raises
    StudyNotFound, changing nothing, when there is no such study."""
    _locked(session, study_id, owner)
    request_cancel(session, study_id)
    cancel_running(session, _lost_running(session, study_id, settings.stale_after_seconds))
    refresh_study_state(session, study_id)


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
    rows = running_claims(session, study_id)
    stale = set(stale_running(session, stale_after, study_id=study_id)) if rows else set()
    return [case_id for case_id, claimed_by in rows if case_id in stale or claimant_gone(claimed_by)]


def _take_over(session: Session, study: Study, local_run: str | None, stale_after: float) -> bool:
    """Make `local_run` (None: the server) the owner of the study (locked by the caller), in the caller's
    transaction; returns whether the study changed hands. Raises StudyBusy, changing nothing, while another owner
    runs it: a local run whose process lives, or the server while it has queued or running cases of the study."""
    short = study.id[:8]
    if study.local_run == local_run:
        if local_run is not None:
            study.local_run_heartbeat_at = utcnow()
        return False
    if study.local_run is not None and local_run_alive(study, stale_after):
        raise StudyBusy(f"study {short} is being run by {describe_local_run(study.local_run)}: wait for it to "
                        f"finish, or stop it (Ctrl-C there, or 'ttbi cancel {short}') and try again")
    if study.local_run is None and local_run is not None:
        active = active_count(session, study.id)
        if active:
            raise StudyBusy(f"study {short} is run by the server ({active} case(s) queued or running): follow it "
                            f"with 'ttbi status {short} --server URL'; to run it here instead, cancel it ('ttbi cancel "
                            f"{short}') and then 'ttbi retry {short}'")
    study.local_run = local_run
    study.local_run_heartbeat_at = utcnow() if local_run is not None else None
    return True


def requeue_study(session: Session, settings: Settings, study_id: str, states: tuple[str, ...],
                  local_run: str | None = None, owner: str | None = None) -> list[str]:
    """Take the study over for `local_run` (None: the server) and queue its cases in `states` again from scratch,
    in the caller's transaction (the study locked first; `owner`: only a study of this owner). Returns the cases to
    hand to the executor once the caller has committed (hand_over).

    A study that changed hands also brings the previous owner's unfinished cases: queued ones, and running ones
    whose process is gone. Raises StudyBusy while another owner runs the study, StudyNotFound when there is no such
    study; either changes nothing."""
    study = _locked(session, study_id, owner)
    changed = _take_over(session, study, local_run, settings.stale_after_seconds)
    if changed:
        requeue(session, _lost_running(session, study_id, settings.stale_after_seconds))
    rows = case_states(session, study_id)
    again = [case_id for case_id, state in rows if state in states]
    # The previous owner's queued cases are in no queue of the new one; the current owner's are.
    ids = [case_id for case_id, state in rows if state in states or (changed and state == "queued")]
    if again:
        restart_cases(session, study_id, again, request_id.get())  # this request's id, from now on
    mark_sent(session, ids)
    refresh_study_state(session, study_id)
    return ids


def requeue_and_hand_over(settings: Settings, executor: Executor | None, operation, *args, **kwargs) -> list[str]:
    """Run a requeueing operation (retry_study, resume_study) in a transaction of its own and hand its cases to the
    executor once it is committed; returns them. For callers that hold no session (the CLI's local runs)."""
    with session_scope(settings.database_url) as session:
        ids = operation(session, settings, *args, **kwargs)
    hand_over(settings, executor, ids)
    return ids


def retry_study(session: Session, settings: Settings, study_id: str, local_run: str | None = None,
                owner: str | None = None) -> list[str]:
    """Queue the failed and cancelled cases of a study again (for `local_run`, or the server if None), in the
    caller's transaction; returns the cases to hand over after its commit. Raises StudyBusy while another owner runs
    the study."""
    return requeue_study(session, settings, study_id, CASE_RETRIED, local_run, owner)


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
            if not renew_local_run(session, self.study_id, self.local_run):
                raise StudyBusy(f"study {self.study_id[:8]} was taken over by another process; this run stops")
            lost = _lost_running(session, self.study_id, self.settings.stale_after_seconds)
            requeue(session, lost, keep_claim=True)  # a pool process that runs on may take its case back
            if executor.backlog() == 0:
                lost += [i for i in queued_cases(session, self.study_id) if i not in lost]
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
            # Never another owner's cases (this run may have been refused the study).
            if renew_local_run(session, self.study_id, self.local_run, release=True):
                requeue(session, _lost_running(session, self.study_id, self.settings.stale_after_seconds))
                refresh_study_state(session, self.study_id)


REAPER_LEASE = "reaper"
LOCK_NOT_AVAILABLE = "55P03"  # PostgreSQL's SQLSTATE of a lock_timeout


def reap(settings: Settings, executor: Executor | None, judge_stale: bool = True, lease: StoreLease | None = None,
         scan_for_lost: bool = True, force_scan: bool = False) -> list[str]:
    """Hand cases to the executor again when their message is gone; returns their ids.

    - running cases whose heartbeat is stale (their worker died or is cut off; unless `judge_stale` is False), or
      whose process is known to be gone (it ran on this host): back to queued, sent ahead of every queued case;
    - queued cases never handed over (the broker was down when they were submitted), once the broker answers;
    - queued cases handed over more than TTBI_LOST_MESSAGE_AFTER_SECONDS ago whose message the executor no longer
      holds (Redis restarted without its data, the API that owned the local pool stopped), whatever else is
      queued: sent again in their order (oldest study first, by position), ahead of cases sent since. Only when
      `scan_for_lost` and the executor holds fewer messages than there are queued and running cases (the listing
      of the broker is then worth it), or `force_scan`. An executor that cannot list its messages is trusted only
      when it holds none.
      A message that still exists somewhere only leads to a duplicate delivery, which run_case skips.

    With a `lease`, it is renewed first in the same transaction: nothing is re-queued unless this process still
    holds it (returns [] then).

    Only the server's studies: a study owned by a local `ttbi run` (Study.local_run) is never touched, whether that
    run lives or not (a stopped run's study waits for `ttbi run FILE` or a retry).
    """
    mine = server_cases()
    factory = _reaper_sessions(settings)
    held: set[str] | None = None
    backlog: int | None = None
    # Broker I/O before the transaction, which must never sit idle (see _reaper_sessions); none for a process that
    # did not hold the lease at its last tick (its first tick as the holder re-queues running cases, the next one
    # sends the queued ones).
    if executor is not None and (lease is None or lease.held):
        held_count = executor.held_count()
        if held_count is not None and scan_for_lost:
            with session_scope(settings.database_url, factory) as session:
                sent = sent_counts(session, mine)
            # A running case holds its delivered message: fewer messages than queued and running cases means some
            # queued case has none. Duplicates could hide that, so `force_scan` lists the broker anyway.
            if sent.get("queued", 0) and (force_scan or held_count < sent.get("queued", 0) + sent.get("running", 0)):
                held = executor.held_case_ids()
        backlog = held_count if held is None else None
    with session_scope(settings.database_url, factory) as session:
        if lease is not None and not lease.renew(session):
            return []
        gone = _reaped_running(session, settings.stale_after_seconds, judge_stale, mine)
        stale = [case_id for case_id, _, _ in gone]
        for study_id in {study_id for _, _, study_id in gone}:
            refresh_study_state(session, study_id)
        unsent: list[str] = []
        lost: list[str] = []
        if executor is not None and (held is not None or backlog is not None):  # the broker answers
            unsent = [i for i in unsent_queued(session, mine) if i not in stale]
        if held is not None:
            lost = lost_queued(session, settings.lost_message_after_seconds, mine, exclude=held | set(unsent))
        elif backlog == 0:
            lost = lost_queued(session, settings.lost_message_after_seconds, mine, exclude=set(unsent))
    for _, why, _ in gone:
        count(REAPED, reason=why)
    if unsent:
        count(LOST_MESSAGES, len(unsent), reason="unsent")
        log.info("%d queued case(s) never handed over (the broker was down): sent now", len(unsent))
    if lost:
        count(LOST_MESSAGES, len(lost), reason="lost")
        log.warning("%d queued case(s) whose message the broker no longer holds: sent again in their order, ahead "
                    "of cases sent since", len(lost))
    hand_over(settings, executor, stale, urgent=True)  # their worker died mid-case: next, not last
    hand_over(settings, executor, lost, resent=True)
    hand_over(settings, executor, unsent)
    return stale + lost + unsent


def _reaped_running(session: Session, stale_after: float, judge_stale: bool, *where) -> list[tuple[str, str, str]]:
    """Re-queue running cases, and return them with the reason and their study: a heartbeat older than `stale_after` s (if
    `judge_stale`), or a process known to be gone (it ran on this host: exact, whatever the heartbeat says). Each
    only under the claim and heartbeat judged: a case claimed again meanwhile (its message redelivered) or that
    just beat is left running. One log line per case."""
    now = utcnow()
    cutoff = now - timedelta(seconds=stale_after)
    out: list[tuple[str, str, str]] = []
    for case_id, study_id, claimed_by, heartbeat_at, worker, request, deliveries in running_rows(session, *where):
        silent = heartbeat_at is None or _aware(heartbeat_at) < cutoff
        if judge_stale and silent:
            reason = "stale_heartbeat"
        elif claimant_gone(claimed_by):
            reason = "process_gone"
        else:
            continue
        if not requeue_unchanged(session, case_id, claimed_by, heartbeat_at):
            continue
        age = (now - _aware(heartbeat_at)).total_seconds() if heartbeat_at is not None else float("nan")
        log.warning("case %s of study %s re-queued (%s): claimed by %s%s, heartbeat %.1f s old, delivery %d",
                    case_id, study_id[:8], reason, claimed_by, f" on worker {worker}" if worker else "", age,
                    deliveries, extra={"case_id": case_id, "request_id": request})
        out.append((case_id, reason, study_id))
    return out


def _reaper_sessions(settings: Settings):
    """The reaper's sessions: a transaction of a frozen or cut-off reaper is ended by PostgreSQL after half a lease
    (its locks on the lease row and on cases go with it), and a lock it waits for fails after an interval."""
    return guarded_session_factory(settings.database_url, settings.reaper_lease_seconds / 2,
                                   max(settings.reaper_interval_seconds, 1.0))


class Reaper:
    """The reaper of a deployment: one at a time, however many API processes run, on PostgreSQL and SQLite alike.

    The process holding the lease `reaper` (a row of the `leases` table: holder and expiry) reaps. It renews the
    lease at every tick (TTBI_REAPER_INTERVAL_SECONDS) in the transaction of that tick's reaping; the others try to
    take it at each tick and do so once it has expired (TTBI_REAPER_LEASE_SECONDS without renewal). A holder that
    stops, freezes or is cut off from the store is therefore replaced within one lease period and one interval
    (at most two lease periods), and its own late work cannot commit (its renewal fails first).

    Stale heartbeats are judged only once this process has reached the store for a whole stale-after period, held
    the lease or not: after an outage of the store (or a start) the running cases' heartbeats are old because nobody
    could write them, not because their workers are gone, and they get that long to beat again.
    """

    def __init__(self, settings: Settings, executor: Executor | None):
        self.settings = settings
        self.executor = executor
        self.lease = StoreLease(REAPER_LEASE, settings.reaper_lease_seconds)
        self.reachable_since: float | None = None  # time.monotonic() of the first tick since the store answered
        self._last_scan = self._last_forced_scan = -float("inf")
        self._store_down = False

    @property
    def elected(self) -> bool:
        return self.lease.held

    def tick(self) -> list[str]:
        judge = self.reachable_since is not None and (
            time.monotonic() - self.reachable_since >= self.settings.stale_after_seconds)
        # The broker listed for lost messages at most every quarter of the lost-message time when it holds too few,
        # and every two lost-message times whatever it holds (duplicate messages can hide a lost one).
        now = time.monotonic()
        scan = now - self._last_scan >= self.settings.lost_message_after_seconds / 4
        force = now - self._last_forced_scan >= 2 * self.settings.lost_message_after_seconds
        try:
            reaped = reap(self.settings, self.executor, judge_stale=judge, lease=self.lease, scan_for_lost=scan,
                          force_scan=force)
        except Exception as error:
            self.lease.held = False  # unknown: renewed (or not) at the next tick that reaches the store
            if isinstance(error, DBAPIError) and getattr(error.orig, "sqlstate", None) == LOCK_NOT_AVAILABLE:
                # The store answered: a frozen or cut-off holder's transaction still locks the lease row, until
                # PostgreSQL ends it (half a lease). Heartbeats were writable all along: no new wait for them.
                log.info("reaper: the lease row is locked by a holder that does not answer; trying again")
                return []
            self.reachable_since = None
            if not isinstance(error, DBAPIError):
                raise
            if not self._store_down:  # once per outage, not every tick
                log.warning("reaper: the store does not answer (%s); trying again every %g s", type(error).__name__,
                            self.settings.reaper_interval_seconds)
            self._store_down = True
            return []
        if self._store_down:
            log.info("reaper: the store answers again")
            self._store_down = False
        if self.reachable_since is None:
            self.reachable_since = time.monotonic()
        if self.lease.held:
            self._last_scan = now if scan else self._last_scan
            self._last_forced_scan = now if force else self._last_forced_scan
        return reaped

    def close(self) -> None:
        """Release the lease at once (a clean stop): the next process takes over at its next tick."""
        if not self.lease.held:
            return
        try:
            with session_scope(self.settings.database_url, _reaper_sessions(self.settings)) as session:
                self.lease.release(session)
        except Exception as error:  # the store is gone: the lease expires by itself
            log.warning("reaper lease not released (%s); it expires in %g s", type(error).__name__,
                        self.settings.reaper_lease_seconds)


def delete_study(session: Session, study_id: str, owner: str | None = None) -> dict[str, int]:
    """Delete a study, its cases, peaks and time histories, in the caller's transaction (the study locked first;
    `owner`: only a study of this owner). Raises StudyNotFound, changing nothing, when there is no such study.

    Results that other studies reuse are kept: they move to one of the reusing cases, which then owns them.
    Running cases of the deleted study find no row when they finish and store nothing.
    """
    _locked(session, study_id, owner)
    return delete_study_rows(session, study_id)


def resume_study(session: Session, settings: Settings, study_id: str, local_run: str,
                 cancelled: bool = False) -> list[str]:
    """Carry on a study in this local run: its unfinished cases (those of a stopped run), and its cancelled ones if
    `cancelled`, in the caller's transaction; returns the cases to hand to the executor after its commit. Raises
    StudyBusy while another owner runs it."""
    return requeue_study(session, settings, study_id, ("cancelled",) if cancelled else (), local_run)
