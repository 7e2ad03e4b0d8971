"""Statistics of a 10 000-case sampled study on SQLite and PostgreSQL: prints JSON figures.

Run: .venv/bin/python benchmarks/stats_bench.py [--layouts 5x2x1000,50x2x100] [--repeats 7] [--no-postgres]
Target: GET /api/v1/studies/{id}/statistics of a 10 000-case sampled study answers in <= 200 ms (median of the
repeats after a first request, which also imports scipy.stats).

Each layout SxDxN is S speeds x D scenarios (1: intact; 2: intact and one defect, each defect case paired with its
twin baseline) x N samples of the car body mass (Latin hypercube), built by inserting the study, its cases (each
with a resolved model of the default bridge at its speed and mass, as stored by a run) and their peaks (the metrics
a default case computes) straight into a throw-away SQLite file and, when PostgreSQL answers at 127.0.0.1:5432, a
throw-away PostgreSQL database (dropped afterwards); no solver runs. Timed: the statistics of a deck acceleration
(with the deck type's limit) and of a rail acceleration's amplification factors, through service/study_statistics.py
and through the API in process (TestClient: routing, filters, serialisation); the query alone; with --sensitivity
also a 2 x 1024 Saltelli design of 3 fields (10 240 cases) through /sensitivity.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import socket
import statistics
import sys
import tempfile
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DECK = "bridge_deck_acceleration_en_span1"
RAIL = "rail_acceleration_vertical_left_A"
MASS = "train.vehicle.car_body_mass"
FIELDS = {
    MASS: {"distribution": "normal", "mean": 40e3, "std": 2e3},
    "contact.vertical_stiffness": {"distribution": "uniform", "low": 1e8, "high": 2e8},
    "bridge.damping_ratio": {"distribution": "uniform", "low": 0.01, "high": 0.03},
}
PG = os.environ.get("TTBI_BENCH_POSTGRES", "postgresql+psycopg://postgres@127.0.0.1:5432")
TARGET_MS = 200.0


class NoExecutor:
    """The API's executor, unused: nothing is run."""

    def submit(self, case_ids: list[str], urgent: bool = False, resent: bool = False) -> None:
        pass

    def backlog(self) -> int | None:
        return None

    def held_count(self) -> int | None:
        return None

    def held_case_ids(self) -> set[str] | None:
        return None

    def close(self) -> None:
        pass


def parse_layout(text: str) -> tuple[int, int, int]:
    speeds, scenarios, samples = (int(part) for part in text.lower().split("x"))
    if scenarios not in (1, 2) or speeds < 1 or samples < 1:
        raise argparse.ArgumentTypeError(f"layout {text!r}: SxDxN with D 1 or 2")
    return speeds, scenarios, samples


def definition_of(speeds: int, scenarios: int, samples: int, analysis: str = "none") -> dict:
    axes: dict = {"train.speed": [40.0 + 10.0 * i for i in range(speeds)]}
    if scenarios == 2:
        axes["unsupported_sleepers"] = {"intact": [], "A1": [{"x": 6.0}]}
    fields = FIELDS if analysis == "sobol" else {MASS: FIELDS[MASS]}
    return {
        "name": f"bench-{speeds}x{scenarios}x{samples}-{analysis}",
        "base": {"train": {"cars": 1}},
        "axes": axes,
        "sampling": {"samples": samples, "seed": 1, "analysis": analysis, "distributions": fields},
    }


