"""Hostile request bodies against a running API: answer time and memory the server gains for each.

Run: .venv/bin/python benchmarks/api_bodies.py [--repeat 5]
Prints JSON per body: status, worst answer time in ms, and the server's resident-memory growth (VmRSS after minus
before) and peak (VmHWM) in MB. Targets: each answered 413/422 within 100 ms, adding at most 50 MB.
A real uvicorn process with an embedded SQLite store (the parsing path does not touch the store).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from _harness import ROOT, free_port


def alias_bomb(levels: int = 8, width: int = 10) -> str:
    lines = ["name: bomb", "axes:", "  train.speed:", "    - &l0 [" + ", ".join(["1"] * width) + "]"]
    lines += [f"    - &l{n} [" + ", ".join([f"*l{n - 1}"] * width) + "]" for n in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


def bodies() -> dict[str, tuple[bytes, str]]:
    speeds = [round(10 + i / 1000, 3) for i in range(100_000)]
    zip_study = {"name": "zip", "mode": "zip", "baseline": "none", "axes": {"train.speed": speeds}}
    deep = '{"name": "deep", "base": ' + "[" * 500 + "]" * 500 + "}"
    return {
        "yaml_alias_bomb_8x10": (alias_bomb().encode(), "application/yaml"),
        "json_nested_500_in_base": (deep.encode(), "application/json"),
        "yaml_nested_500_in_base": (deep.encode(), "application/yaml"),
        "zip_100000_speeds": (json.dumps(zip_study, separators=(",", ":")).encode(), "application/json"),
        "grid_100000_speeds": (json.dumps({**zip_study, "mode": "grid"}, separators=(",", ":")).encode(),
                               "application/json"),
        "grid_two_ranges_1000x1000": (json.dumps({"name": "ranges", "axes": {
            "train.speed": {"from": 10, "to": 109.9, "step": 0.1},
            "bridge.element_length": {"from": 0.001, "to": 1.0, "step": 0.001}}}).encode(), "application/json"),
        "json_2MB": (b'{"name": "' + b"x" * 2_000_000 + b'"}', "application/json"),
    }


def memory_mb(pid: int) -> dict[str, float]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = int(value.split()[0]) / 1024
    return fields


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="ttbi-bodies-"))
    url = f"sqlite:///{tmp / 'ttbi.db'}"
    import migrations

    migrations.upgrade(url)
    port = free_port()
    env = {**os.environ, "TTBI_DATABASE_URL": url, "TTBI_EXECUTOR": "local", "TTBI_WORKERS": "1",
           "TTBI_MAX_CASES_PER_STUDY": "5000"}
    proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "--factory", "service.api.app:app_from_env",
                             "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
                            env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(150):
            try:
                if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        out = {}
        with httpx.Client(base_url=base, timeout=120) as client:
            client.get("/healthz")
            for name, (body, content_type) in bodies().items():
                before = memory_mb(proc.pid)
                times, statuses = [], set()
                for _ in range(args.repeat):
                    started = time.perf_counter()
                    r = client.post("/api/v1/studies", content=body, headers={"content-type": content_type})
                    times.append(time.perf_counter() - started)
                    statuses.add(r.status_code)
                after = memory_mb(proc.pid)
                out[name] = {"bytes": len(body), "status": sorted(statuses), "worst_ms": round(1e3 * max(times), 1),
                             "rss_growth_mb": round(after["VmRSS"] - before["VmRSS"], 1),
                             "peak_rss_mb": round(after["VmHWM"], 1), "baseline_rss_mb": round(before["VmRSS"], 1)}
        print(json.dumps(out, indent=2))
    finally:
        proc.terminate()
        proc.wait(timeout=20)


if __name__ == "__main__":
    main()
