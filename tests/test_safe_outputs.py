"""What the service writes from what users gave it: no path from a study name, no formula in a CSV cell, no LIKE
pattern in a name filter."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from service.cli import app as cli_app
from service.csvsafe import safe_cell
from service.paths import name_slug, study_dir_name

from .conftest import SMALL_STUDY
from .test_service_api import _fake_results, client  # noqa: F401 - the fixture

FORMULA = "=1+2*cmd|' /C calc'!A0"
ID = "0123456789abcdef0123456789abcdef"


@pytest.mark.parametrize(("name", "slug"), [
    ("paper-section4", "paper-section4"), ("../../escaped-by-name", "escaped-by-name"),
    ("/etc/cron.d/x", "etc-cron.d-x"), ("a\x00b", "a-b"), ("..", None), (".", None), ("...", None), ("", None),
    ("/", None), ("a/../../b", "a-b"), ("C:\\Windows\\x", "C-Windows-x"), ("NUL", None), ("con.txt", None),
    ("LPT1", None), ("com9.tar.gz", None), ("console", "console"), ("Paper Section 4 (v2)", "Paper-Section-4-v2"),
    (".hidden", "hidden"), ("x" * 300, "x" * 80),
])
def test_a_name_becomes_one_path_component_inside_its_folder(name: str, slug: str | None, tmp_path: Path) -> None:
    assert name_slug(name) == slug
    folder = tmp_path / "plots"
    target = folder / study_dir_name(name, ID)
    assert target.parent == folder and target.name not in ("", ".", "..") and "\x00" not in str(target)
    assert target.name == (slug or ID[:8])
    assert target.resolve().parent == folder.resolve()  # never outside plots/, whatever the name


def _store(client, name: str) -> str:  # noqa: F811
    study = {**SMALL_STUDY, "name": name,
             "axes": {"train.speed": [40, 60],
                      "unsupported_sleepers": {FORMULA: [{"x": 6.0}], "-5": [{"x": 7.0}], "@SUM(A1)": [{"x": 8.0}],
                                               "\tTab": [{"x": 9.0}]}}}
    study_id = client.post("/api/v1/studies", json=study).json()["id"]
    _fake_results(client.url, study_id)
    return study_id


def _rows(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text)))


def _check_cells(rows: list[list[str]]) -> None:
    cells = [cell for row in rows for cell in row]
    assert f"'{FORMULA}" in cells and "'@SUM(A1)" in cells and "'\tTab" in cells and "-5" in cells
    for cell in cells:  # nothing a spreadsheet would run as a formula
        assert not cell.startswith(("=", "+", "@", "\t", "\r")), cell
        assert not cell.startswith("-") or float(cell) < 0, cell  # only negative numbers start with '-'


def test_every_csv_escapes_formula_cells_and_keeps_numbers(client, tmp_path: Path) -> None:  # noqa: F811
    study_id = _store(client, "csv")
    metric = "rail_acceleration_vertical_left_A"
    api = client.get(f"/api/v1/studies/{study_id}/amplification", params={"metric": metric, "format": "csv"})
    rows = _rows(api.text)
    _check_cells(rows)
    header = rows[0]
    assert all(float(row[header.index("amplification [-]")]) == 1.0 for row in rows[1:])  # numbers stay numbers
    database = ["--database", client.url]
    runner = CliRunner()
    for args in (["results", study_id, "--csv", "--metric", metric], ["amplification", study_id, "--csv",
                                                                        "--metric", metric],
                 ["export", study_id, "-o", "-"]):
        done = runner.invoke(cli_app, [*args, *database])
        assert done.exit_code == 0, done.output
        _check_cells(_rows(done.stdout))
    case_id = client.get(f"/api/v1/studies/{study_id}/cases").json()["items"][0]["id"]
    series = _rows(client.get(f"/api/v1/cases/{case_id}/series", params={"format": "csv"}).text)
    assert series == [["time"], ["0.0"], ["1.0"], ["2.0"]]


def test_the_cli_and_the_api_write_the_same_amplification_csv(client) -> None:  # noqa: F811
    """One exporter: `ttbi amplification --csv` and the API's format=csv give the same bytes for the same study,
    with the baseline case and the warnings of each factor."""
    from sqlalchemy import select, update

    from service.db.models import Case
    from service.db.session import session_scope

    study_id = _store(client, "same-csv")
    metric = "rail_acceleration_vertical_left_A"
    warning = {"code": "coarse", "message": f"{FORMULA}, a warning with a comma", "metrics": ["rail_*"]}
    with session_scope(client.url) as session:
        first = session.scalars(select(Case.id).where(Case.study_id == study_id, Case.is_baseline.is_(False))
                                .order_by(Case.position)).first()
        session.execute(update(Case).where(Case.id == first).values(meta={"warnings": [warning]}))
    api = client.get(f"/api/v1/studies/{study_id}/amplification", params={"metric": metric, "format": "csv"})
    assert api.status_code == 200 and api.headers["content-type"].startswith("text/csv")
    done = CliRunner().invoke(cli_app, ["amplification", study_id, "--csv", "--metric", metric,
                                        "--database", client.url])
    assert done.exit_code == 0, done.output
    assert done.stdout_bytes == api.content
    rows = list(csv.DictReader(io.StringIO(api.text)))
    assert rows and all(r["baseline_case_id"] and r["baseline_case_id"] != r["case_id"] for r in rows)
    assert [r["warnings"] for r in rows if r["case_id"] == first] == [f"'{FORMULA}, a warning with a comma"]


def test_safe_cell_follows_the_owasp_rule() -> None:
    for text in ("=A1", "+A1", "-A1", "@A1", "\tA1", "\rA1", "-2+3+cmd|' /C calc'!A0", "=HYPERLINK(\"x\")"):
        assert safe_cell(text) == "'" + text
    for value in (-5, -1.5, 2.0, 0, "-5", "-1.5e-3", "+3", "abc", "", None, "a=b"):
        assert safe_cell(value) == value


def test_export_names_its_file_by_a_slug_never_by_a_path(client, tmp_path: Path) -> None:  # noqa: F811
    study_id = _store(client, "../../escaped-by-name")
    here = tmp_path / "work"
    here.mkdir()
    old = Path.cwd()
    os.chdir(here)
    try:
        done = CliRunner().invoke(cli_app, ["export", study_id, "--database", client.url])
    finally:
        os.chdir(old)
    assert done.exit_code == 0, done.output
    assert [p.name for p in here.iterdir()] == [f"escaped-by-name-{study_id[:8]}.csv"]
    assert not list(tmp_path.glob("*.csv")) and not list(tmp_path.parent.glob("escaped-by-name*"))


def test_a_name_filter_matches_percent_and_underscore_literally(client) -> None:  # noqa: F811
    for name in ("100% done", "a_b", "axb", "plain"):
        client.post("/api/v1/studies", json={**SMALL_STUDY, "name": name})
    for pattern, names in (("%", ["100% done"]), ("_", ["a_b"]), ("a_b", ["a_b"]), ("", None)):
        found = sorted(s["name"] for s in client.get("/api/v1/studies", params={"name": pattern}).json()["items"])
        assert found == (names or ["100% done", "a_b", "axb", "plain"]), (pattern, found)
        done = CliRunner().invoke(cli_app, ["studies", "--name", pattern, "--json", "--database", client.url])
        assert sorted(s["name"] for s in json.loads(done.stdout)) == found


@pytest.mark.slow
def test_run_writes_figures_inside_plots_whatever_the_name(tmp_path: Path) -> None:
    import subprocess
    import sys

    import yaml

    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    study = {**SMALL_STUDY, "name": "../../escaped-by-name",
             "axes": {"train.speed": [60], "unsupported_sleepers": {"A2_both": [{"x": 6.0}, {"x": 7.0}]}}}
    (work / "study.yaml").write_text(yaml.safe_dump(study))
    done = subprocess.run([sys.executable, "-m", "service.cli", "run", "study.yaml"], cwd=work, capture_output=True,
                          text=True, timeout=600, env={k: v for k, v in os.environ.items() if not k.startswith("TTBI_")})
    assert done.returncode == 0, done.stderr
    figures = list((work / "plots" / "escaped-by-name").glob("*.png"))
    assert figures, done.stdout
    assert not (tmp_path / "escaped-by-name").exists() and not (tmp_path / "a" / "escaped-by-name").exists()
    assert sorted(p.name for p in (work / "plots").iterdir()) == ["escaped-by-name"]


@pytest.mark.parametrize("store", ["sqlite", "postgresql"])
def test_every_page_of_studies_and_results_follows_its_cursor(store: str, request) -> None:
    """The keyset cursors of GET /studies and GET /results page through everything exactly once, on both stores."""
    from fastapi.testclient import TestClient

    import migrations
    from service.api.app import create_app
    from service.config import Settings

    from .test_service_api import NoExecutor

    url = request.getfixturevalue("sqlite_url" if store == "sqlite" else "postgres_url")
    migrations.upgrade(url)
    settings = Settings(database_url=url, executor="local", max_cases_per_study=50, max_steps_per_case=5000)
    with TestClient(create_app(settings, NoExecutor())) as c:
        ids = [c.post("/api/v1/studies", json={**SMALL_STUDY, "name": f"s{i}",
                                               "axes": {"train.speed": [40 + i]}}).json()["id"] for i in range(5)]
        for study_id in ids:
            _fake_results(url, study_id)

        def every(path: str, key, **params) -> list:
            seen, cursor = [], ""
            while True:
                page = c.get(path, params={**params, "cursor": cursor}).json()
                seen += [key(item) for item in page["items"]]
                cursor = page["next_cursor"]
                if cursor is None:
                    return seen
                assert c.get(path, params={**params, "cursor": cursor + "!"}).status_code == 400

        studies = every("/api/v1/studies", lambda s: s["id"], limit=2)
        assert studies == list(reversed(ids))  # newest first, each once
        rows = every("/api/v1/results", lambda r: (r["case_id"], r["metric"]), limit=2)
        everything = c.get("/api/v1/results", params={"limit": 1000}).json()["items"]
        assert rows == [(r["case_id"], r["metric"]) for r in everything] and len(set(rows)) == len(rows) == 5
