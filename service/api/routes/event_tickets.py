"""Event tickets: a browser's EventSource cannot send the bearer header, so a page asks (with the header) for a
ticket that opens one study's event stream once, within a minute, as its token."""

from __future__ import annotations

from urllib.parse import quote

from fastapi import APIRouter

from ...auth import create_event_ticket
from ..deps import PrincipalDep, SessionDep, study_or_404
from ..schemas import EventTicket
from . import API_PREFIX

router = APIRouter(prefix=API_PREFIX, tags=["events"])


@router.post("/studies/{study_id}/event-ticket", operation_id="create_event_ticket", response_model=EventTicket)
def event_ticket(study_id: str, session: SessionDep, principal: PrincipalDep) -> EventTicket:
    """A single-use ticket for GET /studies/{id}/events?ticket=..., valid for a minute and for this study only.

    The ticket is random (it says nothing about the study, the owner or the token); the stream it opens belongs to
    the token that asked for it and ends when that token is revoked. Without tokens on the server: no ticket, the
    plain stream's path."""
    study = study_or_404(session, study_id, principal)
    url = f"{API_PREFIX}/studies/{study.id}/events"
    if principal is None:
        return EventTicket(url=url, ticket=None, expires_at=None)
    ticket, expires = create_event_ticket(session, principal, study.id)
    session.commit()
    return EventTicket(url=f"{url}?ticket={quote(ticket)}", ticket=ticket, expires_at=expires)
