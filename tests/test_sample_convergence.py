"""Enough samples? The estimates of a sampled study from its first n samples (GET /studies/{id}/convergence, `ttbi
stats --convergence`, the convergence figure), each step what a study of n samples gives; and more samples of a
study (POST /studies/{id}/extend, `ttbi extend`), whose first rows are the study's own and are reused."""

from __future__ import annotations

import csv
import io
import json

import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from service.api.app import create_app
from service.api.schemas import StudyConvergence
from service.auth import create_token
from service.cli import app as cli_app
from service.config import Settings
from service.db.session import session_scope

from .sampled import DECK, MASS, SAMPLED_STUDY, store_sampled_study, value
from .test_service_api import NoExecutor

STIFFNESS = "contact.vertical_stiffness"


def _sampled(name: str, samples: int, design: str | None = "sobol", **sampling) -> dict:
    section = {**SAMPLED_STUDY["sampling"], "samples": samples, **sampling}
    if design is not None:
        section["design"] = design
    return {**SAMPLED_STUDY, "name": name, "sampling": section}


SOBOL_ANALYSIS = {
    "name": "indices",
    "base": SAMPLED_STUDY["base"],
    "axes": {"train.speed": [40]},
    "sampling": {
        "samples": 16,
        "analysis": "sobol",
        "distributions": {
            MASS: {"distribution": "normal", "mean": 40e3, "std": 2e3},
            STIFFNESS: {"distribution": "uniform", "low": 1e8, "high": 2e8},
        },
    },
}


def _indices_peaks(model: dict) -> dict[str, float]:
    return {DECK: 1e-3 * value(model, MASS) + 3e-8 * value(model, STIFFNESS)}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    folder = tmp_path_factory.mktemp("convergence")
    url = f"sqlite:///{folder / 'ttbi.db'}"
    ids = {
        "sixteen": store_sampled_study(url, _sampled("sixteen", 16), owner="alice"),
        "eight": store_sampled_study(url, _sampled("eight", 8), owner="alice"),
        "hypercube": store_sampled_study(url, _sampled("hypercube", 8, design=None), owner="alice"),
        "halton": store_sampled_study(url, _sampled("halton", 6, design="halton"), owner="alice"),
        "indices": store_sampled_study(url, SOBOL_ANALYSIS, _indices_peaks, owner="alice"),
        "plain": store_sampled_study(url, {k: v for k, v in SAMPLED_STUDY.items() if k != "sampling"} | {"name": "plain"},
                                     owner="alice"),
    }
    with session_scope(url) as session:
        tokens = {name: create_token(session, name) for name in ("alice", "bob")}
    settings = Settings(database_url=url, executor="local", auth_required=True)
    with TestClient(create_app(settings, NoExecutor())) as c:
        c.headers["Authorization"] = f"Bearer {tokens['alice']}"
        c.ids, c.url, c.database = ids, url, str(folder / "ttbi.db")
        c.bob = {"Authorization": f"Bearer {tokens['bob']}"}
        yield c


def _get(client, study: str, route: str, **params) -> dict:
    response = client.get(f"/api/v1/studies/{client.ids[study]}/{route}", params={"metric": DECK, **params})
    assert response.status_code == 200, response.text
    return response.json()


def test_each_step_is_what_a_study_of_that_many_samples_gives(client) -> None:
    """The first 8 samples of a 16-sample Sobol' design are the 8-sample design of the same seed: the step n = 8 is
    that study's statistics, and the last step the study's own."""
    body = _get(client, "sixteen", "convergence", threshold="4.5")
    assert (body["counts"], body["count_of"], body["analysis"], body["extends_by_prefix"]) == ([4, 8, 16], "samples",
                                                                                              "none", True)
    full = _get(client, "sixteen", "statistics", threshold="4.5")["items"]
    eight = _get(client, "eight", "statistics", threshold="4.5")["items"]
    assert len(body["items"]) == len(full) == len(eight) == 4
    for item, whole, half in zip(body["items"], full, eight, strict=True):
        assert item["grid_point"] == whole["grid_point"] == half["grid_point"]
        by_n = {step["samples"]: step for step in item["steps"]}
        assert [step["values"] for step in item["steps"]] == [4, 8, 16]
        for step, statistics in ((by_n[16], whole), (by_n[8], half)):
            assert step["summary"] == statistics["summary"]
            assert step["exceedances"] == statistics["exceedances"]
        assert by_n[4]["summary"]["std"]["low"] < by_n[4]["summary"]["std"]["value"]  # 4 samples: an interval


