"""API behaviour in-process (TestClient, SQLite store): validation, limits, cancel, retry, migrations."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update

import migrations
from service.api.app import create_app
from service.config import Settings
from service.db.models import Case
from service.db.session import session_scope

from .conftest import SMALL_STUDY


class NoExecutor:
    """Stores cases without running them, so tests control each case's fate."""

    def __init__(self) -> None:
        self.submitted: list[str] = []
        self.urgent: list[str] = []  # submitted ahead of the queue (cases whose worker died)

    def submit(self, case_ids: list[str], urgent: bool = False, resent: bool = False) -> None:
        self.submitted += case_ids
        self.urgent += case_ids if urgent else []

    def backlog(self) -> int | None:
        return None  # unknown: the reaper never re-sends queued cases

    def held_count(self) -> int | None:
        return None

    def held_case_ids(self) -> set[str] | None:
        return None

    def close(self) -> None:
        pass


@pytest.fixture
def client(sqlite_url):
    migrations.upgrade(sqlite_url)
    settings = Settings(database_url=sqlite_url, executor="local", max_cases_per_study=50, max_steps_per_case=5000)
    executor = NoExecutor()
    with TestClient(create_app(settings, executor)) as c:
        c.executor = executor
        c.url = sqlite_url
        yield c


def test_invalid_parameter_is_422_naming_field_and_range(client) -> None:
    study = {**SMALL_STUDY, "axes": {"train.speed": [-5]}}
    r = client.post("/api/v1/studies", json=study)
    assert r.status_code == 422
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["errors"][0]["field"] == "train.speed"
    assert "greater than 0" in body["detail"]


def test_too_many_cases_is_422_naming_the_limit(client) -> None:
    study = {**SMALL_STUDY, "axes": {"train.speed": list(range(1, 60))}}
    r = client.post("/api/v1/studies", json=study)
    assert r.status_code == 422 and "limit is 50" in r.json()["detail"]


