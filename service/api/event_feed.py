"""The progress feed of followed studies, shared by every event stream of an API process.

No follower holds a database session: in each API process one watcher per followed study reads the study's summary
in a short session every POLL_SECONDS and hands the latest one to all of its followers. 200 followers of one study
cost one query every half second, not 200 pooled connections, and each new summary is serialised and encoded as an
SSE event once (in a worker thread), so that the event loop only copies bytes to each follower's socket.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from fastapi import HTTPException
from sse_starlette.event import ServerSentEvent

from ..auth import revoked_tokens
from ..config import Settings
from ..db.queries import study_summary, visible_study
from ..db.session import session_scope
from .schemas import Study as StudySchema

log = logging.getLogger("ttbi.api.events")
POLL_SECONDS = 0.5
FINAL = ("succeeded", "failed", "cancelled", "deleted")


def _summary_for(settings: Settings, study_id: str) -> dict[str, Any]:
    """The study's summary, serialised and encoded once for all followers: {seq, state, owner, progress, end}, the
    last two the whole SSE events 'progress' and 'end' as bytes."""
    with session_scope(settings.database_url) as session:
        study = visible_study(session, study_id, None)
        if study is None:  # deleted while someone follows it
            seq, state, owner, data = -2, "deleted", None, json.dumps({"id": study_id, "state": "deleted"})
        else:
            summary = study_summary(session, study)
            seq, state, owner = study.event_seq, summary["state"], study.owner
            data = StudySchema.model_validate(summary).model_dump_json()
    return {"seq": seq, "state": state, "owner": owner,
            "progress": ServerSentEvent(data, id=str(seq), event="progress").encode(),
            "end": ServerSentEvent(data, id=str(seq), event="end").encode()}


@dataclass
class _Watch:
    latest: dict[str, Any] | None = None
    ready: asyncio.Event = field(default_factory=asyncio.Event)  # set once the first summary is read
    changed: asyncio.Event = field(default_factory=asyncio.Event)  # replaced by a new one at every change
    followers: int = 0
    task: asyncio.Task | None = None


class Revocations:
    """Ends the streams of revoked tokens: one task per process reads, once per heartbeat, which of the tokens of the
    open streams are revoked (one query for all of them) and sets the revoked ones' events."""

    def __init__(self, settings: Settings):
        self.settings = settings
        # The streams' keep-alive comment and this check share one interval (TTBI_EVENT_PING_SECONDS).
        self.interval = settings.event_ping_seconds
        self.events: dict[str, asyncio.Event] = {}  # token id -> set once it is revoked
        self.streams: dict[str, int] = {}  # token id -> open streams
        self.task: asyncio.Task | None = None

    def watch(self, token_id: str) -> asyncio.Event:
        self.streams[token_id] = self.streams.get(token_id, 0) + 1
        event = self.events.setdefault(token_id, asyncio.Event())
        if self.task is None or self.task.done():
            self.task = asyncio.create_task(self._poll())
        return event

    def unwatch(self, token_id: str) -> None:
        self.streams[token_id] -= 1
        if not self.streams[token_id]:
            del self.streams[token_id], self.events[token_id]

    def _revoked(self, token_ids: list[str]) -> set[str]:
        with session_scope(self.settings.database_url) as session:
            return revoked_tokens(session, token_ids)

    async def _poll(self) -> None:
        while self.streams:
            await asyncio.sleep(self.interval)
            try:
                revoked = await asyncio.to_thread(self._revoked, list(self.streams))
            except Exception as error:  # the store is briefly unreachable: checked again at the next heartbeat
                log.warning("token revocations not read (%s)", type(error).__name__)
                continue
            for token_id in revoked:
                if token_id in self.events:
                    self.events[token_id].set()

    async def close(self) -> None:
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self.task


async def _first_of(*events: asyncio.Event) -> None:
    """Wait until any of the events is set."""
    waiters = [asyncio.ensure_future(event.wait()) for event in events]
    try:
        await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for waiter in waiters:
            waiter.cancel()


class StudyWatchers:
    """One polling task per followed study (in this process), shared by all its followers.

    A burst of new followers costs one query too: they all wait for the same first read, which also answers
    whether the study exists and whose it is.
    """

    def __init__(self, settings: Settings):
        self.settings = settings
        self.watches: dict[str, _Watch] = {}
        self.revocations = Revocations(settings)

    def _watch(self, study_id: str) -> _Watch:
        watch = self.watches.get(study_id)
        if watch is None:
            watch = self.watches[study_id] = _Watch()
            watch.task = asyncio.create_task(self._poll(study_id, watch))
        return watch

    async def current(self, study_id: str) -> dict[str, Any]:
        """The latest summary of the study (read now if nobody follows it yet)."""
        watch = self._watch(study_id)
        await watch.ready.wait()
        if watch.latest is None:
            raise HTTPException(503, "the database is unreachable; repeat the request in 2 s",
                                headers={"Retry-After": "2"})
        return watch.latest

    async def follow(self, study_id: str, stop: asyncio.Event | None = None) -> AsyncIterator[dict[str, Any]]:
        """Every new summary of the study (the first at once), until the study is finished or `stop` is set."""
        watch = self._watch(study_id)
        watch.followers += 1
        try:
            seen = None
            while stop is None or not stop.is_set():
                if watch.latest is None or watch.latest is seen:
                    await (watch.changed.wait() if stop is None else _first_of(watch.changed, stop))
                    continue
                seen = watch.latest
                yield seen
                if seen["state"] in FINAL:
                    return
        finally:
            watch.followers -= 1

    async def _poll(self, study_id: str, watch: _Watch) -> None:
        last_seq = None
        try:
            while True:
                try:
                    summary = await asyncio.to_thread(_summary_for, self.settings, study_id)
                except Exception as error:  # the store is briefly unreachable: followers keep the last summary
                    log.warning("study %s: progress not read (%s)", study_id, type(error).__name__)
                    if not watch.ready.is_set():  # nothing to show: the requests waiting for it get a 503
                        watch.ready.set()
                        return
                    summary = None
                if summary is not None and summary["seq"] != last_seq:
                    last_seq = summary["seq"]
                    watch.latest = summary
                    changed, watch.changed = watch.changed, asyncio.Event()
                    changed.set()  # wakes every follower waiting on this event
                    watch.ready.set()
                if watch.ready.is_set() and (watch.followers == 0 or watch.latest["state"] in FINAL):
                    await asyncio.sleep(POLL_SECONDS)  # let followers that just asked pick the summary up
                    if watch.followers == 0 or watch.latest["state"] in FINAL:
                        return
                await asyncio.sleep(POLL_SECONDS)
        finally:
            if self.watches.get(study_id) is watch:
                del self.watches[study_id]

    async def close(self) -> None:
        await self.revocations.close()
        for watch in list(self.watches.values()):
            if watch.task is not None:
                watch.task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await watch.task
        self.watches.clear()
