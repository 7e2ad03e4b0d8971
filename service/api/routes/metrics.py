"""Reference data of the API as data, for clients and the dashboard: the metric catalogue (solver/registry.py), each
metric with its quantity, SI unit and display unit, concrete names resolved; the states of studies and cases; the
solver model's JSON schema."""

from __future__ import annotations

import dataclasses
from functools import cache
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query

from solver.model import Model
from solver.registry import UnknownMetricError, catalogue, describe

from ...states import CASE_FINISHED, CASE_STATES, STUDY_FINISHED, STUDY_STATES
from ..deps import METRICS_PATTERN, PrincipalDep, declared
from ..schemas import MetricInfo, States
from . import API_PREFIX

router = APIRouter(prefix=API_PREFIX, tags=["metrics"])


@router.get("/metrics", operation_id="list_metrics", response_model=list[MetricInfo])
async def list_metrics(
    principal: PrincipalDep,
    name: Annotated[str, Query(description="Comma-separated concrete metric names: the registry entry of each, in "
                               "this order, with `name` set and its quantity and description filled in (e.g. "
                               "'Rail vertical acceleration, left rail at A'); empty: the whole catalogue",
                               json_schema_extra=declared(METRICS_PATTERN))] = "",
) -> list[MetricInfo]:
    """Metric name patterns ({i} span, {direction} vertical|lateral, {side} left|right, {point}, {k} axle), each with
    its quantity, SI unit, display unit and factor, filter, window and standard (docs/metrics.md is generated from
    the same registry); or, with `name`, the entries of concrete names."""
    if not name:
        return [MetricInfo(**dataclasses.asdict(spec)) for spec in catalogue()]
    out = []
    for one in name.split(","):
        try:
            out.append(MetricInfo(name=one, **dataclasses.asdict(describe(one))))
        except UnknownMetricError as error:
            raise HTTPException(422, f"name: {error}") from None
    return out


@router.get("/states", operation_id="list_states", response_model=States)
async def list_states(principal: PrincipalDep) -> States:
    """The states of studies and of cases, and which of them are finished (a study or case in one of those changes
    only by a retry)."""
    return States.model_validate({
        "study": {"all": list(STUDY_STATES), "finished": list(STUDY_FINISHED)},
        "case": {"all": list(CASE_STATES), "finished": list(CASE_FINISHED)},
    })


@cache
def _model_schema() -> dict[str, Any]:
    return Model.model_json_schema()


@router.get("/model-schema", operation_id="get_model_schema", response_model=dict[str, Any])
async def model_schema(principal: PrincipalDep) -> dict[str, Any]:
    """JSON Schema of the solver model a study's `base` and `axes` paths refer to; each numeric field's description
    ends in its SI unit ("Train speed, m/s"). A study's axis units as data: GET /studies/{id}, `axis_units`."""
    return _model_schema()
