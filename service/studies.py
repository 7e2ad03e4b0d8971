"""Study operations used by the API and the CLI: submit, cancel, retry, reap."""

from __future__ import annotations

from sqlalchemy import select, update

from .config import Settings
from .db.models import Case, Study
from .db.queries import create_study, refresh_study_state, requeue, stale_running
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
                            .values(state="queued", deliveries=0, error=None, progress=0.0, finished_at=None))
            session.execute(update(Study).where(Study.id == study_id)
                            .values(cancel_requested=False, finished_at=None))
            refresh_study_state(session, study_id)
    if executor is not None and ids:
        executor.submit(ids)
    return len(ids)


def reap(settings: Settings, executor: Executor | None) -> list[str]:
    """Re-queue running cases whose heartbeat is stale (their worker died) and resubmit them."""
    with session_scope(settings.database_url) as session:
        ids = stale_running(session, settings.stale_after_seconds)
        requeue(session, ids)
        for study_id in {session.get(Case, i).study_id for i in ids}:
            refresh_study_state(session, study_id)
    if executor is not None and ids:
        executor.submit(ids)
    return ids
