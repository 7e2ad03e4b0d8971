"""A worker's health as its container's health check sees it (`ttbi worker-health`).

A worker that answers a ping through the broker is alive, consuming and connected. During a warm shutdown
(SIGTERM: `docker compose stop`) it stops consuming, so it answers no ping while it finishes its running cases,
which may take up to the case time limit; it is then reported as draining, which is healthy, not as unhealthy. The
worker's main process records its state in a small file (one per node name) that the check reads.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
import time
from pathlib import Path

STATES = ("ready", "draining")


def state_file(nodename: str) -> Path:
    return Path(tempfile.gettempdir()) / f"ttbi-worker-{re.sub(r'[^A-Za-z0-9_.@-]', '_', nodename)}.json"


def record_state(nodename: str, state: str) -> None:
    """Write this process's state for `nodename` (atomically: a check never reads half a file)."""
    assert state in STATES, state
    path = state_file(nodename)
    temporary = path.with_suffix(f".{os.getpid()}.tmp")
    temporary.write_text(json.dumps({"pid": os.getpid(), "state": state, "since": time.time()}))
    os.replace(temporary, path)


def clear_state(nodename: str) -> None:
    with contextlib.suppress(OSError):
        state = json.loads(state_file(nodename).read_text())
        if state.get("pid") == os.getpid():
            state_file(nodename).unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def draining_since(nodename: str) -> float | None:
    """When the live worker `nodename` on this host began draining (time.time()), or None."""
    try:
        state = json.loads(state_file(nodename).read_text())
    except (OSError, ValueError):
        return None
    if state.get("state") == "draining" and isinstance(state.get("pid"), int) and _alive(state["pid"]):
        return float(state["since"])
    return None


def check_worker(nodename: str, timeout: float) -> tuple[bool, str]:
    """(healthy, one line saying why) for the worker `nodename` of this host."""
    since = draining_since(nodename)
    if since is not None:
        return True, f"{nodename}: draining for {time.time() - since:.0f} s (finishing its running cases)"
    from celery import Celery

    from service.config import settings_or_exit

    settings = settings_or_exit()
    app = Celery("ttbi-health", broker=settings.broker_url)
    try:
        replies = app.control.ping(destination=[nodename], timeout=timeout)
    except Exception as error:  # broker unreachable
        return False, f"{nodename}: broker unreachable ({type(error).__name__})"
    finally:
        app.close()
    if any(nodename in reply for reply in replies):
        return True, f"{nodename}: ok"
    since = draining_since(nodename)  # it may have begun draining while the ping waited
    if since is not None:
        return True, f"{nodename}: draining for {time.time() - since:.0f} s (finishing its running cases)"
    return False, f"{nodename}: no answer to a ping within {timeout:g} s"
