"""Statistics and sensitivity of a sampled study's metric, per grid point (service/study_statistics.py)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse, PlainTextResponse

from ...exports import convergence_csv, sensitivity_csv, statistics_csv
from ...study_statistics import parse_percentiles, study_convergence, study_sensitivity, study_statistics
from ..deps import METRIC_PATTERN, CaseFiltersDep, PrincipalDep, SessionDep, declared, study_or_404
from ..schemas import StudyConvergence, StudySensitivity, StudyStatistics
from . import API_PREFIX
from .results import CSV, study_peak_names

router = APIRouter(prefix=API_PREFIX, tags=["statistics"])
NUMBER = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
PERCENTILES_PATTERN = rf"^{NUMBER}(?:,{NUMBER})*$"

MetricQuery = Annotated[
    str, Query(min_length=1, description="Metric name (docs/metrics.md)", json_schema_extra=declared(METRIC_PATTERN))
]
OfQuery = Annotated[
    Literal["peak", "amplification"],
    Query(
        description="peak: the peaks of every case; amplification: the factors of the defect cases over their twin "
        "intact baselines"
    ),
]
ConfidenceQuery = Annotated[
    float, Query(ge=0.5, lt=1.0, allow_inf_nan=False, description="Confidence level of the intervals")
]
FormatQuery = Annotated[Literal["json", "csv"], Query(description="json or csv")]


PercentilesQuery = Annotated[
    str, Query(description="Comma-separated percentiles, 0..100", json_schema_extra=declared(PERCENTILES_PATTERN))
]
ThresholdQuery = Annotated[
    float | None,
    Query(
        allow_inf_nan=False,
        description="A threshold of your own, in the SI unit of the values (the metric's for peaks, dimensionless "
        "for factors): the probability of exceeding it",
    ),
]


@router.get(
    "/studies/{study_id}/statistics", operation_id="get_study_statistics", response_model=StudyStatistics, responses=CSV
)
def get_statistics(
    study_id: str,
    session: SessionDep,
    principal: PrincipalDep,
    filters: CaseFiltersDep,
    metric: MetricQuery,
    of: OfQuery = "peak",
    percentiles: PercentilesQuery = "5,50,95",
    threshold: ThresholdQuery = None,
    confidence: ConfidenceQuery = 0.95,
    format: FormatQuery = "json",
):
    """Per grid point of a sampled study: mean, std, percentiles and EN 1990 characteristic value with their
    intervals, and the probability of exceeding the standards' limit and `threshold`; the case filters of
    /studies/{id}/cases apply. 422 for a study that is not sampled."""
    study = study_or_404(session, study_id, principal)
    body = study_statistics(
        session,
        study,
        metric,
        of,
        parse_percentiles(percentiles),
        threshold,
        confidence,
        filters.where(session, study.id),
        lambda: study_peak_names(session, study.id),
    )
    if format == "csv":
        return PlainTextResponse(statistics_csv(body), media_type="text/csv")
    # The body is made in the response model's shape (tests/test_api_statistics.py checks it field for field); sent
    # as it is, without FastAPI validating its ~30 intervals per grid point again (50 ms for 100 grid points).
    return JSONResponse(body)


@router.get(
    "/studies/{study_id}/sensitivity", operation_id="get_study_sensitivity", response_model=StudySensitivity, responses=CSV
)
def get_sensitivity(
    study_id: str,
    session: SessionDep,
    principal: PrincipalDep,
    filters: CaseFiltersDep,
    metric: MetricQuery,
    of: OfQuery = "peak",
    confidence: ConfidenceQuery = 0.95,
    format: FormatQuery = "json",
):
    """Per grid point of a study drawn for an analysis (sampling.analysis sobol or morris): Sobol' indices S1, ST
    (S2) or Morris's μ, μ* and σ of each sampled field, with their intervals. 422 for a study that is not sampled or
    drawn for no analysis."""
    study = study_or_404(session, study_id, principal)
    body = study_sensitivity(
        session, study, metric, of, confidence, filters.where(session, study.id), lambda: study_peak_names(session, study.id)
    )
    if format == "csv":
        return PlainTextResponse(sensitivity_csv(body), media_type="text/csv")
    return JSONResponse(body)


@router.get(
    "/studies/{study_id}/convergence", operation_id="get_study_convergence", response_model=StudyConvergence,
    responses=CSV,
)
def get_convergence(
    study_id: str,
    session: SessionDep,
    principal: PrincipalDep,
    filters: CaseFiltersDep,
    metric: MetricQuery,
    of: OfQuery = "peak",
    percentiles: PercentilesQuery = "5,50,95",
    threshold: ThresholdQuery = None,
    confidence: ConfidenceQuery = 0.95,
    format: FormatQuery = "json",
):
    """Per grid point of a sampled study, the statistics of /statistics (and of a study drawn for an analysis the
    indices of /sensitivity) from its first n samples, n = 4, 8, 16, ... and its N: whether N is enough. The case
    filters of /studies/{id}/cases apply. 422 for a study that is not sampled."""
    study = study_or_404(session, study_id, principal)
    body = study_convergence(
        session,
        study,
        metric,
        of,
        parse_percentiles(percentiles),
        threshold,
        confidence,
        filters.where(session, study.id),
        lambda: study_peak_names(session, study.id),
    )
    if format == "csv":
        return PlainTextResponse(convergence_csv(body), media_type="text/csv")
    return JSONResponse(body)
