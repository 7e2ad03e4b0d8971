"""examples/client.py as a user runs it: no server, a study longer than the server's keep-alive interval, bad files."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml

from .conftest import SMALL_STUDY, free_port

ROOT = Path(__file__).resolve().parents[1]
CLIENT = [sys.executable, str(ROOT / "examples" / "client.py")]


def test_no_server_is_one_line_and_exit_1(tmp_path: Path) -> None:
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(SMALL_STUDY))
    done = subprocess.run([*CLIENT, str(tmp_path / "study.yaml"), "--server", f"http://127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 1
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "cannot reach" in done.stderr and "ttbi serve" in done.stderr


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\x00binary", None])
def test_unreadable_study_file_is_one_line_and_exit_1(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "study.yaml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    done = subprocess.run([*CLIENT, str(path), "--server", f"http://127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert str(path) in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_study_longer_than_the_keep_alive_interval_is_followed_to_its_end(tmp_path, processes, sqlite_url,
                                                                          redis_url) -> None:
    """The server sends a keep-alive comment every TTBI_EVENT_PING_SECONDS (15 s by default, 2 s here); a study
    still queued after several (Celery, no worker yet) must not break the client: it keeps following until the
    study ends (here: cancelled at 7 s) and exits 0."""
    import migrations

    migrations.upgrade(sqlite_url)
    base = processes.api({"TTBI_DATABASE_URL": sqlite_url, "TTBI_EXECUTOR": "celery", "TTBI_BROKER_URL": redis_url,
                          "TTBI_EVENT_PING_SECONDS": "2"})
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(SMALL_STUDY))
    client = subprocess.Popen([*CLIENT, str(tmp_path / "study.yaml"), "--server", base, "--out",
                               str(tmp_path / "amplification.csv")], cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    started = time.monotonic()
    study_id = None
    while study_id is None and time.monotonic() - started < 30:
        items = httpx.get(f"{base}/api/v1/studies").json()["items"]
        study_id = items[0]["id"] if items else None
        time.sleep(0.2)
    assert study_id, "the client did not submit the study"
    time.sleep(max(0.0, 7 - (time.monotonic() - started)))  # past three keep-alive comments
    assert client.poll() is None, client.communicate()
    assert httpx.post(f"{base}/api/v1/studies/{study_id}/cancel").status_code == 202
    stdout, stderr = client.communicate(timeout=60)
    assert client.returncode == 0, stderr
    assert "Traceback" not in stderr and "JSONDecodeError" not in stderr
    assert "cancelled" in stdout.splitlines()[-1] and (tmp_path / "amplification.csv").exists()
