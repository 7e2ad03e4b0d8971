"""API tokens: creation, revocation and lookup. A token's owner is its name; admins see every study."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from .db.models import ApiToken, EventTicket, utcnow

TOKEN_PREFIX = "ttbi_"
EVENT_TICKET_SECONDS = 60.0  # how long an event ticket may be redeemed (once) after it was made


@dataclass(frozen=True)
class Principal:
    """Who is calling: the owner name of studies it creates, and whether it sees all studies."""

    owner: str
    admin: bool
    token_id: str | None = None  # the token it was authenticated with (open streams end when it is revoked)


class TokenError(ValueError):
    """A token operation that cannot be done (duplicate name, unknown token); the message says why."""


def _digest(secret: str) -> str:
    # Tokens are 256-bit random secrets, so a plain SHA-256 is enough (no password-stretching needed).
    return hashlib.sha256(secret.encode()).hexdigest()


def create_token(session: Session, name: str, admin: bool = False) -> str:
    """Store a new token named `name` and return its secret (shown once, never stored)."""
    if not name or len(name) > 100:
        raise TokenError("the token name must have 1 to 100 characters")
    if session.execute(select(ApiToken.id).where(ApiToken.name == name)).first() is not None:
        raise TokenError(f"a token named '{name}' exists already (revoke it, or choose another name)")
    secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
    session.add(ApiToken(name=name, token_hash=_digest(secret), prefix=secret[:10], is_admin=admin))
    session.flush()
    return secret


def revoke_token(session: Session, name: str) -> None:
    token = session.execute(select(ApiToken).where(ApiToken.name == name)).scalar_one_or_none()
    if token is None:
        raise TokenError(f"no token named '{name}'")
    token.revoked_at = token.revoked_at or utcnow()


def list_tokens(session: Session) -> list[dict]:
    rows = session.execute(select(ApiToken).order_by(ApiToken.created_at)).scalars()
    return [{"name": t.name, "prefix": t.prefix, "admin": t.is_admin, "created_at": t.created_at,
             "revoked_at": t.revoked_at} for t in rows]


def authenticate(session: Session, secret: str) -> Principal | None:
    """The principal of a valid, unrevoked token; None otherwise."""
    token = session.execute(select(ApiToken).where(ApiToken.token_hash == _digest(secret))).scalar_one_or_none()
    if token is None or token.revoked_at is not None:
        return None
    return Principal(owner=token.name, admin=token.is_admin, token_id=token.id)


def revoked_tokens(session: Session, token_ids: list[str]) -> set[str]:
    """Those of `token_ids` that are revoked or gone (one query for any number of them)."""
    valid = set(session.execute(select(ApiToken.id).where(ApiToken.id.in_(token_ids),
                                                          ApiToken.revoked_at.is_(None))).scalars())
    return set(token_ids) - valid


def create_event_ticket(session: Session, principal: Principal, study_id: str,
                        lifetime: float = EVENT_TICKET_SECONDS) -> tuple[str, datetime]:
    """A ticket that opens the event stream of `study_id` once, within `lifetime` seconds, as `principal`'s token.

    The ticket is random (it encodes nothing: not the study, the owner nor the token); only its SHA-256 is stored.
    Expired tickets are deleted here, so the table holds at most the last minute's. Returns (ticket, expiry)."""
    if principal.token_id is None:
        raise TokenError("an event ticket needs a caller with a token")
    now = utcnow()
    session.execute(delete(EventTicket).where(EventTicket.expires_at < now))
    ticket = secrets.token_urlsafe(32)
    expires = now + timedelta(seconds=lifetime)
    session.add(EventTicket(ticket_hash=_digest(ticket), token_id=principal.token_id, study_id=study_id,
                            expires_at=expires))
    session.flush()
    return ticket, expires


def redeem_event_ticket(session: Session, ticket: str, study_id: str) -> Principal | None:
    """The principal of an event ticket made for `study_id`, unexpired and unused, whose token is not revoked; the
    ticket is used up (deleted) whether or not it is valid for this study. None when it is not valid."""
    row = session.execute(select(EventTicket, ApiToken).join(ApiToken, ApiToken.id == EventTicket.token_id)
                          .where(EventTicket.ticket_hash == _digest(ticket))).first()
    if row is None:
        return None
    stored, token = row
    # Whoever deletes the row redeems it: two requests with one ticket cannot both open a stream.
    if not session.execute(delete(EventTicket).where(EventTicket.ticket_hash == stored.ticket_hash)).rowcount:
        return None
    expires = stored.expires_at if stored.expires_at.tzinfo else stored.expires_at.replace(tzinfo=UTC)
    if stored.study_id != study_id or expires < utcnow() or token.revoked_at is not None:
        return None
    return Principal(owner=token.name, admin=token.is_admin, token_id=token.id)
