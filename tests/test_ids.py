"""Ids by their start: any prefix of 8 or more characters that one study (or case) has works wherever an id is taken,
on the local store, through the API and with `--server`; a prefix that several have is an error listing them."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import migrations
from service.db.models import Study
from service.db.session import session_scope
from service.ids import AmbiguousId, case_id_of, study_id_of

from .conftest import IN_PROCESS, SMALL_STUDY, one_line_error, ttbi_in_process
from .test_service_api import client  # noqa: F401 - the fixture

ROOT = Path(__file__).resolve().parents[1]
TTBI = [sys.executable, "-m", "service.cli"]
STUDY = {
    "name": "ids",
    "base": {"train": {"cars": 1},
             "track": {"lead_in": 20.0, "lead_out": 10.0, "elements_per_sleeper_bay": 1}, "solver": {"time_step": 1e-3}},
    "axes": {"train.speed": [80], "unsupported_sleepers": {"A2": [{"x": 6.0}, {"x": 7.0}]}},
    "channels": ["rail_acceleration_vertical_left_A"],
}
# Two studies whose ids share their first 9 characters, and one whose id holds LIKE's wildcards' stand-ins.
TWINS = ("abcdef012" + "0" * 23, "abcdef012" + "1" * 23)
pytestmark = pytest.mark.timeout(600)


def _add_studies(url: str, ids: tuple[str, ...], owner: str | None = None) -> None:
    with session_scope(url) as session:
        for study_id in ids:
            session.add(Study(id=study_id, name="twin", owner=owner, definition={"name": "twin"}, state="queued"))


def _ttbi(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    if args[0] in IN_PROCESS:
        return ttbi_in_process(*args, cwd=cwd, env={"COLUMNS": "200"})
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    return subprocess.run([*TTBI, *args], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**environment, "PYTHONPATH": str(ROOT), "COLUMNS": "200"})


def _ok(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    return done.stdout


def test_the_resolver_takes_whole_ids_and_unique_starts_of_eight_or_more(sqlite_url) -> None:
    migrations.upgrade(sqlite_url)
    _add_studies(sqlite_url, (*TWINS, "abcdef99" + "2" * 24))
    _add_studies(sqlite_url, ("fedcba98" + "3" * 24,), owner="bob")
    with session_scope(sqlite_url) as session:
        assert study_id_of(session, TWINS[0]) == TWINS[0]
        assert study_id_of(session, "abcdef99") == "abcdef99" + "2" * 24
        assert study_id_of(session, TWINS[1][:10]) == TWINS[1]
        assert study_id_of(session, "abcdef9") is None  # shorter than 8: only a whole id
        assert study_id_of(session, "abcdef9%") is None  # LIKE's wildcards are characters of the prefix
        assert study_id_of(session, "abcdef9_") is None
        with pytest.raises(AmbiguousId) as ambiguous:
            study_id_of(session, "abcdef012")
        assert ambiguous.value.matches == list(TWINS)
        assert str(ambiguous.value) == (f"'abcdef012' is the start of several study ids ({TWINS[0]}, {TWINS[1]}); "
                                        "give more of it")
        # Another owner's studies neither match nor show among the matches.
        assert study_id_of(session, "fedcba98", owner="alice") is None
        assert study_id_of(session, "fedcba98", owner="bob") == "fedcba98" + "3" * 24
        assert study_id_of(session, "abcdef012", owner="bob") is None


def test_the_api_takes_id_starts_and_lists_the_matches_of_an_ambiguous_one(client) -> None:  # noqa: F811
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    _add_studies(client.url, TWINS)
    start = study_id[:8]
    assert client.get(f"/api/v1/studies/{start}").json()["id"] == study_id
    cases = client.get(f"/api/v1/studies/{start}/cases").json()["items"]
    assert cases and {c["study_id"] for c in cases} == {study_id}
    case = cases[-1]
    assert client.get(f"/api/v1/cases/{case['id'][:8]}").json()["id"] == case["id"]
    assert client.get(f"/api/v1/cases/{case['id'][:8]}/series").json()["case_id"] == case["id"]
    assert client.get(f"/api/v1/studies/{start}/amplification",
                      params={"metric": "rail_acceleration_vertical_left_A"}).json()["study_id"] == study_id
    assert client.get("/api/v1/results", params={"study_id": start}).status_code == 200
    r = client.get("/api/v1/studies/abcdef012")
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["matches"] == list(TWINS)
    assert r.json()["errors"][0]["field"] == "study_id" and TWINS[1] in r.json()["detail"]
    assert client.get(f"/api/v1/studies/{study_id[:7]}").status_code == 404  # shorter than 8 characters
    r = client.delete(f"/api/v1/studies/{start}", params={"confirm": "true"})
    assert r.status_code == 422 and "whole id" in r.json()["detail"]  # deleting cannot be undone: the whole id
    assert client.post(f"/api/v1/studies/{start}/cancel").json()["id"] == study_id


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> tuple[Path, str]:
    """`ttbi run` of a 2-case study with a stored channel, plus two bare studies with twin ids."""
    cwd = tmp_path_factory.mktemp("ids")
    (cwd / "study.yaml").write_text(yaml.safe_dump(STUDY))
    _ok(_ttbi("run", "study.yaml", "--workers", "1", "--plots", "", cwd=cwd))
    with sqlite3.connect(cwd / "ttbi.db") as db:
        (study_id,) = db.execute("SELECT id FROM studies").fetchone()
    _add_studies(f"sqlite:///{cwd / 'ttbi.db'}", TWINS)
    return cwd, study_id


def test_the_cli_takes_id_starts_locally_and_with_a_server(store, processes) -> None:
    cwd, study_id = store
    with sqlite3.connect(cwd / "ttbi.db") as db:
        (defect_case,) = db.execute("SELECT id FROM cases WHERE NOT is_baseline").fetchone()
    start = study_id[:8]
    base = processes.api({"TTBI_DATABASE_URL": f"sqlite:///{cwd / 'ttbi.db'}", "TTBI_EXECUTOR": "local",
                          "TTBI_WORKERS": "1"})
    for where in ([], ["--server", base]):
        assert f"ids ({start}): succeeded" in _ok(_ttbi("status", start, *where, cwd=cwd))
        for args in (["cases", "--csv"], ["results", "--csv"], ["export", "-o", "-"],
                     ["amplification", "--metric", "rail_acceleration_vertical_left_A", "--csv"]):
            assert _ok(_ttbi(args[0], start, *args[1:], *where, cwd=cwd)) == \
                _ok(_ttbi(args[0], study_id, *args[1:], *where, cwd=cwd)), (args, where)
        figure = cwd / f"history{len(where)}.png"
        _ok(_ttbi("plot", start, "history", "--case", defect_case[:8], "-o", str(figure), *where, cwd=cwd))
        assert figure.read_bytes().startswith(b"\x89PNG")
        line = one_line_error(_ttbi("status", "abcdef012", *where, cwd=cwd))
        assert "'abcdef012' is the start of several study ids" in line and TWINS[0] in line and TWINS[1] in line
    # en1991 resolves the start too (this study has no HSLM-A trains: its message, not "no study").
    done = _ttbi("en1991", start, cwd=cwd)
    assert "no study" not in done.stderr and "HSLM" in done.stderr, done.stderr
    line = one_line_error(_ttbi("en1991", "abcdef012", cwd=cwd))
    assert "start of several study ids" in line


def test_case_ids_resolve_within_their_study(store) -> None:
    cwd, study_id = store
    with session_scope(f"sqlite:///{cwd / 'ttbi.db'}") as session, sqlite3.connect(cwd / "ttbi.db") as db:
        ids = [row[0] for row in db.execute("SELECT id FROM cases")]
        assert case_id_of(session, ids[0][:8], study_id=study_id) == ids[0]
        assert case_id_of(session, ids[0][:8], study_id=TWINS[0]) is None
