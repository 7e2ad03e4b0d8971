"""A named lease in the store (table `leases`): held by one process until it expires, renewed by its holder, taken
over by any other process once expired. Works the same on PostgreSQL and SQLite (one conditional UPDATE).

Unlike a session advisory lock, a lease does not depend on the holder's connection: a holder that is frozen
(SIGSTOP, a stuck thread) or cut off by a network partition simply stops renewing, and another process takes over
once `seconds` have passed, whatever TCP keepalive says about its connection.

Renewal runs in the caller's transaction, first: the row stays locked until that transaction commits, so the
work done under the lease commits only if the lease was still this process's (a fence), and no other process can
take the lease over in the middle of it. Times are the processes' UTC clocks (as the cases' heartbeats): the
hosts of a deployment keep their clocks synchronised (NTP).
"""

from __future__ import annotations

import logging
import os
import socket
import uuid
from datetime import UTC, datetime, timedelta

from sqlalchemy import insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from .db.models import Lease, utcnow

log = logging.getLogger("ttbi.lease")


def _aware(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)  # SQLite returns naive UTC datetimes


def new_holder() -> str:
    """This process as a lease holder: host, pid and a token of its own (two holders in one process differ)."""
    return f"{socket.gethostname()}|{os.getpid()}|{uuid.uuid4().hex[:8]}"


class StoreLease:
    def __init__(self, name: str, seconds: float, holder: str | None = None):
        self.name, self.seconds = name, seconds
        self.holder = holder or new_holder()
        self.held = False

    def renew(self, session: Session) -> bool:
        """Take or renew the lease in the caller's transaction; returns whether this process holds it (until the
        transaction ends, and for `seconds` after it commits). Logs when it changes hands."""
        now = utcnow()
        until = now + timedelta(seconds=self.seconds)
        previous = session.execute(select(Lease.holder, Lease.expires_at).where(Lease.name == self.name)
                                   .with_for_update()).first()
        if previous is None:
            try:
                with session.begin_nested():
                    session.execute(insert(Lease).values(name=self.name, holder=self.holder, expires_at=until,
                                                         acquired_at=now))
            except IntegrityError:  # another process inserted it first
                return self._changed(False, None)
            return self._changed(True, None)
        holder, expires_at = previous
        if holder == self.holder:
            taken = session.execute(update(Lease).where(Lease.name == self.name, Lease.holder == self.holder)
                                    .values(expires_at=until)).rowcount
            return self._changed(bool(taken), None)
        if _aware(expires_at) >= now:
            return self._changed(False, None)
        taken = session.execute(update(Lease).where(Lease.name == self.name, Lease.holder == holder,
                                                    Lease.expires_at == expires_at)
                                .values(holder=self.holder, expires_at=until, acquired_at=now)).rowcount
        late = (now - _aware(expires_at)).total_seconds()
        return self._changed(bool(taken), f"taken over from {holder}, expired {late:.1f} s ago")

    def _changed(self, held: bool, how: str | None) -> bool:
        if held and not self.held:
            log.info("lease %s held by this process (%s)%s", self.name, self.holder, f": {how}" if how else "")
        elif self.held and not held:
            log.warning("lease %s lost: another process holds it now", self.name)
        self.held = held
        return held

    def release(self, session: Session) -> None:
        """Give the lease up now (expired at once): the next process takes it at its next renewal."""
        session.execute(update(Lease).where(Lease.name == self.name, Lease.holder == self.holder)
                        .values(expires_at=utcnow() - timedelta(seconds=1)))
        self.held = False

    @staticmethod
    def current(session: Session, name: str) -> tuple[str, datetime] | None:
        row = session.execute(select(Lease.holder, Lease.expires_at).where(Lease.name == name)).first()
        return (row[0], _aware(row[1])) if row else None
