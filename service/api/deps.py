"""Dependencies of the routes: settings, executor, a request's DB session, the caller, shared query filters."""

from __future__ import annotations

import asyncio
import base64
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from ..auth import Principal, authenticate
from ..config import Settings
from ..db.models import CASE_STATES, STUDY_STATES, Case, Study
from ..db.queries import case_filters, visible_case, visible_study
from ..db.session import session_factory, session_scope
from ..executor import Executor
from ..filters import check_case_filters, check_states, split
from ..ids import case_id_of, study_id_of


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_executor(request: Request) -> Executor | None:
    return request.app.state.executor


ExecutorDep = Annotated[Executor | None, Depends(get_executor)]


def get_session(settings: SettingsDep) -> Iterator[Session]:
    """One session per request, closed as soon as the route returns (never held while a response streams)."""
    session = session_factory(settings.database_url)()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session, scope="function")]

bearer = HTTPBearer(auto_error=False, description="An API token ('ttbi token create --name NAME'); required when "
                    "the server runs with TTBI_AUTH_REQUIRED=true")


def _authenticate(url: str, secret: str) -> Principal | None:
    with session_scope(url) as session:
        return authenticate(session, secret)


async def get_principal(settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None,
                                                                      Depends(bearer)]) -> Principal | None:
    """The caller's token, required when the app runs with auth (None when it runs open). Looked up in a session of
    its own, so that no route (an event stream above all) keeps a connection for the token check; async, so that
    open mode costs no thread hand-over."""
    if not settings.auth_required:
        return None
    if credentials is None or not credentials.credentials.strip():
        raise HTTPException(401, "this server requires a bearer token: 'Authorization: Bearer <token>' "
                            "(an administrator creates one with 'ttbi token create --name NAME')",
                            headers={"WWW-Authenticate": "Bearer"})
    principal = await asyncio.to_thread(_authenticate, settings.database_url, credentials.credentials.strip())
    if principal is None:
        raise HTTPException(401, "the token is unknown or revoked", headers={"WWW-Authenticate": "Bearer"})
    return principal


PrincipalDep = Annotated[Principal | None, Depends(get_principal)]


def owner_filter(principal: Principal | None) -> str | None:
    """The owner whose studies the caller sees; None: every study (open mode, admins)."""
    return None if principal is None or principal.admin else principal.owner


def study_or_404(session: Session, study_id: str, principal: Principal | None) -> Study:
    """The study with this id or id prefix (service/ids.py); an ambiguous prefix raises AmbiguousId (422)."""
    owner = owner_filter(principal)
    resolved = study_id_of(session, study_id, owner)
    study = visible_study(session, resolved, owner) if resolved is not None else None
    if study is None:  # another owner's study does not exist for the caller
        raise HTTPException(404, f"no study with id {study_id}")
    return study


def case_or_404(session: Session, case_id: str, principal: Principal | None) -> Case:
    owner = owner_filter(principal)
    resolved = case_id_of(session, case_id, owner)
    case = visible_case(session, resolved, owner) if resolved is not None else None
    if case is None:
        raise HTTPException(404, f"no case with id {case_id}")
    return case


def states_of(text: str | None, allowed: tuple[str, ...], field: str = "state") -> list[str] | None:
    """A comma-separated list of states, each one of `allowed` (FilterError, a 422 listing them, otherwise)."""
    return check_states(field, text, allowed)


StudyStates = tuple(STUDY_STATES)


@dataclass
class CaseFilters:
    """The case filters of a request, parsed; `where` checks them against the study and gives the SQL clauses."""

    labels: dict[str, str]
    ranges: dict[str, tuple[float | None, float | None]]
    range_keys: list[tuple[str, str]]  # (prefix, path) as given, to name the filter in an error
    states: list[str] | None
    speed_min: float | None
    speed_max: float | None
    defects: list[str] | None

    def where(self, session: Session, study_id: str | None, owner: str | None = None) -> list:
        """WHERE clauses; a filter naming an axis, label or defect that the study (or, across studies, the caller's
        studies) does not have raises FilterError listing the valid ones."""
        check_case_filters(session, study_id, self.labels, self.range_keys, self.defects, owner)
        return case_filters(self.labels, ",".join(self.states) if self.states else None, self.speed_min,
                            self.speed_max, self.defects, self.ranges)


def case_filter_clauses(
    request: Request,
    state: Annotated[str | None, Query(description=f"Comma-separated case states ({', '.join(CASE_STATES)})")] = None,
    speed_min: Annotated[float | None, Query(description="Lowest train speed, m/s")] = None,
    speed_max: Annotated[float | None, Query(description="Highest train speed, m/s")] = None,
    defect: Annotated[str | None, Query(description="Comma-separated defect labels ('intact' for baselines)")] = None,
) -> CaseFilters:
    """The case filters shared by cases, amplification and results: state, speed range, defect IN list, and any axis
    by label (param.PATH=a,b) or by numeric range of its values (min.PATH=x, max.PATH=y)."""
    labels = {k[6:]: v for k, v in request.query_params.items() if k.startswith("param.")}
    ranges: dict[str, tuple[float | None, float | None]] = {}
    range_keys: list[tuple[str, str]] = []
    for key, value in request.query_params.items():
        for prefix, slot in (("min.", 0), ("max.", 1)):
            if key.startswith(prefix):
                try:
                    number = float(value)
                except ValueError:
                    raise HTTPException(422, f"{key}: '{value}' is not a number") from None
                bounds = list(ranges.get(key[4:], (None, None)))
                bounds[slot] = number
                ranges[key[4:]] = (bounds[0], bounds[1])
                range_keys.append((prefix, key[4:]))
    return CaseFilters(labels, ranges, range_keys, check_states("state", state, CASE_STATES), speed_min, speed_max,
                       split(defect) or None)


CaseFiltersDep = Annotated[CaseFilters, Depends(case_filter_clauses)]


def encode_cursor(*keys: str) -> str:
    """An opaque keyset cursor: the sort key of the last item of a page."""
    return base64.urlsafe_b64encode("|".join(keys).encode()).decode()


def decode_cursor(cursor: str, parts: int) -> list[str]:
    try:
        keys = base64.urlsafe_b64decode(cursor.encode()).decode().split("|")
    except Exception:
        raise HTTPException(400, "invalid cursor: pass back a next_cursor of this list") from None
    if len(keys) != parts:
        raise HTTPException(400, "invalid cursor: pass back a next_cursor of this list")
    return keys