def test_the_indices_settle_towards_the_studys_own(client) -> None:
    body = _get(client, "indices", "convergence")
    assert (body["counts"], body["count_of"], body["analysis"]) == ([4, 8, 16], "base samples", "sobol")
    (item,) = body["items"]
    assert [step["design_rows"] for step in item["steps"]] == [16, 32, 64]  # n × (2 fields + 2)
    assert [step["sobol"]["base_samples"] for step in item["steps"]] == [4, 8, 16]
    (own,) = _get(client, "indices", "sensitivity")["items"]
    assert item["steps"][-1]["sobol"] == own["sobol"]
    # The Saltelli design's A and B rows are samples of the distributions: 2 per base sample.
    assert [step["values"] for step in item["steps"]] == [8, 16, 32]


def test_the_body_is_its_model_and_the_csv_its_numbers(client) -> None:
    for study in ("sixteen", "indices", "hypercube"):
        body = _get(client, study, "convergence")
        assert StudyConvergence.model_validate(body).model_dump(mode="json") == body, study
    assert _get(client, "hypercube", "convergence")["extends_by_prefix"] is False
    body = _get(client, "indices", "convergence")
    rows = list(csv.DictReader(io.StringIO(
        client.get(f"/api/v1/studies/{client.ids['indices']}/convergence", params={"metric": DECK, "format": "csv"}).text
    )))
    total = [r for r in rows if r["estimate"] == "ST" and r["field"] == MASS]
    assert [int(r["n (base samples)"]) for r in total] == [4, 8, 16]
    steps = body["items"][0]["steps"]
    assert [float(r["value"]) for r in total] == [s["sobol"]["total"][MASS]["value"] for s in steps]
    means = [r for r in rows if r["estimate"] == "mean"]
    assert [float(r["value"]) for r in means] == [s["summary"]["mean"]["value"] for s in steps]
    assert {r["unit"] for r in means} == {"m/s²"}
    schema = client.get("/openapi.json").json()["paths"]["/api/v1/studies/{study_id}/convergence"]["get"]
    assert schema["responses"]["200"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/StudyConvergence"
    }


@pytest.mark.parametrize(("study", "params", "field", "says"), [
    ("plain", {}, "study_id", "not sampled"),
    ("sixteen", {"metric": "wheel_force"}, "metric", "unknown metric 'wheel_force'"),
    ("sixteen", {"percentiles": "5,150"}, "percentiles", "150"),
])
def test_convergence_refusals_name_the_parameter(client, study, params, field, says) -> None:
    r = client.get(f"/api/v1/studies/{client.ids[study]}/convergence", params={"metric": DECK, **params})
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == field and says in r.json()["errors"][0]["message"], r.json()


def _cases(client, study_id: str) -> dict:
    return client.get(f"/api/v1/studies/{study_id}").json()["counts"]


@pytest.mark.parametrize(("study", "samples", "kept"), [
    ("sixteen", 32, 16 * 4),  # 4 grid points
    ("halton", 9, 6 * 4),
    ("indices", 32, 16 * 4),  # Saltelli: 16 base samples × (2 + 2) rows
])
def test_more_samples_reuse_every_case_the_study_has(client, study, samples, kept) -> None:
    r = client.post(f"/api/v1/studies/{client.ids[study]}/extend", json={"samples": samples})
    assert r.status_code == 202, r.text
    assert r.headers["Location"] == f"/api/v1/studies/{r.json()['id']}"
    grown = client.get(f"/api/v1/studies/{r.json()['id']}").json()
    assert grown["definition"]["sampling"]["samples"] == samples
    counts = grown["counts"]
    assert counts["reused"] == kept and counts["queued"] == sum(counts.values()) - kept > 0, counts


