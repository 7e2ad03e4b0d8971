"""End to end with real processes: uvicorn + Celery + Redis + PostgreSQL, and uvicorn + SQLite + local pool."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import httpx
import pytest
import yaml

import migrations

from .conftest import ROOT, SMALL_STUDY


def _follow_sse(base: str, study_id: str, timeout: float = 300) -> list[dict]:
    """Read the SSE stream until its 'end' event; returns the progress payloads."""
    events = []
    with httpx.stream("GET", f"{base}/api/v1/studies/{study_id}/events", timeout=timeout) as response:
        assert response.status_code == 200
        kind = None
        for line in response.iter_lines():
            if line.startswith("event:"):
                kind = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                events.append({"event": kind, **json.loads(line.split(":", 1)[1])})
                if kind == "end":
                    break
    return events


def _check_study(base: str) -> None:
    response = httpx.post(f"{base}/api/v1/studies", json=SMALL_STUDY, timeout=30)
    assert response.status_code == 202, response.text
    study_id = response.json()["id"]
    assert response.headers["location"].endswith(study_id)
    status = httpx.get(f"{base}/api/v1/studies/{study_id}").json()
    assert status["total"] == 12  # 4 speeds x 2 defects + 4 automatically added baselines
    events = _follow_sse(base, study_id)
    assert events[-1]["state"] == "succeeded"
    assert events[-1]["counts"]["succeeded"] == 12
    assert [e["progress"] for e in events] == sorted(e["progress"] for e in events)
    status = httpx.get(f"{base}/api/v1/studies/{study_id}").json()
    assert status["progress"] == pytest.approx(1.0)
    metric = "rail_acceleration_vertical_left_A"
    table = httpx.get(f"{base}/api/v1/studies/{study_id}/amplification", params={"metric": metric}).json()["items"]
    assert len(table) == 8
    for row in table:
        defect = httpx.get(f"{base}/api/v1/cases/{row['case_id']}").json()
        baseline = httpx.get(f"{base}/api/v1/cases/{row['baseline_case_id']}").json()
        assert baseline["defect"] == "intact" and baseline["speed"] == defect["speed"]
        assert row["amplification"] == pytest.approx(defect["peaks"][metric] / baseline["peaks"][metric], rel=1e-12)
        # SMALL_STUDY runs at 1 ms, coarser than the converged step: the rail-acceleration rows say so and name the
        # field to change, and so does the case.
        assert row["warnings"] and row["warnings"][0]["field"] == "solver.time_step"
        assert row["warnings"][0]["recommended"] < 1e-3 and "rail_acceleration" in row["warnings"][0]["message"]
        assert defect["warnings"][0]["code"] == "time_step_coarser_than_recommended"
    a2 = [r for r in table if r["defect"] == "A2_both"]
    assert all(r["amplification"] > 1.5 for r in a2)  # two hanging sleepers at A shake the rail at A
    csv_text = httpx.get(f"{base}/api/v1/studies/{study_id}/amplification",
                         params={"metric": metric, "format": "csv"}).text
    assert csv_text.count("\n") == 9
    assert "peak [m/s²]" in csv_text.splitlines()[0] and "solver.time_step" in csv_text.splitlines()[1]
    force = httpx.get(f"{base}/api/v1/studies/{study_id}/amplification",
                      params={"metric": "wheel_rail_force_vertical_left_A"}).json()["items"]
    # Wheel forces are converged at 1 ms: no time-step warning for them; a wheel off the rail is warned of.
    codes = [w["code"] for r in force for w in r["warnings"]]
    assert "time_step_coarser_than_recommended" not in codes and "wheel_off_rail" in codes
    summary = httpx.get(f"{base}/api/v1/studies/{study_id}/amplification-summary").json()
    assert summary["governing"]["metric"] == summary["metric"] and summary["quantities"][0] == summary["governing"]
    series = httpx.get(f"{base}/api/v1/cases/{table[0]['case_id']}/series", params={"channels": metric}).json()
    assert len(series["series"][metric]) == len(series["series"]["time"]) > 100
    # Submitting the same study again reuses every case.
    again = httpx.post(f"{base}/api/v1/studies", json=SMALL_STUDY, timeout=30).json()["id"]
    counts = httpx.get(f"{base}/api/v1/studies/{again}").json()["counts"]
    assert counts["reused"] == 12


@pytest.mark.slow
def test_study_runs_on_celery_workers_with_postgres_and_redis(postgres_url, redis_url, processes) -> None:
    migrations.upgrade(postgres_url)
    env = {"TTBI_DATABASE_URL": postgres_url, "TTBI_BROKER_URL": redis_url, "TTBI_EXECUTOR": "celery",
           "TTBI_HEARTBEAT_SECONDS": "0.5"}
    processes.worker(env)
    base = processes.api(env)
    ready = httpx.get(f"{base}/readyz").json()
    assert ready["checks"] == {"database": "ok", "broker": "ok"}
    _check_study(base)


@pytest.mark.slow
def test_study_runs_on_sqlite_with_local_executor(sqlite_url, processes) -> None:
    migrations.upgrade(sqlite_url)
    base = processes.api({"TTBI_DATABASE_URL": sqlite_url, "TTBI_EXECUTOR": "local", "TTBI_WORKERS": "2",
                          "TTBI_HEARTBEAT_SECONDS": "0.5"})
    _check_study(base)
    # The example client against the same server: submit, follow SSE to the end, save the CSV.
    study = {**SMALL_STUDY, "name": "client", "axes": {**SMALL_STUDY["axes"], "train.speed": [90]}}
    (processes.tmp_path / "study.yaml").write_text(yaml.safe_dump(study))
    out = processes.tmp_path / "amplification.csv"
    done = subprocess.run([sys.executable, str(ROOT / "examples" / "client.py"), str(processes.tmp_path / "study.yaml"),
                           "--server", base, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "100.0%  succeeded" in done.stdout
    lines = out.read_text().splitlines()
    assert len(lines) == 3 and "amplification" in lines[0]  # header + A2_both and B1_left at 90 m/s


def test_celery_task_delivered_twice_writes_one_result(postgres_url, redis_url, processes) -> None:
    from sqlalchemy import func, select

    from service.db.models import Case, Peak
    from service.db.session import session_scope

    migrations.upgrade(postgres_url)
    env = {"TTBI_DATABASE_URL": postgres_url, "TTBI_BROKER_URL": redis_url, "TTBI_EXECUTOR": "celery"}
    from service.config import Settings
    from service.executor import CeleryExecutor
    from service.studies import submit_study
    from service.study import StudyDefinition

    settings = Settings(database_url=postgres_url, broker_url=redis_url, executor="celery")
    definition = StudyDefinition.model_validate({**SMALL_STUDY, "axes": {"train.speed": [100]}})
    study_id = submit_study(settings, definition, None)
    with session_scope(postgres_url) as session:
        case_id = session.execute(select(Case.id).where(Case.study_id == study_id)).scalar_one()
    executor = CeleryExecutor(settings)
    executor.submit([case_id, case_id, case_id])  # the same message three times
    processes.worker(env)
    deadline = time.time() + 120
    while time.time() < deadline:
        with session_scope(postgres_url) as session:
            case = session.get(Case, case_id)
            if case.state == "succeeded":
                break
        time.sleep(0.5)
    time.sleep(3)  # let the duplicates be consumed
    with session_scope(postgres_url) as session:
        case = session.get(Case, case_id)
        assert case.state == "succeeded"
        assert case.deliveries == 1
        n = session.execute(select(func.count()).select_from(Peak).where(Peak.case_id == case_id)).scalar_one()
        assert n == len(set(session.execute(select(Peak.metric).where(Peak.case_id == case_id)).scalars()))
    executor.close()
