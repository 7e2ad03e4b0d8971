"""Figures of a study as PNG or SVG."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query
from fastapi.responses import Response

from ...ids import case_id_of
from ...plots import FORMATS, KINDS, render_plot
from ..deps import PrincipalDep, SessionDep, study_or_404
from . import API_PREFIX

router = APIRouter(prefix=API_PREFIX, tags=["plots"])


@router.get("/studies/{study_id}/plots/{kind}", operation_id="get_study_plot", response_class=Response,
            responses={200: {"content": {t: {"schema": {"type": "string", "format": "binary"}} for t in FORMATS.values()},
                             "description": "The figure"}})
def get_plot(study_id: str, kind: Annotated[Literal[KINDS], Path(description="Kind of figure")],  # type: ignore[valid-type]
             session: SessionDep, principal: PrincipalDep,
             metric: Annotated[str | None, Query(description="Metric (docs/metrics.md)")] = None,
             format: Annotated[Literal["png", "svg"], Query(description="png or svg")] = "png",
             speed: Annotated[float | None, Query(gt=0, description="sleepers: speed of the cases, m/s")] = None,
             x_axis: Annotated[str, Query(description="heatmap: axis along x")] = "train.speed",
             y_axis: Annotated[str, Query(description="heatmap: axis along y")] = "unsupported_sleepers",
             case: Annotated[str | None, Query(description="history: defect case id (default: the worst)")] = None,
             channel: Annotated[str | None, Query(description="history: stored channel (default: metric)")] = None):
    """Peak vs speed, peak vs number of unsupported sleepers, amplification heat map, or a time history."""
    study = study_or_404(session, study_id, principal)
    if case is not None:  # its id or the start of it; an unknown one is named by the plot
        case = case_id_of(session, case, study_id=study.id, field="case") or case
    data = render_plot(session, study, kind, format, metric, speed, x_axis, y_axis, case, channel)
    return Response(data, media_type=FORMATS[format])