def fill(url: str, study: dict) -> tuple[str, int, float]:
    """Insert the study, its cases and their peaks; returns (study id, cases, seconds)."""
    import numpy as np
    from sqlalchemy import insert

    from service.db.models import Case, Peak, Study
    from service.db.session import make_engine
    from service.sampling import SAMPLE_LABEL, draw
    from service.study import StudyDefinition, label_of, set_path
    from solver import Model
    from solver.registry import metric_names

    started = time.perf_counter()
    definition = StudyDefinition.model_validate(study)
    rows = draw(definition.sampling)
    models = {
        defect: Model.model_validate({"train": {"cars": 1}, "unsupported_sleepers": sleepers})
        for defect, sleepers in (("intact", []), ("A1", [{"x": 6.0}]))
    }
    dumped = {defect: model.model_dump(mode="json") for defect, model in models.items()}
    names = {defect: metric_names(model) for defect, model in models.items()}
    defects = list(study["axes"].get("unsupported_sleepers") or {"intact": []})
    rng = np.random.default_rng(7)
    now = datetime.now(UTC)
    study_id = uuid.uuid4().hex
    cases, peaks = [], []
    twins: dict[tuple[float, int], str] = {}
    for speed in study["axes"]["train.speed"]:
        for defect in defects:
            for index, row in enumerate(rows):
                case_id = uuid.uuid4().hex
                model = copy.deepcopy(dumped[defect])
                model["train"]["speed"] = speed
                for path, value in row.items():
                    set_path(model, path, value)
                params = {
                    "train.speed": label_of(speed),
                    SAMPLE_LABEL: str(index),
                    **{path: label_of(value) for path, value in row.items()},
                }
                if len(defects) > 1:
                    params["unsupported_sleepers"] = defect
                baseline = defect == "intact"
                if baseline:
                    twins[(speed, index)] = case_id
                cases.append(
                    {
                        "id": case_id,
                        "study_id": study_id,
                        "position": len(cases),
                        "params": params,
                        "model": model,
                        "model_hash": uuid.uuid4().hex,
                        "speed": speed,
                        "defect": defect,
                        "seed": 0,
                        "is_baseline": baseline,
                        "added_baseline": False,
                        "baseline_case_id": None if baseline else twins[(speed, index)],
                        "result_case_id": case_id,
                        "state": "succeeded",
                        "deliveries": 1,
                        "progress": 1.0,
                        "started_at": now,
                        "finished_at": now,
                        "wall_time": 5.0,
                        "meta": {},
                    }
                )
                scale = (row[MASS] / 40e3) * (speed / 50.0) * (1.25 if not baseline else 1.0)
                values = rng.uniform(0.5, 2.0, len(names[defect])) * scale
                for name, value in zip(names[defect], values, strict=True):
                    peaks.append(
                        {"case_id": case_id, "metric": name, "value": 3.5 * scale if name == DECK else float(value)}
                    )
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(
            insert(Study),
            [
                {
                    "id": study_id,
                    "name": study["name"],
                    "description": "",
                    "definition": definition.model_dump(mode="json"),
                    "state": "succeeded",
                    "cancel_requested": False,
                    "created_at": now,
                    "started_at": now,
                    "finished_at": now,
                    "event_seq": 1,
                }
            ],
        )
        for chunk in range(0, len(cases), 2000):
            conn.execute(insert(Case), cases[chunk : chunk + 2000])
        for chunk in range(0, len(peaks), 20000):
            conn.execute(insert(Peak), peaks[chunk : chunk + 20000])
    if engine.dialect.name == "postgresql":
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.exec_driver_sql("ANALYZE")  # as autovacuum would soon after a bulk load
    engine.dispose()
    return study_id, len(cases), time.perf_counter() - started


def timed(call, repeats: int) -> dict:
    """The first call's wall time (cold: imports, caches) and the median and largest wall time of `repeats` more,
    with the median CPU time of this process (the API runs in it too): on a shared machine the CPU time is what the
    request costs, the wall time what it waited as well. ms."""
    started = time.perf_counter()
    call()
    first = time.perf_counter() - started
    times, cpu = [], []
    for _ in range(repeats):
        started, started_cpu = time.perf_counter(), time.process_time()
        call()
        times.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
    return {
        "first_ms": round(1e3 * first, 1),
        "median_ms": round(1e3 * statistics.median(times), 1),
        "max_ms": round(1e3 * max(times), 1),
        "cpu_median_ms": round(1e3 * statistics.median(cpu), 1),
    }


