"""ttbi stats and ttbi sensitivity as a user types them, on the local store and on a server (the same output both
ways): values with units, CSV with SI units in the header, JSON as the API's body, one-line errors naming the
option; ttbi validate shows the sampling factor of the count."""

from __future__ import annotations

import csv
import io
import json
import subprocess
from pathlib import Path

import pytest
import yaml

from .conftest import one_line_error, ttbi_in_process
from .sampled import DECK, MASS, RAIL, SAMPLED_STUDY, store_sampled_study, value

ROOT = Path(__file__).resolve().parents[1]
SOBOL = {
    "name": "sobol-store",
    "base": SAMPLED_STUDY["base"],
    "axes": {"train.speed": [40]},
    "sampling": {
        "samples": 32,
        "analysis": "sobol",
        "distributions": {
            MASS: {"distribution": "normal", "mean": 40e3, "std": 2e3},
            "contact.vertical_stiffness": {"distribution": "uniform", "low": 1e8, "high": 2e8},
        },
    },
}
pytestmark = pytest.mark.timeout(600)


def _sobol_peaks(model: dict) -> dict[str, float]:
    return {DECK: 1e-3 * value(model, MASS) + 3e-8 * value(model, "contact.vertical_stiffness")}


def _ttbi(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return ttbi_in_process(*args, cwd=cwd, env=env)


def _ok(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    return done.stdout


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    cwd = tmp_path_factory.mktemp("stats")
    url = f"sqlite:///{cwd / 'ttbi.db'}"
    plain = {k: v for k, v in SAMPLED_STUDY.items() if k != "sampling"} | {"name": "plain"}
    ids = {
        "sampled": store_sampled_study(url),
        "sobol": store_sampled_study(url, SOBOL, _sobol_peaks),
        "plain": store_sampled_study(url, plain),
    }
    return cwd, ids


def test_stats_table_csv_and_json_carry_units(store) -> None:
    cwd, ids = store
    table = _ok(_ttbi("stats", ids["sampled"], "--metric", DECK, "--threshold", "4.5", cwd=cwd))
    assert "mean (m/s²)" in table and "p95 (m/s²)" in table and "16 samples per grid point" in table
    assert "threshold 1: 5.00 m/s², EN 1990 A2.4.4.2.1 deck acceleration limit (direct_fastening deck)" in table
    assert "threshold 2: 4.50 m/s², given threshold" in table and "(13/16)" in table
    rail = _ok(_ttbi("stats", ids["sampled"], "--metric", RAIL, cwd=cwd))
    assert "mean (m/s²)" in rail and "P(> threshold 1)" not in rail  # no standard limit of a rail acceleration
    rows = list(csv.DictReader(io.StringIO(_ok(_ttbi("stats", ids["sampled"], "--metric", DECK, "--csv", cwd=cwd)))))
    assert len(rows) == 4 and "mean [m/s²]" in rows[0] and "p50 low [m/s²]" in rows[0]
    body = json.loads(_ok(_ttbi("stats", ids["sampled"], "--metric", DECK, "--json", "--percentiles", "10,90", cwd=cwd)))
    assert body["unit"] == "m/s²" and body["percentiles"] == [10.0, 90.0] and len(body["items"]) == 4
    assert set(body["items"][0]["summary"]["percentiles"]) == {"10", "90"}
    factors = _ok(_ttbi("stats", ids["sampled"], "--metric", DECK, "--of", "amplification", cwd=cwd))
    assert "amplification factors (-)" in factors and "1.25" in factors


def test_sensitivity_table_csv_and_json(store) -> None:
    cwd, ids = store
    table = _ok(_ttbi("sensitivity", ids["sobol"], "--metric", DECK, cwd=cwd))
    assert "first order S1 (-)" in table and "total ST (-)" in table
    assert table.index(MASS) < table.index("contact.vertical_stiffness")  # largest total first
    rows = list(csv.DictReader(io.StringIO(_ok(_ttbi("sensitivity", ids["sobol"], "--metric", DECK, "--csv", cwd=cwd)))))
    assert {(r["field"], r["index"]) for r in rows} == {
        (f, i) for f in (MASS, "contact.vertical_stiffness") for i in ("S1", "ST")
    }
    body = json.loads(_ok(_ttbi("sensitivity", ids["sobol"], "--metric", DECK, "--json", cwd=cwd)))
    assert body["analysis"] == "sobol" and body["items"][0]["sobol"]["base_samples"] == 32


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["stats", "plain", "--metric", DECK], "error: ID: study 'plain'"),
        (["sensitivity", "sampled", "--metric", DECK], "error: ID: study 'sampled-store' was drawn for statistics only"),
        (["stats", "sampled", "--metric", "wheel_force"], "error: --metric: unknown metric 'wheel_force'"),
        (["stats", "sampled", "--metric", DECK, "--percentiles", "5,150"], "error: --percentiles: 150 is outside 0..100"),
        (["stats", "sampled", "--metric", DECK, "--of", "peaks"], "error: --of: 'peaks' is not allowed"),
        (["stats", "sampled", "--metric", DECK, "--confidence", "1"], "error: --confidence: 1.0 is outside"),
    ],
)
def test_refusals_are_one_line_naming_the_option(store, args, says) -> None:
    cwd, ids = store
    args = [ids.get(a, a) for a in args]
    assert one_line_error(_ttbi(*args, cwd=cwd)).startswith(says)


def test_the_server_answers_the_same(store, processes) -> None:
    cwd, ids = store
    base = processes.api(
        {"TTBI_DATABASE_URL": f"sqlite:///{cwd / 'ttbi.db'}", "TTBI_EXECUTOR": "local", "TTBI_WORKERS": "1"}
    )
    for args in (
        ["stats", ids["sampled"], "--metric", DECK, "--threshold", "4.5"],
        ["stats", ids["sampled"], "--metric", DECK, "--json", "--percentiles", "5,50,95,99"],
        ["stats", ids["sampled"], "--metric", DECK, "--of", "amplification", "--csv"],
        ["stats", ids["sampled"], "--csv"],  # the study's governing metric
        ["sensitivity", ids["sobol"], "--metric", DECK],
        ["sensitivity", ids["sobol"], "--metric", DECK, "--json"],
    ):
        local = _ok(_ttbi(*args, cwd=cwd))
        assert _ok(_ttbi(*args, "--server", base, cwd=cwd)) == local, args
        assert _ok(_ttbi(*args, cwd=cwd, env={"TTBI_SERVER": base})) == local, args
    for args in (
        ["stats", ids["plain"], "--metric", DECK],
        ["stats", ids["sampled"], "--metric", "wheel_force"],
        ["stats", ids["sampled"], "--metric", DECK, "--percentiles", "5,150"],
        ["sensitivity", ids["sampled"], "--metric", DECK],
    ):
        local = one_line_error(_ttbi(*args, cwd=cwd))
        assert one_line_error(_ttbi(*args, "--server", base, cwd=cwd)) == local, args


def test_validate_shows_the_sampling_factor(tmp_path: Path) -> None:
    study = {**SAMPLED_STUDY, "sampling": {**SAMPLED_STUDY["sampling"], "samples": 4, "analysis": "sobol"}}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(study))
    out = _ok(_ttbi("validate", "study.yaml", cwd=tmp_path))
    assert "cases: 48 " in out
    assert (
        "sampling: 12 samples (Saltelli design: 4 base samples × (1 + 2)) per grid point × 4 grid points (saltelli "
        f"design, seed 3, analysis sobol) of {MASS}"
    ) in out
