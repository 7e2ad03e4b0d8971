"""The worker fleet: each Celery worker, its running cases, heartbeat age and version; admin tokens only."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from ...fleet import fleet
from ...lease import StoreLease
from ...studies import REAPER_LEASE
from ..deps import PrincipalDep, SessionDep, SettingsDep
from ..schemas import Workers
from . import API_PREFIX

router = APIRouter(prefix=API_PREFIX, tags=["workers"])


@router.get("/workers", operation_id="list_workers", response_model=Workers)
def workers(session: SessionDep, settings: SettingsDep, principal: PrincipalDep) -> Workers:
    """Every Celery worker of the deployment (from the heartbeat each one writes to the store) with its running
    cases, heartbeat ages and version, the running cases of no listed worker, and which API process reaps. Admin
    tokens only."""
    if principal is not None and not principal.admin:
        raise HTTPException(403, "listing workers needs an admin token")
    items, unattributed = fleet(session, settings.stale_after_seconds)
    lease = StoreLease.current(session, REAPER_LEASE)
    return Workers.model_validate({"items": items, "unattributed": unattributed,
                                   "reaper": lease[0] if lease else None,
                                   "reaper_lease_expires_at": lease[1] if lease else None})
