"""/metrics (Prometheus text format), X-Request-ID in and out, JSON log lines carrying request and case ids."""

from __future__ import annotations

import io
import json
import logging
import subprocess
import sys
import time

from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

import migrations
from service.api.app import create_app
from service.config import Settings
from service.observability import case_context, configure_logging, request_id

from .conftest import ROOT

STUDY = {
    "name": "metrics",
    "base": {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0, "elements_per_sleeper_bay": 1},
             "solver": {"time_step": 1e-3}},
    "axes": {"train.speed": [100], "unsupported_sleepers": {"A1_both": [{"x": 6.0}]}},
}  # one defect case and its intact baseline


def _samples(text: str) -> dict[tuple[str, tuple], float]:
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(text) for s in family.samples}


def test_metrics_count_cases_by_state_and_time_cases_run_by_the_local_pool(sqlite_url) -> None:
    # In a fresh interpreter, as in an API process: prometheus-client chooses its (multiprocess) mode when it is first
    # imported, and the many apps earlier tests created in this pytest process share its global registry.
    done = subprocess.run([sys.executable, "-c", f"from tests.test_deploy_observability import _metrics_scenario; "
                           f"_metrics_scenario({sqlite_url!r})"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


def _metrics_scenario(sqlite_url: str) -> None:
    migrations.upgrade(sqlite_url)
    settings = Settings(database_url=sqlite_url, executor="local", workers=1)
    with TestClient(create_app(settings)) as client:
        before = _samples(client.get("/metrics").text)
        assert before[("ttbi_store_up", ())] == 1
        assert before[("ttbi_cases", (("state", "queued"),))] == 0
        study = client.post("/api/v1/studies", json=STUDY, headers={"X-Request-ID": "req-42"})
        assert study.status_code == 202 and study.headers["x-request-id"] == "req-42"
        deadline = time.time() + 120
        while client.get(f"/api/v1/studies/{study.json()['id']}").json()["state"] != "succeeded":
            assert time.time() < deadline, "the study did not finish"
            time.sleep(0.2)
        response = client.get("/metrics")
    assert response.headers["content-type"].startswith("text/plain")
    after = _samples(response.text)
    assert after[("ttbi_cases", (("state", "succeeded"),))] == 2
    assert after[("ttbi_studies", (("state", "succeeded"),))] == 1
    assert after[("ttbi_queue_depth", ())] == 0
    # Observed in the pool's own processes, added up from their metric files (this pytest process may have run
    # other cases before: compare with the figures before the study).
    succeeded = ("ttbi_case_duration_seconds_count", (("state", "succeeded"),))
    duration_sum = ("ttbi_case_duration_seconds_sum", (("state", "succeeded"),))
    solver_count, solver_sum = ("ttbi_case_solver_seconds_count", ()), ("ttbi_case_solver_seconds_sum", ())
    delta = {k: after[k] - before.get(k, 0) for k in (succeeded, duration_sum, solver_count, solver_sum)}
    assert delta[succeeded] == 2 and delta[solver_count] == 2
    assert 0 < delta[solver_sum] <= delta[duration_sum]
    # Counters of the fleet: each case claimed once; every reason's series exists from the start.
    deliveries = ("ttbi_case_deliveries_total", ())
    assert after[deliveries] - before.get(deliveries, 0) == 2
    for name, reasons in (("ttbi_cases_failed_total", ("error", "time_limit", "hard_time_limit", "gave_up")),
                          ("ttbi_reaped_cases_total", ("stale_heartbeat", "process_gone")),
                          ("ttbi_lost_messages_total", ("lost", "unsent"))):
        for reason in reasons:
            assert after[(name, (("reason", reason),))] == 0, (name, reason)
    created = ("ttbi_http_request_duration_seconds_count",
               (("method", "POST"), ("route", "/api/v1/studies"), ("status", "202")))
    assert after[created] - before.get(created, 0) == 1
    # Per route template, not per raw path: one series for every study id.
    assert any(k[0] == "ttbi_http_request_duration_seconds_count" and ("route", "/api/v1/studies/{study_id}") in k[1]
               for k in after)


def test_request_id_is_made_when_missing_or_unsafe(sqlite_url) -> None:
    migrations.upgrade(sqlite_url)
    with TestClient(create_app(Settings(database_url=sqlite_url, executor="local", workers=1))) as client:
        made = client.get("/healthz").headers["x-request-id"]
        assert len(made) == 32 and made.isalnum()
        unsafe = client.get("/healthz", headers={"X-Request-ID": "a b\nforged log line"}).headers["x-request-id"]
        assert unsafe != "a b\nforged log line" and len(unsafe) == 32
        assert client.get("/nowhere", headers={"X-Request-ID": "r-404"}).headers["x-request-id"] == "r-404"


def test_json_log_lines_carry_request_and_case_ids() -> None:
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    logger = logging.getLogger("ttbi.test.json")
    logger.addHandler(handler)
    logger.propagate = False
    logger.setLevel(logging.INFO)
    try:
        configure_logging("json", loggers=("ttbi.test.json",))
        token = request_id.set("req-7")
        logger.info("outside a case")
        request_id.reset(token)
        with case_context("case-1", "req-8"):
            logger.warning("case %s failed: %s", "case-1", "boom")
        logger.info("no ids")
    finally:
        logger.removeHandler(handler)
    first, second, third = (json.loads(line) for line in stream.getvalue().splitlines())
    assert first["request_id"] == "req-7" and first["case_id"] is None and first["message"] == "outside a case"
    assert second == {**second, "request_id": "req-8", "case_id": "case-1", "level": "WARNING",
                      "logger": "ttbi.test.json", "message": "case case-1 failed: boom"}
    assert "time" in second and "pid" in second
    assert third["request_id"] is None and third["case_id"] is None
