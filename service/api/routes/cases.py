"""Cases of a study: list with filters, one case with its peaks, its stored time histories."""

from __future__ import annotations

import io
from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import PlainTextResponse

from ... import csvsafe
from ...db.queries import case_page, case_row, peaks_of, series_of, warnings_of
from ...filters import check_channels, split
from ..deps import (
    CASE_CURSOR_PATTERN,
    CHANNELS_PATTERN,
    INVALID_CURSOR,
    CaseFiltersDep,
    PrincipalDep,
    SessionDep,
    case_or_404,
    declared,
    matches,
    or_empty,
    study_or_404,
)
from ..schemas import Case, CaseDetail, CaseSeries, Page
from . import API_PREFIX

router = APIRouter(prefix=API_PREFIX, tags=["cases"])
CSV = {200: {"content": {"text/csv": {"schema": {"type": "string"}}}, "description": "JSON, or CSV with format=csv"}}


@router.get("/studies/{study_id}/cases", operation_id="list_cases", response_model=Page[Case])
def list_cases(study_id: str, session: SessionDep, principal: PrincipalDep, filters: CaseFiltersDep,
               cursor: Annotated[str, Query(description="next_cursor of the previous page",
                                            json_schema_extra=declared(or_empty(CASE_CURSOR_PATTERN)))] = "",
               limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> Page[Case]:
    """Cases in study order; filters `state`, `speed_min`, `speed_max`, `defect`, `param.<axis>=a,b`,
    `min.<axis>=x`, `max.<axis>=y`."""
    study = study_or_404(session, study_id, principal)
    if cursor and not matches(CASE_CURSOR_PATTERN, cursor):
        raise HTTPException(400, INVALID_CURSOR)
    items, following = case_page(session, study.id, filters.where(session, study.id), int(cursor or 0), limit)
    return Page[Case](items=items, next_cursor=None if following is None else str(following))


@router.get("/cases/{case_id}", operation_id="get_case", response_model=CaseDetail)
def get_case(case_id: str, session: SessionDep, principal: PrincipalDep) -> CaseDetail:
    """A case with its resolved model, peaks, timings and error."""
    case = case_or_404(session, case_id, principal)
    row, peaks = case_row(case), peaks_of(session, case)
    concerning = {name: [row["warnings"].index(w) for w in warnings_of(case.meta, name)] for name in peaks}
    return CaseDetail(**row, model=case.model, peaks=peaks, meta=case.meta,
                      peak_warnings={name: at for name, at in concerning.items() if at})


@router.get("/cases/{case_id}/series", operation_id="get_case_series", response_model=CaseSeries, responses=CSV)
def get_series(case_id: str, session: SessionDep, principal: PrincipalDep,
               channels: Annotated[str, Query(description="Comma-separated channels (default: all): 'time' and "
                                              "metric names", json_schema_extra=declared(CHANNELS_PATTERN))] = "",
               format: Annotated[Literal["json", "csv"], Query(description="json or csv")] = "json"):
    """The stored time histories of a case ('time' in s, each channel in its metric's unit)."""
    case = case_or_404(session, case_id, principal)
    asked = split(channels)
    check_channels(session, case, asked)  # an unknown channel is an error listing the stored ones
    wanted = ["time", *asked] if asked else None
    data = series_of(session, case, wanted)
    if format == "csv":
        names = list(data)
        out = io.StringIO()
        writer = csvsafe.writer(out)
        writer.writerow(names)
        writer.writerows(zip(*(data[n].tolist() for n in names), strict=False))
        return PlainTextResponse(out.getvalue(), media_type="text/csv")
    return CaseSeries(case_id=case.id, series={k: v.tolist() for k, v in data.items()})
