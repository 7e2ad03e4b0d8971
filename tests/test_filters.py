"""A filter value that matches nothing that could exist is an error listing the valid values (API: a 422 problem
naming the field; CLI: one line), never an empty answer that reads as "no cases"."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from service.db.models import CASE_STATES, Series
from service.db.queries import encode_series
from service.db.session import session_scope

from .conftest import SMALL_STUDY
from .test_service_api import _fake_results, client  # noqa: F401 - the fixture

ROOT = Path(__file__).resolve().parents[1]
METRIC = "rail_acceleration_vertical_left_A"


def _invalid(response, field: str) -> dict:
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["errors"][0]["field"] == field, body
    return body


def test_unknown_state_axis_label_and_defect_are_422_listing_the_valid_ones(client) -> None:  # noqa: F811
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    cases = f"/api/v1/studies/{study_id}/cases"
    body = _invalid(client.get(cases, params={"state": "fialed"}), "state")
    assert body["valid"] == list(CASE_STATES) and "'fialed' (did you mean 'failed'?)" in body["detail"]
    body = _invalid(client.get(cases, params={"param.train.sped": "20"}), "param.train.sped")
    assert body["valid"] == ["train.speed", "unsupported_sleepers"]
    assert body["detail"] == ("param.train.sped: unknown axis 'train.sped' (did you mean 'train.speed'?); allowed: "
                              "train.speed, unsupported_sleepers")
    body = _invalid(client.get(cases, params={"param.train.speed": "40,45"}), "param.train.speed")
    assert body["valid"] == ["40", "60", "80", "100"] and "'45'" in body["detail"] and "'40'" not in body["detail"]
    body = _invalid(client.get(cases, params={"min.train.sped": "20"}), "min.train.sped")
    body = _invalid(client.get(cases, params={"min.unsupported_sleepers": "1"}), "min.unsupported_sleepers")
    assert "not numbers" in body["detail"] and "param.unsupported_sleepers=a,b" in body["detail"]
    body = _invalid(client.get(cases, params={"defect": "A2_both,A3"}), "defect")
    assert set(body["valid"]) == {"A2_both", "B1_left", "intact"}
    # The same filters on the amplification table and on the peaks, of one study or across studies.
    _invalid(client.get(f"/api/v1/studies/{study_id}/amplification", params={"metric": METRIC,
                                                                            "param.train.sped": "20"}),
             "param.train.sped")
    _invalid(client.get("/api/v1/results", params={"study_id": study_id, "param.train.speed": "45"}),
             "param.train.speed")
    body = _invalid(client.get("/api/v1/results", params={"param.train.sped": "20"}), "param.train.sped")
    assert "train.speed" in body["valid"]
    # Valid filters answer as before.
    assert len(client.get(cases, params={"param.train.speed": "40,60", "state": "queued"}).json()["items"]) == 6
    assert client.get(cases, params={"min.train.speed": "50", "defect": "intact"}).status_code == 200


def test_unknown_channel_is_422_listing_the_stored_ones(client) -> None:  # noqa: F811
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    case_id = client.get(f"/api/v1/studies/{study_id}/cases").json()["items"][0]["id"]
    # Before a result: the channels its model yields.
    body = _invalid(client.get(f"/api/v1/cases/{case_id}/series", params={"channels": "foo"}), "channels")
    assert "time" in body["valid"] and METRIC in body["valid"]
    _fake_results(client.url, study_id)
    with session_scope(client.url) as session:
        session.add(Series(case_id=case_id, channel=METRIC, points=3, data=encode_series([0.0, 0.5, 0.25])))
    body = _invalid(client.get(f"/api/v1/cases/{case_id}/series", params={"channels": "foo"}), "channels")
    assert body["valid"] == sorted(["time", METRIC])
    assert body["detail"].startswith("channels: unknown channel 'foo'; allowed: ")
    series = client.get(f"/api/v1/cases/{case_id}/series", params={"channels": METRIC}).json()["series"]
    assert series[METRIC] == [0.0, 0.5, 0.25] and series["time"] == [0.0, 1.0, 2.0]


def test_cli_unknown_state_is_one_line_listing_the_states(tmp_path: Path) -> None:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    done = subprocess.run([sys.executable, "-m", "service.cli", "cases", "abcdef01", "--state", "fialed"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          env={**environment, "PYTHONPATH": str(ROOT), "COLUMNS": "200"})
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip() == ("error: --state: unknown state 'fialed' (did you mean 'failed'?); allowed: "
                                   "queued, running, succeeded, failed, cancelled, reused")
