"""Service benchmark with real processes (uvicorn, a Celery worker, Redis, PostgreSQL): prints JSON figures.

Run: .venv/bin/python benchmarks/service_bench.py [--quick]
Targets: scheduling overhead per case (submit to stored result, minus solver time) <= 50 ms median;
a 200-case study keeps both cores >= 90 % busy with solver work; GET /studies/{id} and /amplification on a store
holding 100 000 cases <= 100 ms median. Uses a throw-away database on the local PostgreSQL and Redis db 14.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import uuid
from datetime import UTC, datetime

import httpx
from _harness import deployment, percentile  # noqa: E402 - benchmarks/ is on sys.path when run as a script
from sqlalchemy import insert, select

from service.config import available_cpus  # noqa: E402
from service.db.models import Case, Peak, Study  # noqa: E402
from service.db.session import make_engine, session_scope  # noqa: E402

# A tiny case (one moving force over a 25 m beam, 0.33 s of travel): its solver time is a few ms, so what is
# measured is the path submit -> API -> Redis -> worker -> PostgreSQL -> done.
TINY = {"bridge": {"spans": [25.0], "element_length": 1.0}, "track": None,
        "train": {"cars": 1, "vehicle": {"kind": "moving_force", "length": 1.0, "axle_positions": [0.0],
                                         "axle_loads": [1.0e5]}}}
# A short real case for the core-usage run: one ICE3 car, short lead-in/out.
SHORT = {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0}, "output": {"keep_series": False}}


def wait_done(client: httpx.Client, study_id: str, timeout: float) -> dict:
    deadline = time.time() + timeout
    while time.time() < deadline:
        body = client.get(f"/api/v1/studies/{study_id}").json()
        if body["state"] in ("succeeded", "failed", "cancelled"):
            return body
        time.sleep(0.005)
    raise TimeoutError(f"study {study_id} did not finish in {timeout} s")


def scheduling_overhead(client: httpx.Client, url: str, repeats: int) -> dict:
    overheads, solver = [], []
    for i in range(repeats + 2):
        base = {**TINY, "train": {**TINY["train"], "speed": 60.0 + 0.013 * i + 1e-6 * (os.getpid() % 1000)}}
        started = datetime.now(UTC)
        r = client.post("/api/v1/studies", json={"name": f"overhead-{i}", "base": base, "force": True})
        study_id = r.json()["id"]
        wait_done(client, study_id, 60)
        with session_scope(url) as session:
            finished, wall = session.execute(select(Case.finished_at, Case.wall_time)
                                             .where(Case.study_id == study_id)).one()
        if i >= 2:  # the first two warm up the worker's imports and connections
            overheads.append((finished - started).total_seconds() - wall)
            solver.append(wall)
    return {"cases": repeats, "median_ms": round(1e3 * statistics.median(overheads), 1),
            "p90_ms": round(1e3 * percentile(overheads, 0.9), 1),
            "median_solver_ms": round(1e3 * statistics.median(solver), 1), "target_ms": 50}


def core_usage(client: httpx.Client, url: str, cases: int, cores: int) -> dict:
    speeds = [60.0 + 40.0 * i / (cases - 1) for i in range(cases)]
    r = client.post("/api/v1/studies", json={"name": "cores", "base": SHORT, "axes": {"train.speed": speeds},
                                             "force": True})
    study_id = r.json()["id"]
    wait_done(client, study_id, 3600)
    with session_scope(url) as session:
        rows = session.execute(select(Case.started_at, Case.finished_at, Case.wall_time)
                               .where(Case.study_id == study_id)).all()
    first = min(r[0] for r in rows)
    last = max(r[1] for r in rows)
    span = (last - first).total_seconds()
    busy = sum(r[2] for r in rows) / (span * cores)
    return {"cases": len(rows), "elapsed_s": round(span, 2), "solver_seconds": round(sum(r[2] for r in rows), 2),
            "cores": cores, "solver_busy_fraction": round(busy, 3), "target": 0.9}


def fill_store(url: str, studies: int, per_study: int) -> str:
    """Bulk-insert `studies` x `per_study` succeeded cases (half defects with baselines) with two peaks each."""
    engine = make_engine(url)
    now = datetime.now(UTC)
    target = None
    with engine.begin() as conn:
        for s in range(studies):
            study_id = uuid.uuid4().hex
            target = target or study_id
            conn.execute(insert(Study), [{"id": study_id, "name": f"filler-{s}", "description": "",
                                          "definition": {"name": f"filler-{s}"}, "state": "succeeded",
                                          "cancel_requested": False, "created_at": now, "started_at": now,
                                          "finished_at": now, "event_seq": 1}])
            cases, peaks = [], []
            baselines = per_study // 2
            base_ids = [uuid.uuid4().hex for _ in range(baselines)]
            for j in range(per_study):
                case_id = base_ids[j] if j < baselines else uuid.uuid4().hex
                speed = 20.0 + (j % baselines)
                defect = "intact" if j < baselines else f"D{j // baselines}"
                cases.append({"id": case_id, "study_id": study_id, "position": j,
                              "params": {"train.speed": f"{speed:g}", "unsupported_sleepers": defect}, "model": {},
                              "model_hash": uuid.uuid4().hex, "speed": speed, "defect": defect, "seed": 0,
                              "is_baseline": j < baselines, "added_baseline": False,
                              "baseline_case_id": None if j < baselines else base_ids[j % baselines],
                              "result_case_id": case_id, "state": "succeeded", "deliveries": 1, "progress": 1.0,
                              "started_at": now, "finished_at": now, "wall_time": 1.0})
                for metric, value in (("rail_acceleration_vertical_left_A", 10.0 + j % 7),
                                      ("bridge_acceleration_vertical_span1", 0.5 + j % 5)):
                    peaks.append({"case_id": case_id, "metric": metric, "value": value})
            conn.execute(insert(Case), cases)
            conn.execute(insert(Peak), peaks)
    engine.dispose()
    return target


def query_latency(client: httpx.Client, study_id: str, repeats: int) -> dict:
    out = {}
    for name, path, params in (
        ("get_study", f"/api/v1/studies/{study_id}", None),
        ("amplification", f"/api/v1/studies/{study_id}/amplification", {"metric": "rail_acceleration_vertical_left_A"}),
    ):
        times = []
        for _ in range(repeats + 3):
            t0 = time.perf_counter()
            r = client.get(path, params=params)
            times.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
        times = times[3:]
        out[name] = {"median_ms": round(1e3 * statistics.median(times), 1),
                     "p90_ms": round(1e3 * percentile(times, 0.9), 1), "target_ms": 100}
    out["amplification"]["rows"] = len(r.json()["items"])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer cases and a store of 10 000 instead of 100 000")
    quick = parser.parse_args().quick
    cores = available_cpus()
    out: dict = {"cores": cores}
    with deployment(cores) as (base, url), httpx.Client(base_url=base, timeout=60) as client:
        out["scheduling_overhead"] = scheduling_overhead(client, url, 10 if quick else 30)
        out["core_usage"] = core_usage(client, url, 40 if quick else 200, cores)
        studies = 20 if quick else 200
        t0 = time.perf_counter()
        target = fill_store(url, studies, 500)
        with session_scope(url) as session:
            total = session.query(Case).count()
        out["store"] = {"cases": total, "fill_seconds": round(time.perf_counter() - t0, 1), "queried_study_cases": 500}
        out["store"].update(query_latency(client, target, 20 if quick else 50))
        make_engine(url).dispose()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
