"""The CLI on the local store and on a server, as a user types it: the same commands and options give the same
answers; numbers carry units; CSV headers carry SI units and survive labels with commas; SIGTERM stops the pool."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from .conftest import IN_PROCESS, ttbi_in_process

ROOT = Path(__file__).resolve().parents[1]
TTBI = [sys.executable, "-m", "service.cli"]
STUDY = {
    "name": "store",
    "base": {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0, "elements_per_sleeper_bay": 1},
             "solver": {"time_step": 1e-3}},
    "axes": {"train.speed": [80, 100],
             "unsupported_sleepers": {"A2, both rails": [{"x": 6.0}, {"x": 7.0}]}},  # a label with a comma
    "channels": ["rail_acceleration_vertical_left_A"],
}
pytestmark = pytest.mark.timeout(600)


def _ttbi(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    if args[0] in IN_PROCESS:
        return ttbi_in_process(*args, cwd=cwd, env=env)
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    return subprocess.run([*TTBI, *args], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**environment, "PYTHONPATH": str(ROOT), **(env or {})})


def _ok(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    return done.stdout


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> tuple[Path, str]:
    """`ttbi run` of a 4-case study in a fresh directory; returns (directory, study id)."""
    cwd = tmp_path_factory.mktemp("store")
    (cwd / "study.yaml").write_text(yaml.safe_dump(STUDY, allow_unicode=True))
    out = _ok(_ttbi("run", "study.yaml", "--workers", "2", "--plots", "", cwd=cwd))
    assert "Worst amplification" in out
    with sqlite3.connect(cwd / "ttbi.db") as db:
        (study_id,) = db.execute("SELECT id FROM studies").fetchone()
    return cwd, study_id


def _rows(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def test_reading_commands_on_the_local_store(store) -> None:
    cwd, study_id = store
    assert study_id in _ok(_ttbi("studies", cwd=cwd)) and "succeeded" in _ok(_ttbi("studies", cwd=cwd))
    status = _ok(_ttbi("status", study_id[:8], cwd=cwd))  # the start of an id is enough
    assert f"store ({study_id[:8]}): succeeded 100.0%; 4 cases: 4 succeeded" in status
    cases = _rows(_ok(_ttbi("cases", study_id, "--csv", cwd=cwd)))
    assert len(cases) == 4 and {c["state"] for c in cases} == {"succeeded"}
    assert {c["unsupported_sleepers"] for c in cases} == {"intact", "A2, both rails"}  # csv module: quoted
    table = _ok(_ttbi("results", study_id, cwd=cwd))
    assert "Wheel–rail" in table and "(kN)" in table and " kN " in table and " m/s² " in table and " mm " in table
    assert "e+0" not in table and "e-" not in table  # no 7.258e+04


def test_results_csv_and_json_carry_units(store) -> None:
    cwd, study_id = store
    metric = "wheel_rail_force_vertical_left_A"
    rows = _rows(_ok(_ttbi("results", study_id, "--metric", metric, "--csv", cwd=cwd)))
    assert len(rows) == 4 and f"{metric} [N]" in rows[0] and "speed [m/s]" in rows[0]
    assert all(60e3 < float(r[f"{metric} [N]"]) < 400e3 for r in rows)  # SI values
    body = json.loads(_ok(_ttbi("results", study_id, "--metric", metric, "--json", cwd=cwd)))
    assert body["units"] == {metric: "N"} and len(body["items"]) == 4
    amplification = _rows(_ok(_ttbi("amplification", study_id, "--metric", "rail_acceleration_vertical_left_A",
                                    "--csv", cwd=cwd)))
    assert len(amplification) == 2 and "peak [m/s²]" in amplification[0] and "amplification [-]" in amplification[0]
    assert all(float(r["amplification [-]"]) > 1 for r in amplification)
    bad = _ttbi("results", study_id, "--metric", "wheel_force", cwd=cwd)
    assert bad.returncode == 2 and "unknown metric 'wheel_force'" in bad.stderr


def test_export_has_every_case_parameter_and_peak(store) -> None:
    cwd, study_id = store
    _ok(_ttbi("export", study_id, "-o", "peaks.csv", cwd=cwd))
    rows = _rows((cwd / "peaks.csv").read_text())
    assert len(rows) == 4
    header = list(rows[0])
    assert {"case_id", "state", "train.speed", "unsupported_sleepers", "speed [m/s]", "wall_time [s]"} <= set(header)
    assert "rail_acceleration_vertical_left_A [m/s²]" in header and "bridge_displacement_vertical_span1 [m]" in header
    assert "derailment_coefficient [-]" in header and len(header) > 40
    assert all(r["rail_acceleration_vertical_left_A [m/s²]"] for r in rows)


def test_running_the_same_file_again_shows_the_same_study(store) -> None:
    cwd, study_id = store
    again = _ok(_ttbi("run", "study.yaml", "--plots", "", cwd=cwd))
    assert f"({study_id}) already ran: succeeded" in again and "Worst amplification" in again
    with sqlite3.connect(cwd / "ttbi.db") as db:
        assert db.execute("SELECT count(*) FROM studies WHERE name = 'store'").fetchone()[0] == 1


def test_the_server_answers_the_same(store, processes) -> None:
    """`--server URL` and TTBI_SERVER give what the local store gives (the API reads the same database)."""
    cwd, study_id = store
    base = processes.api({"TTBI_DATABASE_URL": f"sqlite:///{cwd / 'ttbi.db'}", "TTBI_EXECUTOR": "local",
                          "TTBI_WORKERS": "1"})
    for args in (["results", study_id, "--csv"], ["cases", study_id, "--csv"], ["export", study_id, "-o", "-"],
                 ["amplification", study_id, "--metric", "wheel_rail_force_vertical_left_A", "--json"],
                 ["results", study_id, "--metric", "rail_acceleration_vertical_left_A"]):
        local = _ok(_ttbi(*args, cwd=cwd))
        assert _ok(_ttbi(*args, "--server", base, cwd=cwd)) == local, args
        assert _ok(_ttbi(*args, cwd=cwd, env={"TTBI_SERVER": base})) == local, args
    missing = _ttbi("status", "0" * 32, "--server", base, cwd=cwd)
    assert missing.returncode == 2 and f"no study {'0' * 32} on {base}" in missing.stderr


def test_cancel_and_retry_on_the_local_store(tmp_path: Path) -> None:
    import migrations
    from service.config import Settings
    from service.studies import submit_study
    from service.study import StudyDefinition

    url = f"sqlite:///{tmp_path / 'ttbi.db'}"
    migrations.upgrade(url)
    study_id = submit_study(Settings(database_url=url, executor="local"), StudyDefinition.model_validate(STUDY), None)
    assert "cancelled" in _ok(_ttbi("cancel", study_id, cwd=tmp_path))
    with sqlite3.connect(tmp_path / "ttbi.db") as db:
        assert db.execute("SELECT state FROM studies").fetchone()[0] == "cancelled"
        # A failed case (its run crashed): retry runs it again here, in local processes.
        db.execute("UPDATE cases SET state = 'failed', error = 'worker lost' WHERE position = 0")
        db.execute("UPDATE studies SET state = 'failed'")
    failed = _ok(_ttbi("cases", study_id, "--state", "failed", cwd=tmp_path))
    assert "worker lost" in failed
    retried = _ok(_ttbi("retry", study_id, "--workers", "1", cwd=tmp_path))
    assert "retrying 4 case(s): 1 failed, 3 cancelled" in retried  # the cancelled ones too
    with sqlite3.connect(tmp_path / "ttbi.db") as db:
        assert {s for (s,) in db.execute("SELECT state FROM cases")} == {"succeeded"}


def test_number_and_duration_formats() -> None:
    from service.cli.format import duration, number, with_unit

    assert with_unit("wheel_rail_force_vertical_left_A", 72580.0) == "72.6 kN"
    assert with_unit("rail_displacement_vertical_left_A", 7.4e-4) == "0.740 mm"
    assert with_unit("rail_acceleration_vertical_left_A", 0.0) == "0 m/s²"
    assert number(1234.5) == "1234" and number(0.01234) == "0.0123"
    assert duration(7.432038400000001) == "7 s" and duration(200) == "3 min 20 s" and duration(7500) == "2 h 05 min"


def _descendants(pid: int) -> set[int]:
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parents[int(entry.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie computes nothing


@pytest.mark.slow
def test_sigterm_stops_the_pool_processes(tmp_path: Path) -> None:
    study = {**STUDY, "base": {**STUDY["base"], "solver": {"time_step": 2e-4}}, "name": "sigterm",
             "axes": {**STUDY["axes"], "train.speed": [40, 50, 60, 70, 80, 90]}}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(study, allow_unicode=True))
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    proc = subprocess.Popen([*TTBI, "run", "study.yaml", "--workers", "2", "--plots", ""], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**environment, "PYTHONPATH": str(ROOT)})
    deadline = time.time() + 120
    running = 0
    while running == 0 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        try:
            with sqlite3.connect(tmp_path / "ttbi.db") as db:
                running = db.execute("SELECT count(*) FROM cases WHERE state = 'running'").fetchone()[0]
        except sqlite3.Error:
            pass
    assert running, "no case started"
    pool = _descendants(proc.pid)
    assert pool, "ttbi run has no pool processes"
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "terminated (SIGTERM)" in stderr and "Traceback" not in stderr, stderr
    deadline = time.time() + 15
    while any(_alive(p) for p in pool) and time.time() < deadline:
        time.sleep(0.2)
    assert not [p for p in pool if _alive(p)], "pool processes still running after SIGTERM"
    with sqlite3.connect(tmp_path / "ttbi.db") as db:
        done = db.execute("SELECT count(*) FROM cases WHERE state = 'succeeded'").fetchone()[0]
    assert done < 12  # it really was stopped, not finished
