"""EN 1991-2 sweep benchmark: the full HSLM-A check of examples/en1991_hslm.yaml as a user runs it; prints JSON.

Run: .venv/bin/python benchmarks/en1991_bench.py [--workers N]
Target: the ten HSLM-A trains x 57 speeds (140-420 km/h in 5 km/h steps) as moving forces on the default
32 m bridge, on 2 cores, in <= 5 min from `ttbi run` to the stored envelope (solver, store and figures included).
The study runs in a throw-away directory with the embedded store (SQLite) and the local executor.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "en1991_hslm.yaml"
TARGET_SECONDS = 300.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2, the target's cores)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ttbi = [sys.executable, "-m", "service.cli"]
        start = time.perf_counter()
        done = subprocess.run([*ttbi, "run", str(EXAMPLE), "--workers", str(args.workers), "--plots", "plots"],
                              cwd=tmp, capture_output=True, text=True)
        run_seconds = time.perf_counter() - start
        if done.returncode != 0:
            sys.exit(f"ttbi run failed:\n{done.stderr}")
        study_id = re.search(r"\(([0-9a-f]{32})\)", done.stdout).group(1)
        shown = subprocess.run([*ttbi, "en1991", study_id, "--json"], cwd=tmp, capture_output=True, text=True,
                               check=True)
        summary = json.loads(shown.stdout)
        from sqlalchemy import create_engine, text

        with create_engine(f"sqlite:///{tmp}/ttbi.db").connect() as conn:
            cases, solver_seconds, steps = conn.execute(text(
                "SELECT count(*), sum(json_extract(meta, '$.wall_time')), sum(json_extract(meta, '$.steps')) "
                "FROM cases WHERE study_id = :s AND state = 'succeeded'"), {"s": study_id}).one()
        figures = sorted(p.name for p in (Path(tmp) / "plots").rglob("en1991_*.png"))
    (variant,) = summary["variants"]
    g = variant["governing"]
    print(json.dumps({
        "study": EXAMPLE.name, "cases": cases, "workers": args.workers, "steps": steps,
        "run_seconds": round(run_seconds, 1), "target_seconds": TARGET_SECONDS, "met": run_seconds <= TARGET_SECONDS,
        "solver_seconds_sum": round(solver_seconds, 1), "solver_ms_per_case": round(1e3 * solver_seconds / cases, 1),
        "limit_m_s2": variant["limit"], "check": "pass" if variant["ok"] else "FAIL",
        "governing": f"{g['train']} at {g['speed_kmh']:.0f} km/h: {g['acceleration']:.3f} m/s²",
        "max_dynamic_factor_deflection": variant["max_dynamic_factor"]["value"],
        "max_dynamic_factor_moment": variant["max_dynamic_factor_moment"]["value"],
        "figures": figures, "warnings": summary["warnings"],
    }, indent=2, ensure_ascii=False))


if __name__ == "__main__":
    main()