def test_too_many_steps_and_unknown_fields_are_422(client) -> None:
    r = client.post("/api/v1/studies", json={**SMALL_STUDY, "base": {"train": {"speed": 10.0}}, "axes": {}})
    assert r.status_code == 422 and "steps per case" in r.json()["detail"]
    r = client.post("/api/v1/studies", json={**SMALL_STUDY, "colour": "red"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "colour"
    r = client.post("/api/v1/studies", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 400


def test_body_over_limit_is_413(client) -> None:
    r = client.post("/api/v1/studies", content=b"x" * 2_000_000, headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_unknown_ids_are_404_problems(client) -> None:
    for path in ("/api/v1/studies/nope", "/api/v1/cases/nope", "/api/v1/studies/nope/amplification?metric=x"):
        r = client.get(path)
        assert r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")


def test_cancel_marks_queued_cases_cancelled_at_once(client) -> None:
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    assert client.post(f"/api/v1/studies/{study_id}/cancel").status_code == 202
    status = client.get(f"/api/v1/studies/{study_id}").json()
    assert status["counts"]["cancelled"] == 12 and status["state"] == "cancelled"


def test_retry_requeues_failed_cases(client) -> None:
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    with session_scope(client.url) as session:
        ids = list(session.execute(select(Case.id).where(Case.study_id == study_id).limit(2)).scalars())
        session.execute(update(Case).where(Case.id.in_(ids)).values(state="failed", error="boom"))
    client.executor.submitted.clear()
    r = client.post(f"/api/v1/studies/{study_id}/retry")
    assert r.json()["requeued"] == 2
    assert sorted(client.executor.submitted) == sorted(ids)
    cases = client.get(f"/api/v1/studies/{study_id}/cases", params={"state": "queued"}).json()["items"]
    assert len(cases) == 12


def test_case_filters_by_axis_values(client) -> None:
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    items = client.get(f"/api/v1/studies/{study_id}/cases",
                       params={"speed_min": 60, "speed_max": 80, "defect": "A2_both,intact"}).json()["items"]
    assert {(c["speed"], c["defect"]) for c in items} == {(60, "A2_both"), (80, "A2_both"), (60, "intact"),
                                                          (80, "intact")}
    items = client.get(f"/api/v1/studies/{study_id}/cases", params={"param.train.speed": "40"}).json()["items"]
    assert {c["speed"] for c in items} == {40}
    # Any axis by numeric range of its values, combined with an IN list on another axis.
    items = client.get(f"/api/v1/studies/{study_id}/cases",
                       params={"min.train.speed": 50, "max.train.speed": 90,
                               "param.unsupported_sleepers": "B1_left"}).json()["items"]
    assert {(c["speed"], c["defect"]) for c in items} == {(60, "B1_left"), (80, "B1_left")}
    r = client.get(f"/api/v1/studies/{study_id}/cases", params={"min.train.speed": "fast"})
    assert r.status_code == 422 and "min.train.speed" in r.json()["detail"]
    page = client.get(f"/api/v1/studies/{study_id}/cases", params={"limit": 5}).json()
    rest = client.get(f"/api/v1/studies/{study_id}/cases", params={"cursor": page["next_cursor"]}).json()
    assert len(page["items"]) + len(rest["items"]) == 12


def test_running_case_stops_at_next_check_after_cancel(sqlite_url) -> None:
    from service.runner import run_case
    from service.studies import cancel_study, submit_study
    from service.study import StudyDefinition

    migrations.upgrade(sqlite_url)
    settings = Settings(database_url=sqlite_url)
    # About 60 000 steps: long enough to be caught running whatever the solver's speed.
    definition = StudyDefinition.model_validate({"name": "one", "base": {"train": {"speed": 20},
                                                                         "solver": {"time_step": 2e-4}}})
    study_id = submit_study(settings, definition, None)
    with session_scope(sqlite_url) as session:
        case_id = session.execute(select(Case.id).where(Case.study_id == study_id)).scalar_one()
    import threading

    outcome = {}
    thread = threading.Thread(target=lambda: outcome.update(state=run_case(sqlite_url, case_id,
                                                                            heartbeat_seconds=0.05)))
    thread.start()
    deadline = time.time() + 60
    while time.time() < deadline:  # cancel as soon as the case runs (it compiles the kernel first, maybe)
        with session_scope(sqlite_url) as session:
            if session.get(Case, case_id).state == "running":
                break
        time.sleep(0.02)
    with session_scope(sqlite_url) as session:
        cancel_study(session, settings, study_id)
    thread.join(timeout=60)
    assert outcome["state"] == "cancelled"


def test_migrations_match_models_and_round_trip(postgres_url, sqlite_url) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from service.db.models import Base
    from service.db.session import make_engine

    for url in (sqlite_url, postgres_url):
        migrations.upgrade(url)
        migrations.downgrade(url, "base")
        migrations.upgrade(url)
        engine = make_engine(url)
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        engine.dispose()
        assert diff == [], f"{url.split(':')[0]}: models and migrations differ: {diff}"


def test_results_across_studies_filter_and_paginate(client) -> None:
    from service.db.models import Peak

    ids = [client.post("/api/v1/studies", json={**SMALL_STUDY, "name": f"r{i}", "force": True}).json()["id"]
           for i in range(2)]
    with session_scope(client.url) as session:
        cases = session.execute(select(Case.id, Case.speed)).all()
        session.execute(update(Case).values(state="succeeded", result_case_id=Case.id))
        metrics = ((1.0, "rail_acceleration_vertical_left_A"), (2.0, "bridge_displacement_vertical_span1"))
        session.add_all(Peak(case_id=cid, metric=m, value=speed * k) for cid, speed in cases for k, m in metrics)
    metric = "rail_acceleration_vertical_left_A"
    seen, cursor = [], None
    while True:
        params = {"metric": metric, "limit": 5, "speed_min": 60, **({"cursor": cursor} if cursor else {})}
        page = client.get("/api/v1/results", params=params).json()
        seen += page["items"]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    # 2 studies x 3 speeds >= 60 x (2 defects + baseline), each once, all of the asked metric and range.
    assert len(seen) == 18 == len({r["case_id"] for r in seen})
    assert all(r["metric"] == metric and r["speed"] >= 60 and r["value"] == r["speed"] for r in seen)
    one = client.get("/api/v1/results", params={"study_id": ids[0], "param.unsupported_sleepers": "B1_left"}).json()
    assert {r["study_id"] for r in one["items"]} == {ids[0]} and len(one["items"]) == 8  # 4 speeds x 2 metrics
    assert client.get("/api/v1/results", params={"cursor": "garbage"}).status_code == 400


def test_numeric_range_on_a_label_axis_is_422_on_postgres(postgres_url) -> None:
    migrations.upgrade(postgres_url)
    settings = Settings(database_url=postgres_url, executor="local")
    with TestClient(create_app(settings, NoExecutor())) as c:
        study_id = c.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
        ok = c.get(f"/api/v1/studies/{study_id}/cases", params={"min.train.speed": 70}).json()["items"]
        assert {x["speed"] for x in ok} == {80, 100}
        r = c.get(f"/api/v1/studies/{study_id}/cases", params={"min.unsupported_sleepers": 1})
        assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
        assert c.get(f"/api/v1/studies/{study_id}").status_code == 200  # the session recovered


def _fake_results(url: str, study_id: str) -> None:
    """Mark a study's cases succeeded by this solver with one peak and one series each (no solver run)."""
    from service.db.models import Peak, Series
    from service.db.queries import encode_series
    from solver.fingerprint import solver_fingerprint

    with session_scope(url) as session:
        cases = session.execute(select(Case.id, Case.speed).where(Case.study_id == study_id)).all()
        session.execute(update(Case).where(Case.study_id == study_id)
                        .values(state="succeeded", result_case_id=Case.id, progress=1.0,
                                solver_fingerprint=solver_fingerprint()))
        for cid, speed in cases:
            session.add(Peak(case_id=cid, metric="rail_acceleration_vertical_left_A", value=speed))
            session.add(Series(case_id=cid, channel="time", points=3, data=encode_series([0.0, 1.0, 2.0])))


def test_delete_needs_confirmation_and_keeps_results_reused_elsewhere(client) -> None:
    from service.db.models import Peak, Study

    first = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    _fake_results(client.url, first)
    other_axes = {**SMALL_STUDY["axes"], "train.speed": [30, 50]}
    other = client.post("/api/v1/studies", json={**SMALL_STUDY, "name": "other", "axes": other_axes}).json()["id"]
    _fake_results(client.url, other)
    reusing = client.post("/api/v1/studies", json={**SMALL_STUDY, "name": "again"}).json()["id"]
    assert client.get(f"/api/v1/studies/{reusing}").json()["counts"]["reused"] == 12
    with session_scope(client.url) as session:
        other_peaks = session.execute(select(Peak.case_id, Peak.value).join(Case, Case.id == Peak.case_id)
                                      .where(Case.study_id == other)).all()
    r = client.delete(f"/api/v1/studies/{first}")
    assert r.status_code == 400 and "confirm=true" in r.json()["detail"]
    assert client.get(f"/api/v1/studies/{first}").status_code == 200  # nothing happened
    r = client.delete(f"/api/v1/studies/{first}", params={"confirm": "true"})
    assert r.status_code == 200 and r.json()["cases"] == 12 and r.json()["results_kept_for_other_studies"] == 12
    assert client.get(f"/api/v1/studies/{first}").status_code == 404
    # The reusing study still has every result; the unrelated study is untouched.
    table = client.get(f"/api/v1/studies/{reusing}/amplification",
                       params={"metric": "rail_acceleration_vertical_left_A"}).json()["items"]
    assert len(table) == 8 and all(row["amplification"] == 1.0 for row in table)
    cases = client.get(f"/api/v1/studies/{reusing}/cases", params={"limit": 100}).json()["items"]
    for c in cases:
        detail = client.get(f"/api/v1/cases/{c['id']}").json()
        assert detail["peaks"]["rail_acceleration_vertical_left_A"] == c["speed"]
        assert client.get(f"/api/v1/cases/{c['id']}/series").json()["series"]["time"] == [0.0, 1.0, 2.0]
    with session_scope(client.url) as session:
        assert session.get(Study, first) is None
        assert session.execute(select(Case).where(Case.study_id == first)).first() is None
        assert session.execute(select(Peak.case_id, Peak.value).join(Case, Case.id == Peak.case_id)
                               .where(Case.study_id == other)).all() == other_peaks
    # Deleting the reusing study now removes the results (nobody else uses them).
    r = client.delete(f"/api/v1/studies/{reusing}", params={"confirm": "true"})
    assert r.json()["results_kept_for_other_studies"] == 0
    with session_scope(client.url) as session:
        counted = session.execute(select(Peak.case_id).join(Case, Case.id == Peak.case_id)).all()
        assert len(counted) == len(other_peaks) == 6  # only the unrelated study's results remain


@pytest.mark.parametrize(
    ("base", "field", "says"),
    [
        ({"train": {"vehicle": {"car_body_mass": 0}}}, "car_body_mass", "greater than 0"),
        ({"train": {"vehicle": {"wheelset_mass": -10}}}, "wheelset_mass", "greater than 0"),
        ({"track": {"support": {"vertical_stiffness": -1e7}}}, "vertical_stiffness", "greater than"),
        ({"unsupported_sleepers": [{"x": 500.0}]}, "unsupported_sleepers", "track"),
        ({"solver": {"time_step": 0.005}}, "solver.time_step", "≤"),
        ({"train": {"speed": 0}}, "train.speed", "greater than 0"),
    ],
)
def test_physically_invalid_parameters_are_422_naming_field_and_range(client, base, field, says) -> None:
    r = client.post("/api/v1/studies", json={"name": "bad", "base": base})
    assert r.status_code == 422, r.text
    body = r.json()
    assert r.headers["content-type"].startswith("application/problem+json")
    assert field in body["errors"][0]["field"] + " " + body["detail"], body
    assert says in body["detail"], body


def test_an_empty_amplification_says_why(client) -> None:
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    body = client.get(f"/api/v1/studies/{study_id}/amplification",
                      params={"metric": "rail_acceleration_vertical_left_A"}).json()
    assert body["items"] == []
    assert body["reason"].startswith("none of the 8 defect cases has a result yet (8 queued)")
    intact = client.post("/api/v1/studies", json={"name": "speeds", "base": SMALL_STUDY["base"],
                                                  "axes": {"train.speed": [40, 60]}}).json()["id"]
    body = client.get(f"/api/v1/studies/{intact}/amplification",
                      params={"metric": "rail_acceleration_vertical_left_A"}).json()
    assert body["reason"].startswith("the study has no defect cases")
