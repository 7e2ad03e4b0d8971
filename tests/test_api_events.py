"""Event streams: progress then end, resumable, and no follower keeps a database connection while it waits."""

from __future__ import annotations

import json
import time

from sqlalchemy import select, update

from service.db.models import Case
from service.db.queries import refresh_study_state
from service.db.session import session_factory, session_scope

from .conftest import SMALL_STUDY
from .test_service_api import client  # noqa: F401 - the fixture


def _events(lines) -> list[dict]:
    """Parse a few SSE events from an iterator of lines (stops after 'end')."""
    out, current = [], {}
    for line in lines:
        if not line:
            if current.get("event"):
                out.append(current)
                if current["event"] == "end":
                    return out
            current = {}
            continue
        key, _, value = line.partition(":")
        current[key] = value.strip()
    return out


def test_followers_hold_no_connection_and_see_the_end(client) -> None:  # noqa: F811
    study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
    pool = session_factory(client.url).kw["bind"].pool
    with client.stream("GET", f"/api/v1/studies/{study_id}/events") as first, \
            client.stream("GET", f"/api/v1/studies/{study_id}/events") as second:
        lines_1, lines_2 = first.iter_lines(), second.iter_lines()
        head = []
        for line in lines_1:
            head.append(line)
            if line.startswith("data:"):
                break
        assert json.loads(head[-1][5:])["state"] == "queued"
        # Two open streams, and (between the watcher's polls) no connection checked out of the pool.
        deadline = time.time() + 5
        while pool.checkedout() and time.time() < deadline:
            time.sleep(0.01)
        assert pool.checkedout() == 0
        with session_scope(client.url) as session:
            session.execute(update(Case).where(Case.study_id == study_id).values(state="succeeded", progress=1.0))
            refresh_study_state(session, study_id)
        rest = _events(lines_1)
        assert rest[-1]["event"] == "end" and json.loads(rest[-1]["data"])["state"] == "succeeded"
        other = _events(lines_2)
        assert other[-1]["event"] == "end" and json.loads(other[-1]["data"])["counts"]["succeeded"] == 12
        last_id = other[-1]["id"]
    # Resuming after the last event seen: only the end, no repeated progress.
    with client.stream("GET", f"/api/v1/studies/{study_id}/events", headers={"Last-Event-ID": last_id}) as again:
        events = _events(again.iter_lines())
    assert [e["event"] for e in events] == ["end"]
    with session_scope(client.url) as session:
        assert session.execute(select(Case.id).where(Case.study_id == study_id, Case.state != "succeeded")).first() \
            is None


def test_many_followers_of_one_study_cost_one_poll_per_interval(monkeypatch) -> None:
    """100 followers of one study in one process: one watcher, and the store is read once per interval (each read here
    returns a new summary, the sixth a finished one), not once per follower."""
    import asyncio

    from service.api import event_feed
    from service.config import Settings

    reads: list[int] = []

    def fake_summary(settings, study_id: str) -> dict:
        reads.append(len(reads))
        seq = len(reads)
        state = "succeeded" if seq == 6 else "running"
        return {"seq": seq, "state": state, "owner": None, "progress": b"p%d" % seq, "end": b"e%d" % seq}

    monkeypatch.setattr(event_feed, "_summary_for", fake_summary)
    monkeypatch.setattr(event_feed, "POLL_SECONDS", 0.01)

    async def scenario() -> tuple[list[list[int]], int]:
        watchers = event_feed.StudyWatchers(Settings(database_url="sqlite://"))
        watching: list[int] = []

        async def follower() -> list[int]:
            seen = []
            async for summary in watchers.follow("s1"):
                seen.append(summary["seq"])
                watching.append(len(watchers.watches))
            return seen

        seen = await asyncio.gather(*(follower() for _ in range(100)))
        for _ in range(100):  # the watcher stops once its study is finished and nobody follows it
            if not watchers.watches:
                break
            await asyncio.sleep(0.01)
        left = len(watchers.watches)
        await watchers.close()
        assert set(watching) == {1}  # one watcher for all 100 followers
        return seen, left

    seen, left = asyncio.run(scenario())
    assert len(reads) == 6, len(reads)  # six reads in all, shared by 100 followers
    assert all(s[-1] == 6 for s in seen) and all(s == sorted(s) for s in seen)  # everyone saw the end, in order
    assert left == 0