def measure(url: str, study_id: str, repeats: int, sensitivity: bool = False) -> dict:
    import gc

    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.config import Settings
    from service.db.models import Study
    from service.db.queries import sampled_values
    from service.db.session import session_scope
    from service.study_statistics import grid_labels, study_sensitivity, study_statistics

    # As a server process does once it has started (service/api/app.py: _freeze_startup_objects): what exists now
    # (imports, the filled store's leftovers) is not scanned by every full collection a request triggers.
    gc.collect()
    gc.freeze()
    out: dict = {}
    requests = (
        [("sensitivity_peak", "sensitivity", DECK, "peak")]
        if sensitivity
        else [
            ("statistics_peak", "statistics", DECK, "peak"),
            ("statistics_amplification", "statistics", RAIL, "amplification"),
        ]
    )
    with TestClient(create_app(Settings(database_url=url, executor="local"), NoExecutor())) as client:
        for name, route, metric, of in requests:
            function = study_sensitivity if route == "sensitivity" else study_statistics

            def direct(function=function, metric=metric, of=of) -> dict:
                with session_scope(url) as session:
                    return function(session, session.get(Study, study_id), metric, of)

            def query(metric=metric, of=of) -> list:
                with session_scope(url) as session:
                    return sampled_values(session, study_id, metric, of, grid_labels(session.get(Study, study_id)))

            def api(route=route, metric=metric, of=of, fmt="json") -> None:
                r = client.get(f"/api/v1/studies/{study_id}/{route}", params={"metric": metric, "of": of, "format": fmt})
                assert r.status_code == 200, r.text

            body = direct()
            out[name] = {
                "grid_points": len(body["items"]),
                "values": len(query()),
                "interval_method": sorted({(i.get("summary") or {}).get("interval_method", "-") for i in body["items"]}),
                "query": timed(query, repeats),
                "function": timed(direct, repeats),
                "api_json": timed(api, repeats),
                "api_csv": timed(lambda api=api: api(fmt="csv"), repeats),
            }
    return out


def postgres_reachable() -> bool:
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex(("127.0.0.1", 5432)) == 0


def run_on(url: str, layouts: list[tuple[int, int, int]], repeats: int, sensitivity: bool) -> dict:
    import migrations

    migrations.upgrade(url)
    out = {}
    for layout in layouts:
        study_id, cases, seconds = fill(url, definition_of(*layout))
        key = "x".join(str(n) for n in layout)
        out[key] = {"cases": cases, "fill_seconds": round(seconds, 1), **measure(url, study_id, repeats)}
    if sensitivity:
        study_id, cases, seconds = fill(url, definition_of(2, 1, 1024, "sobol"))
        out["sobol_2x1x1024"] = {
            "cases": cases,
            "fill_seconds": round(seconds, 1),
            **measure(url, study_id, repeats, sensitivity=True),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--layouts",
        default="5x2x1000,50x2x100",
        help="comma-separated SxDxN: speeds x scenarios (1 or 2) x samples (default: 5x2x1000,50x2x100, 10 000 cases each)",
    )
    parser.add_argument("--repeats", type=int, default=7, help="timed requests after the first (default 7)")
    parser.add_argument("--no-postgres", action="store_true", help="SQLite only")
    parser.add_argument(
        "--sensitivity",
        action="store_true",
        help="also /sensitivity of a 2 x 1024-sample Saltelli design of 3 fields (10 240 cases)",
    )
    args = parser.parse_args()
    layouts = [parse_layout(text) for text in args.layouts.split(",")]
    out: dict = {
        "target_ms": TARGET_MS,
        "layouts": args.layouts,
        "repeats": args.repeats,
        "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(),
    }
    with tempfile.TemporaryDirectory(prefix="ttbi-stats-bench-") as directory:
        out["sqlite"] = run_on(f"sqlite:///{Path(directory) / 'ttbi.db'}", layouts, args.repeats, args.sensitivity)
    if not args.no_postgres and postgres_reachable():
        import psycopg

        from service.db.session import session_factory

        name = f"ttbi_stats_bench_{os.getpid()}"
        admin = PG.replace("postgresql+psycopg", "postgresql") + "/postgres"
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
            conn.execute(f'CREATE DATABASE "{name}"')
        try:
            out["postgresql"] = run_on(f"{PG}/{name}", layouts, args.repeats, args.sensitivity)
        finally:
            session_factory.cache_clear()
            with psycopg.connect(admin, autocommit=True) as conn:
                conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
    else:
        out["postgresql"] = "not measured (--no-postgres, or nothing answers at 127.0.0.1:5432)"
    medians = [
        request["api_json"]["median_ms"]
        for backend in ("sqlite", "postgresql")
        if isinstance(out[backend], dict)
        for layout, found in out[backend].items()
        if not layout.startswith("sobol")
        for request in found.values()
        if isinstance(request, dict)
    ]
    out["targets_met"] = {"statistics_api_median_le_200ms": bool(medians) and max(medians) <= TARGET_MS}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