@pytest.mark.parametrize(("study", "body", "says"), [
    ("hypercube", {"samples": 16}, "Latin hypercube"),
    ("sixteen", {"samples": 16}, "more than the study's 16 samples"),
    ("sixteen", {"samples": "32"}, "valid integer"),
    ("sixteen", {"samples": True}, "valid integer"),
    ("sixteen", {"samples": 32.5}, "valid integer"),
    ("sixteen", {"samples": 32, "seed": 1}, "Extra inputs"),
    ("sixteen", {"samples": 24}, "power of 2"),
    ("plain", {"samples": 32}, "not sampled"),
])
def test_more_samples_refusals_are_422_naming_samples(client, study, body, says) -> None:
    before = client.get("/api/v1/studies", params={"limit": 200}).json()["items"]
    r = client.post(f"/api/v1/studies/{client.ids[study]}/extend", json=body)
    assert r.status_code == 422, r.text
    error = r.json()["errors"][0]
    assert error["field"] in ("samples", "seed", "sampling.samples") and says in error["message"], error
    assert client.get("/api/v1/studies", params={"limit": 200}).json()["items"] == before  # nothing stored


def test_another_owners_study_has_no_convergence_and_no_more_samples(client) -> None:
    study = client.ids["sixteen"]
    assert client.get(f"/api/v1/studies/{study}/convergence", params={"metric": DECK}, headers=client.bob).status_code == 404
    assert client.post(f"/api/v1/studies/{study}/extend", json={"samples": 32}, headers=client.bob).status_code == 404


def test_the_cli_shows_the_same_numbers(client) -> None:
    database = ["--database", client.database]
    runner = CliRunner()
    done = runner.invoke(cli_app, ["stats", client.ids["indices"], "--metric", DECK, "--convergence", "--csv", *database])
    assert done.exit_code == 0, done.output
    api = client.get(f"/api/v1/studies/{client.ids['indices']}/convergence", params={"metric": DECK, "format": "csv"})
    assert done.output == api.text  # one exporter: the same bytes
    done = runner.invoke(cli_app, ["stats", client.ids["sixteen"], "--metric", DECK, "--convergence", "--json", *database])
    assert json.loads(done.output)["counts"] == [4, 8, 16]
    table = runner.invoke(cli_app, ["stats", client.ids["hypercube"], "--metric", DECK, "--convergence", *database],
                          env={"COLUMNS": "200"})
    assert table.exit_code == 0 and "mean (m/s²)" in table.output and "from the first n" in table.output
    assert "Latin hypercube" in table.output  # its prefixes are not hypercubes, and it cannot grow by rows
    refused = runner.invoke(cli_app, ["extend", client.ids["hypercube"], "--samples", "16", *database])
    assert refused.exit_code == 2 and "--samples: the study's design is a Latin hypercube" in refused.output
    figure = runner.invoke(cli_app, ["plot", client.ids["sixteen"], "convergence", "--metric", DECK, "-o",
                                     f"{client.database}.png", *database])
    assert figure.exit_code == 0, figure.output


@pytest.mark.slow
def test_more_samples_here_run_only_the_added_cases(tmp_path) -> None:
    """`ttbi extend` on the local store: the new study reuses the two stored samples and computes the third."""
    database = tmp_path / "ttbi.db"
    study = {**_sampled("local", 2, design="halton"), "axes": {"train.speed": [40]}}
    study_id = store_sampled_study(f"sqlite:///{database}", study)
    done = CliRunner().invoke(cli_app, ["extend", study_id[:8], "--samples", "3", "--workers", "1",
                                        "--database", str(database)], env={"COLUMNS": "200"})
    assert done.exit_code == 0, done.output
    assert "1 case(s) to run, 2 reused" in done.output and "succeeded" in done.output, done.output
    listed = CliRunner().invoke(cli_app, ["studies", "--json", "--database", str(database)])
    assert sorted(s["total"] for s in json.loads(listed.output)) == [2, 3]
