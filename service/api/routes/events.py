"""Server-Sent Events of a study's progress (fed by service/api/event_feed.py: one watcher per followed study and
API process, shared by all its followers)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from sse_starlette.sse import EventSourceResponse

from ..deps import StreamPrincipalDep, owner_filter
from ..event_feed import FINAL, StudyWatchers
from . import API_PREFIX

router = APIRouter(prefix=API_PREFIX, tags=["events"])
# One event of the stream (OpenAPI before 3.2: the schema of a text/event-stream response is that of each event).
EVENT_SCHEMA = {
    "type": "object", "required": ["event", "data", "id"],
    "properties": {
        "event": {"type": "string", "enum": ["progress", "end"],
                  "description": "'progress' at every change, 'end' once the study is finished (or deleted)"},
        "data": {"type": "string", "contentMediaType": "application/json",
                 "contentSchema": {"$ref": "#/components/schemas/Study"},
                 "description": "The study as JSON (a Study; {id, state: 'deleted'} when it was deleted)"},
        "id": {"type": "string", "pattern": "^-?[0-9]+$", "description": "Send back as Last-Event-ID to resume"},
    },
    "additionalProperties": False,
}


@router.get("/studies/{study_id}/events", operation_id="study_events",
            responses={200: {"content": {"text/event-stream": {"schema": EVENT_SCHEMA}},
                             "description": "Events 'progress' (a Study as JSON) and a last 'end'; ids resume with "
                             "Last-Event-ID"}})
async def events(study_id: str, request: Request, principal: StreamPrincipalDep):
    """Progress of a study as Server-Sent Events until it is finished. With tokens: the bearer header, or an event
    ticket of this study (`ticket`, POST .../event-ticket) for a browser's EventSource."""
    watchers: StudyWatchers = request.app.state.watchers
    owner = owner_filter(principal)
    current = await watchers.current(study_id)  # shared by every follower arriving now: one query
    if current["state"] == "deleted" or (owner is not None and current["owner"] != owner):
        raise HTTPException(404, f"no study with id {study_id}")
    last = request.headers.get("last-event-id")
    last_seq = int(last) if last and last.lstrip("-").isdigit() else None

    token_id = principal.token_id if principal is not None else None

    async def stream():
        # A stream opened with a token ends within a heartbeat of its revocation (the client's reconnect gets 401).
        revoked = watchers.revocations.watch(token_id) if token_id is not None else None
        try:
            async for summary in watchers.follow(study_id, revoked):
                if revoked is not None and revoked.is_set():
                    return
                if summary["seq"] != last_seq:
                    yield summary["progress"]  # bytes, sent as they are
                if summary["state"] in FINAL:
                    yield summary["end"]
                    return
        finally:
            if token_id is not None:
                watchers.revocations.unwatch(token_id)

    return EventSourceResponse(stream(), ping=watchers.revocations.interval)
