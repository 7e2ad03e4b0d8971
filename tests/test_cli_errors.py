"""What a new user gives the CLI by mistake: each is one line on stderr naming the file and what to do, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import IN_PROCESS, one_line_error, ttbi_in_process

ROOT = Path(__file__).resolve().parents[1]
TTBI = [sys.executable, "-m", "service.cli"]


def _ttbi(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    if args[0] in IN_PROCESS:
        return ttbi_in_process(*args, cwd=cwd, env={"COLUMNS": "200"})
    return subprocess.run([*TTBI, *args], cwd=cwd, capture_output=True, text=True, timeout=120,
                          env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "COLUMNS": "200"})


@pytest.fixture
def files(tmp_path: Path) -> Path:
    (tmp_path / "binary.yaml").write_bytes(b"\x7fELF\x02\x01\x01\x00\x00\xff\xfe\x00" * 20)
    (tmp_path / "empty.yaml").write_text("")
    (tmp_path / "comments.yaml").write_text("# nothing here yet\n")
    (tmp_path / "folder").mkdir()
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "study.yaml").write_text((ROOT / "examples" / "paper_section4.yaml").read_text())
    (tmp_path / "case.yaml").write_text((ROOT / "examples" / "sleepers_2_both_A.yaml").read_text())
    return tmp_path


@pytest.mark.parametrize("command", ["case", "run", "validate"])
@pytest.mark.parametrize(("name", "says"), [("binary.yaml", "not a text file"), ("folder", "is a directory"),
                                            ("empty.yaml", "is empty"), ("comments.yaml", "is empty"),
                                            ("list.yaml", "expected a mapping"), ("missing.yaml", "no such file")])
def test_unusable_file_isone_line_error(files: Path, command: str, name: str, says: str) -> None:
    line = one_line_error(_ttbi(command, name, cwd=files))
    assert line.startswith(f"error: {name}") and says in line, line


def test_study_given_to_case_names_the_run_command(files: Path) -> None:
    line = one_line_error(_ttbi("case", "study.yaml", cwd=files))
    assert "is a study" in line and "ttbi run study.yaml" in line and "Extra inputs" not in line


@pytest.mark.parametrize("command", ["run", "validate"])
def test_case_given_to_run_names_the_case_command(files: Path, command: str) -> None:
    line = one_line_error(_ttbi(command, "case.yaml", cwd=files))
    assert "single case" in line and "ttbi case case.yaml" in line and "Field required" not in line
    assert not (files / "ttbi.db").exists()  # nothing was stored


def test_reading_commands_without_a_store_say_how_to_make_one(tmp_path: Path) -> None:
    for args in (["studies"], ["status", "abc"], ["results", "abc"], ["export", "abc"], ["cases", "abc"]):
        line = one_line_error(_ttbi(*args, cwd=tmp_path))
        assert "no local store at ./ttbi.db" in line and "ttbi run" in line and "--server" in line, line
    assert not (tmp_path / "ttbi.db").exists()


def test_server_and_database_together_is_an_error(tmp_path: Path) -> None:
    line = one_line_error(_ttbi("studies", "--server", "http://127.0.0.1:9", "--database", "x.db", cwd=tmp_path))
    assert "--server and --database" in line


def test_validate_counts_cases_and_steps_without_running(files: Path) -> None:
    study = yaml.safe_load((files / "study.yaml").read_text())
    study["base"]["solver"] = {"time_step": 1e-3}
    (files / "coarse.yaml").write_text(yaml.safe_dump(study))
    done = _ttbi("validate", "coarse.yaml", cwd=files)
    assert done.returncode == 0, done.stderr
    assert "cases: 45 (5 intact baselines" in done.stdout
    assert "time steps:" in done.stdout and "step 1000 µs" in done.stdout
    assert "estimated time:" in done.stdout and "worker process" in done.stdout
    assert "coarser than the recommended" in done.stderr and "solver.time_step" in done.stderr  # the warning
    assert not (files / "ttbi.db").exists()


@pytest.mark.parametrize("args", [
    ["export", "abcdef01", "-o", "missing/peaks.csv"],
    ["results", "abcdef01", "--csv", "-o", "missing/peaks.csv"],
    ["cases", "abcdef01", "--csv", "-o", "missing/cases.csv"],
    ["amplification", "abcdef01", "--csv", "-o", "missing/amplification.csv"],
    ["plot", "abcdef01", "speed", "-o", "missing/speed.png"],
])
def test_output_into_a_missing_directory_is_one_line_before_any_work(files: Path, args: list[str]) -> None:
    line = one_line_error(_ttbi(*args, cwd=files))
    assert line == (f"error: --out: {args[-1]}: the directory missing does not exist; create it first "
                    "(mkdir -p missing) or give another path"), line
    assert not (files / "ttbi.db").exists() and not (files / "missing").exists()


@pytest.mark.parametrize("args", [
    ["export", "abcdef01", "-o", "folder"],
    ["results", "abcdef01", "--csv", "-o", "folder"],
    ["cases", "abcdef01", "--json", "-o", "folder"],
    ["amplification", "abcdef01", "--csv", "-o", "folder"],
    ["plot", "abcdef01", "speed", "-o", "figure.png"],
])
def test_output_onto_a_directory_is_one_line_before_any_work(files: Path, args: list[str]) -> None:
    (files / "figure.png").mkdir()
    line = one_line_error(_ttbi(*args, cwd=files))
    assert line.startswith(f"error: --out: {args[-1]}: is a directory; give a file name"), line


@pytest.mark.parametrize("plots", ["list.yaml", "list.yaml/figures"])
def test_figure_directory_that_cannot_be_made_is_refused_before_running(files: Path, plots: str) -> None:
    line = one_line_error(_ttbi("run", "study.yaml", "--plots", plots, cwd=files))
    assert line == f"error: --plots: {plots}/paper-section4: list.yaml is a file, not a directory", line
    assert not (files / "ttbi.db").exists()  # nothing ran, nothing was stored
    line = one_line_error(_ttbi("en1991", "abcdef01", "--plots", plots, cwd=files))
    assert line == (f"error: --plots: {plots}: list.yaml is a file, not a directory" if "/" in plots else
                    f"error: --plots: {plots}: is a file; give a directory for the figures (it is created if "
                    "missing)"), line
