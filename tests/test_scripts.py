"""Every script under benchmarks/ and examples/ takes --help: it prints its usage and runs nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for folder in ("benchmarks", "examples") for p in (ROOT / folder).glob("*.py")
                 if not p.name.startswith("_"))


def test_the_scripts_are_found() -> None:
    assert {p.name for p in SCRIPTS} >= {"solver_bench.py", "service_bench.py", "convergence_bench.py", "client.py"}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_help_prints_usage_and_runs_nothing(script: Path) -> None:
    # A full run of any of them takes minutes and prints figures; --help must stop at the usage.
    done = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage:"), done.stdout[:500]
