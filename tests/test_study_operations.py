"""Cancel, retry and delete: the ownership check and the change in one transaction (the caller's), another owner's
study never changed, cases handed to the executor only once the change is committed."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text, update
from sqlalchemy.exc import OperationalError

import migrations
from service.api.app import create_app
from service.auth import create_token
from service.config import Settings
from service.db.models import Case, Study
from service.db.session import session_factory, session_scope
from service.studies import StudyNotFound, cancel_study, delete_study, retry_study, submit_study
from service.study import StudyDefinition

from .conftest import SMALL_STUDY
from .test_service_api import NoExecutor


def _snapshot(url: str, study_id: str) -> tuple:
    """Everything cancel, retry and delete may change of a study."""
    with session_scope(url) as session:
        study = session.get(Study, study_id)
        head = None if study is None else (study.state, study.cancel_requested, study.finished_at, study.local_run)
        cases = session.execute(select(Case.id, Case.state, Case.deliveries, Case.error, Case.queued_at)
                                .where(Case.study_id == study_id).order_by(Case.position)).all()
        return head, [tuple(c) for c in cases]


def _with_a_failed_case(url: str, study_id: str) -> None:
    with session_scope(url) as session:
        first = session.execute(select(Case.id).where(Case.study_id == study_id).order_by(Case.position)).scalar()
        session.execute(update(Case).where(Case.id == first).values(state="failed", error="boom"))


@pytest.fixture
def owned(sqlite_url):
    """A store with tokens for alice and bob, and a study of alice's with a failed case."""
    migrations.upgrade(sqlite_url)
    with session_scope(sqlite_url) as session:
        tokens = {name: create_token(session, name) for name in ("alice", "bob")}
    settings = Settings(database_url=sqlite_url, executor="local", auth_required=True)
    study_id = submit_study(settings, StudyDefinition.model_validate(SMALL_STUDY), None, owner="alice")
    _with_a_failed_case(sqlite_url, study_id)
    return settings, tokens, study_id


def test_another_owners_study_is_neither_cancelled_retried_nor_deleted(owned) -> None:
    settings, tokens, study_id = owned
    before = _snapshot(settings.database_url, study_id)
    executor = NoExecutor()
    with TestClient(create_app(settings, executor)) as client:
        bob = {"Authorization": f"Bearer {tokens['bob']}"}
        for method, path in (("POST", f"/api/v1/studies/{study_id}/cancel"),
                             ("POST", f"/api/v1/studies/{study_id}/retry"),
                             ("DELETE", f"/api/v1/studies/{study_id}?confirm=true")):
            answer = client.request(method, path, headers=bob)
            assert answer.status_code == 404, (method, path, answer.text)
    assert _snapshot(settings.database_url, study_id) == before and executor.submitted == []
    # The operations themselves, given the owner: refused, nothing changed.
    for operation in (lambda s: cancel_study(s, settings, study_id, owner="bob"),
                      lambda s: retry_study(s, settings, study_id, owner="bob"),
                      lambda s: delete_study(s, study_id, owner="bob")):
        with pytest.raises(StudyNotFound), session_scope(settings.database_url) as session:
            operation(session)
    assert _snapshot(settings.database_url, study_id) == before
    # The owner's own requests do change it.
    with TestClient(create_app(settings, executor)) as client:
        alice = {"Authorization": f"Bearer {tokens['alice']}"}
        assert client.post(f"/api/v1/studies/{study_id}/retry", headers=alice).json()["requeued"] == 1
        assert len(executor.submitted) == 1
        assert client.delete(f"/api/v1/studies/{study_id}?confirm=true", headers=alice).status_code == 200
    assert _snapshot(settings.database_url, study_id) == (None, [])


def test_the_operations_change_nothing_until_the_callers_commit(sqlite_url) -> None:
    """Each operation works in the session it is given (the one of the caller's ownership check) and leaves the
    commit to the caller: rolled back, nothing has changed; retry hands nothing over itself."""
    migrations.upgrade(sqlite_url)
    settings = Settings(database_url=sqlite_url, executor="local")
    study_id = submit_study(settings, StudyDefinition.model_validate(SMALL_STUDY), None)
    _with_a_failed_case(sqlite_url, study_id)
    before = _snapshot(sqlite_url, study_id)
    for operation in (lambda s: cancel_study(s, settings, study_id),
                      lambda s: retry_study(s, settings, study_id),
                      lambda s: delete_study(s, study_id)):
        session = session_factory(sqlite_url)()
        try:
            assert session.get(Study, study_id) is not None  # the caller's check
            operation(session)
            session.rollback()
        finally:
            session.close()
        assert _snapshot(sqlite_url, study_id) == before
    with session_scope(sqlite_url) as session:
        assert retry_study(session, settings, study_id) == [before[1][0][0]]  # the failed case, to hand over
    assert _snapshot(sqlite_url, study_id)[1][0][1] == "queued"


@pytest.mark.parametrize("kind", ["sqlite", "postgres"])
def test_a_concurrent_delete_cannot_slip_between_the_check_and_the_change(kind, request) -> None:
    """The operation locks the study it was given before it changes anything, so a concurrent delete waits for the
    caller's commit; a delete committed between the check and the operation makes it change nothing (StudyNotFound,
    answered 404), never half a change."""
    url = request.getfixturevalue(f"{kind}_url")
    migrations.upgrade(url)
    settings = Settings(database_url=url, executor="local")
    study_id = submit_study(settings, StudyDefinition.model_validate(SMALL_STUDY), None)
    factory = session_factory(url)
    caller, other = factory(), factory()
    try:
        assert caller.get(Study, study_id) is not None  # the check
        cancel_study(caller, settings, study_id)  # the change, in the same transaction: the study is locked
        other.execute(text("PRAGMA busy_timeout = 300" if kind == "sqlite" else "SET LOCAL lock_timeout = '300ms'"))
        with pytest.raises(OperationalError, match="lock timeout|database is locked"):
            delete_study(other, study_id)  # waits for the caller's transaction, which has not ended
        other.rollback()
        if kind == "sqlite":
            other.execute(text("PRAGMA busy_timeout = 30000"))
        caller.commit()
        with session_scope(url) as session:
            assert session.get(Study, study_id).state == "cancelled"
        # A delete that commits after the check: the operation finds no study and changes nothing.
        assert caller.get(Study, study_id) is not None  # the check
        delete_study(other, study_id)
        other.commit()
        with pytest.raises(StudyNotFound):
            retry_study(caller, settings, study_id)
        caller.rollback()
    finally:
        caller.close()
        other.close()
    assert _snapshot(url, study_id) == (None, [])
