"""Solver benchmark: prints JSON with wall times of the fast and the reference path and their peak difference.

Run: .venv/bin/python benchmarks/solver_bench.py [--quick]
Targets (issue 2): default case at 100 m/s <= 1.0 s, at 20 m/s <= 5 s, fast >= 10x the reference path.
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from solver import Model, simulate  # noqa: E402


def timed(model: Model, method: str, repeats: int = 3):
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = simulate(model, method=method)
        best = min(best, time.perf_counter() - t0)
    return best, result


def main() -> None:
    quick = "--quick" in sys.argv
    out: dict = {}
    for speed in (100.0, 20.0):
        model = Model.model_validate({"train": {"speed": speed}, "output": {"keep_series": False}})
        fast_time, fast = timed(model, "fast", 1 if quick else 3)
        entry = {"steps": fast.meta["steps"], "dofs": fast.meta["dofs"], "fast_seconds": round(fast_time, 3),
                 "fast_setup_seconds": round(fast.meta["setup_time"], 3),
                 "fast_ms_per_step": round(1e3 * (fast_time - fast.meta["setup_time"]) / fast.meta["steps"], 4)}
        if speed == 100.0:
            # Best of several for both paths: single runs on this machine vary by ±15 % (and up to 30 %).
            ref_time, ref = timed(model, "reference", 1 if quick else 3)
            diff = max(abs(fast.peaks[k] - ref.peaks[k]) / abs(ref.peaks[k])
                       for k in ref.peaks if abs(ref.peaks[k]) > 1e-9)
            entry.update(reference_seconds=round(ref_time, 3), speedup=round(ref_time / fast_time, 2),
                         max_relative_peak_difference=diff)
        out[f"default_case_{int(speed)}_m_per_s"] = entry
    fast100, fast20 = out["default_case_100_m_per_s"], out["default_case_20_m_per_s"]
    out["targets"] = {
        "100_m_per_s_at_most_1.0_s": fast100["fast_seconds"] <= 1.0,
        "20_m_per_s_at_most_5_s": fast20["fast_seconds"] <= 5.0,
        "speedup_at_least_10": fast100["speedup"] >= 10.0,
        "peaks_equal_to_1e-6": fast100["max_relative_peak_difference"] <= 1e-6,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
