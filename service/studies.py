"""Study operations used by the API and the CLI: submit, cancel, retry, reap."""

from __future__ import annotations

from sqlalchemy import select, update

from .config import Settings
from .db.models import Case, Study, utcnow
from .db.queries import create_study, lost_queued, refresh_study_state, requeue, stale_running
from .db.session import session_scope
from .executor import Executor
from .study import StudyDefinition, expand


def submit_study(settings: Settings, definition: StudyDefinition, executor: Executor | None,
                 owner: str | None = None) -> str:
    """Expand, store and enqueue a study; returns its id. Raises StudyError for invalid studies."""
    specs = expand(definition, settings.max_cases_per_study, settings.max_steps_per_case)
    with session_scope(settings.database_url) as session:
        study = create_study(session, definition, specs, owner)
        study_id = study.id
        queued = list(session.execute(
            select(Case.id).where(Case.study_id == study_id, Case.state == "queued").order_by(Case.position)
        ).scalars())
    if executor is not None:
        executor.submit(queued)
    return study_id


def queued_cases(settings: Settings, study_id: str) -> list[str]:
    with session_scope(settings.database_url) as session:
        return list(session.execute(
            select(Case.id).where(Case.study_id == study_id, Case.state == "queued").order_by(Case.position)
        ).scalars())


def cancel_study(settings: Settings, study_id: str) -> None:
    """Queued cases are cancelled at once; running ones stop at their next progress check."""
    with session_scope(settings.database_url) as session:
        session.execute(update(Study).where(Study.id == study_id).values(cancel_requested=True))
        session.execute(update(Case).where(Case.study_id == study_id, Case.state == "queued")
                        .values(state="cancelled"))
        refresh_study_state(session, study_id)


def retry_study(settings: Settings, study_id: str, executor: Executor | None) -> int:
    """Re-queue the failed cases of a study; returns how many."""
    with session_scope(settings.database_url) as session:
        ids = list(session.execute(
            select(Case.id).where(Case.study_id == study_id, Case.state == "failed")).scalars())
        if ids:
            session.execute(update(Case).where(Case.id.in_(ids))
                            .values(state="queued", deliveries=0, error=None, progress=0.0, finished_at=None,
                                    queued_at=utcnow()))
            session.execute(update(Study).where(Study.id == study_id)
                            .values(cancel_requested=False, finished_at=None))
            refresh_study_state(session, study_id)
    if executor is not None and ids:
        executor.submit(ids)
    return len(ids)


def reap(settings: Settings, executor: Executor | None) -> list[str]:
    """Hand cases to the executor again when their message is gone; returns their ids.

    - running cases whose heartbeat is stale (their worker died): back to queued;
    - queued cases handed over long ago while the executor holds no message at all (Redis restarted and lost its
      queue, or the API that owned the local pool stopped). A message that still exists somewhere only leads to a
      duplicate delivery, which run_case skips.
    """
    with session_scope(settings.database_url) as session:
        ids = stale_running(session, settings.stale_after_seconds)
        requeue(session, ids)
        for study_id in {session.get(Case, i).study_id for i in ids}:
            refresh_study_state(session, study_id)
        if executor is not None and executor.backlog() == 0:
            ids += [i for i in lost_queued(session, settings.lost_message_after_seconds) if i not in ids]
    if executor is not None and ids:
        executor.submit(ids)
    return ids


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


def resume_study(settings: Settings, study_id: str, executor: Executor) -> int:
    """Hand the unfinished cases of a study to the executor again (their previous runner is gone); returns how many.

    Only for the embedded store, where the previous runner was this machine's own process pool.
    """
    with session_scope(settings.database_url) as session:
        ids = list(session.execute(
            select(Case.id).where(Case.study_id == study_id, Case.state.in_(("queued", "running")))
            .order_by(Case.position)
        ).scalars())
        if ids:
            session.execute(update(Case).where(Case.id.in_(ids))
                            .values(state="queued", progress=0.0, queued_at=utcnow(), heartbeat_at=None))
            refresh_study_state(session, study_id)
    executor.submit(ids)
    return len(ids)
