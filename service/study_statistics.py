"""The statistics and the sensitivity of a sampled study's metric, per grid point: the one place that reads the store
for them (service/db/queries.py: sampled_values) and runs the estimators (service/statistics.py: grid_statistics).

The API (GET /studies/{id}/statistics and /sensitivity), the CLI (ttbi stats, ttbi sensitivity: on the local store
through this module, on a server through the API), the CSV files (service/exports.py) and the figures
(service/plots.py) all take the dictionaries made here, so they show the same numbers. Values are in SI units: a
peak in its metric's unit (solver/registry.py), an amplification factor and a probability dimensionless; a value
that cannot be estimated (the standard deviation of one sample) is None, null in JSON.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from .sampling import Sampling, describe_rows, extends_by_prefix, row_count

if TYPE_CHECKING:
    from sqlalchemy.orm import Session

    from .db.models import Study
    from .statistics import Estimate, GridPointStatistics

# Imported by the API at start, so service/statistics.py (scipy.stats, a second to import) is loaded on first use.
OF = ("peak", "amplification")
CONFIDENCE = 0.95  # = service.statistics.CONFIDENCE
PERCENTILES = (5.0, 50.0, 95.0)  # = service.statistics.PERCENTILES
# SALib's intervals of Sobol' indices and μ* are ± z × the standard deviation of its bootstrap replicates: 500 give
# that deviation within about 3 % (1/√(2·500)) at a quarter of the cost of 2000 (0.4 s per grid point of a
# 1024-sample Saltelli design of 3 fields).
SENSITIVITY_RESAMPLES = 500
MAX_PERCENTILES = 20
USER_THRESHOLD = "given threshold"


class StatisticsError(ValueError):
    """Statistics that cannot be given for this study or request; `field` names the parameter at fault."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


def sampling_of(study: Study) -> Sampling:
    """The study's sampling section; StatisticsError naming study_id for a study without one."""
    section = (study.definition or {}).get("sampling")
    if not section:
        raise StatisticsError(
            "study_id",
            f"study '{study.name}' ({study.id[:8]}) is not sampled: it has no 'sampling' section, so its cases have no "
            "distribution to describe (docs/study.md, 'Sampled fields'); its peaks and factors are in 'ttbi results' "
            "and 'ttbi amplification'",
        )
    return Sampling.model_validate(section)


def parse_percentiles(text: str | None) -> list[float]:
    """'5,50,95' -> [5.0, 50.0, 95.0] (None or '': the default); StatisticsError naming 'percentiles' otherwise."""
    if text is None or not text.strip():
        return list(PERCENTILES)
    found = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise StatisticsError("percentiles", f"'{item}' is not a number; give percentiles as 5,50,95") from None
        if not 0.0 <= value <= 100.0:
            raise StatisticsError("percentiles", f"{item} is outside 0..100; give percentiles as 5,50,95")
        found.append(value)
    if len(found) > MAX_PERCENTILES:
        raise StatisticsError("percentiles", f"{len(found)} percentiles; at most {MAX_PERCENTILES}")
    return sorted(set(found))


def check_request(of: str, confidence: float, threshold: float | None = None) -> None:
    """StatisticsError naming the parameter of a request the estimators cannot take."""
    if of not in OF:
        raise StatisticsError("of", f"'{of}' is not allowed; allowed: {', '.join(OF)}")
    if not (isinstance(confidence, int | float) and 0.5 <= confidence < 1.0):
        raise StatisticsError("confidence", f"{confidence!r} is outside 0.5 ≤ confidence < 1 (e.g. 0.95)")
    if threshold is not None and not math.isfinite(threshold):
        raise StatisticsError("threshold", "not a finite number")


def _number(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def _estimate(estimate: Estimate) -> dict[str, float | None]:
    return {"value": _number(estimate.value), "low": _number(estimate.low), "high": _number(estimate.high)}


def value_unit(metric: str, of: str) -> tuple[str, str, float]:
    """(SI unit, display unit, display factor) of the values: the metric's for a peak, '-' for a factor."""
    from solver.registry import UnknownMetricError, describe

    if of == "amplification":
        return "-", "-", 1.0
    try:
        spec = describe(metric)
    except UnknownMetricError:
        return "-", "-", 1.0
    return spec.unit, spec.display_unit, spec.display_factor


def _fields(sampling: Sampling) -> list[dict[str, Any]]:
    """The sampled fields with their SI units and distributions, as the study gave them."""
    from solver.model_doc import field_unit

    return [
        {"path": path, "unit": field_unit(path) or "", "distribution": distribution.model_dump(exclude_none=True)}
        for path, distribution in sampling.distributions.items()
    ]


def sampling_summary(sampling: Sampling) -> dict[str, Any]:
    return {
        "analysis": sampling.analysis,
        "design": sampling.design_used,
        "samples": sampling.samples,
        "rows": row_count(sampling),
        "rows_text": describe_rows(sampling),
        "seed": sampling.seed,
        "fields": _fields(sampling),
    }


def _check_metric(metric: str, known_metrics: Callable[[], list[str]]) -> None:
    from solver.registry import UnknownMetricError, check_names

    try:
        check_names([metric], known_metrics(), "metric")
    except UnknownMetricError as error:
        raise StatisticsError("metric", str(error)) from None


def _known_metrics(session: Session, study_id: str) -> Callable[[], list[str]]:
    def names() -> list[str]:
        from .db.queries import study_models
        from .study import names_of_models

        return names_of_models(study_models(session, study_id))[0]

    return names


def grid_labels(study: Study) -> list[str]:
    """The labels of a sampled study's cases that name its grid point, sorted: its axes, irregularity.seed with
    `seeds`, and the defect axis (which an added intact baseline carries); the others are the sample and the sampled
    fields (service/study.py: expand)."""
    from .study import DEFECT_AXIS

    definition = study.definition or {}
    paths = {*(definition.get("axes") or {}), DEFECT_AXIS}
    if definition.get("seeds"):
        paths.add("irregularity.seed")
    return sorted(paths)


def _key(point: dict[str, str]) -> tuple:
    return tuple(sorted(point.items()))


class _Rows:
    """A study's rows for one metric (queries.sampled_values) grouped by grid point: [(grid point, {design row:
    value})] in the order the grid points first appear, each grid point's first case (whose model gives the deck
    type) and speed (None when the speed is sampled)."""

    def __init__(self, session: Session, study: Study, sampling: Sampling, metric: str, of: str, filters: list | None):
        from .db.queries import case_speeds, sampled_values

        labels = grid_labels(study)
        rows = row_count(sampling)
        groups: dict[tuple, tuple[dict[str, str], dict[int, float]]] = {}
        by_labels: dict[tuple, dict[int, float]] = {}  # the labels as the query gives them -> the group's values
        self.first: dict[tuple, str] = {}
        self.valued = 0
        for case_id, found, sample, value in sampled_values(session, study.id, metric, of, labels, filters):
            values = by_labels.get(found)
            if values is None:  # a grid point's first case (every sample of it has the same labels)
                key = tuple((path, label) for path, label in zip(labels, found, strict=True) if label is not None)
                if key not in groups:
                    groups[key] = (dict(key), {})
                    self.first[key] = case_id
                values = by_labels[found] = groups[key][1]
            if value is None or not math.isfinite(value):
                continue
            index = int(sample) if sample is not None and sample.isdigit() else -1
            if not 0 <= index < rows:
                raise ValueError(f"case {case_id} is not a sample of this study's design (rows 0..{rows - 1})")
            values[index] = float(value)
            self.valued += 1
        self.groups = list(groups.values())
        speeds = {} if "train.speed" in sampling.distributions else case_speeds(session, list(self.first.values()))
        self.speeds = {key: speeds.get(case_id) for key, case_id in self.first.items()}

    def speed(self, point: dict[str, str]) -> float | None:
        return self.speeds.get(_key(point))


def _thresholds(session: Session, rows: _Rows, metric: str, of: str, threshold: float | None):
    """The thresholds of a grid point: the standards' for a peak (the deck acceleration limit of its deck type) and
    the user's, as a function of the grid point."""
    from .db.queries import models_of
    from .statistics import DECK_METRIC_PREFIX, standard_thresholds

    given = [(float(threshold), USER_THRESHOLD)] if threshold is not None else []
    if of != "peak":
        return lambda point: given
    if not metric.startswith(DECK_METRIC_PREFIX):
        standard = standard_thresholds(metric)
        return lambda point: [*standard, *given]
    models = models_of(session, list(rows.first.values()))
    deck = {key: ((models.get(case_id) or {}).get("bridge") or {}).get("deck_type") for key, case_id in rows.first.items()}
    return lambda point: [*standard_thresholds(metric, deck.get(_key(point))), *given]


def _grid(
    session: Session,
    study: Study,
    metric: str,
    of: str,
    confidence: float,
    filters: list | None,
    known_metrics: Callable[[], list[str]] | None,
    threshold: float | None = None,
    percentiles: Sequence[float] = PERCENTILES,
    describe: bool = True,
    analyse: bool = True,
    resamples: int | None = None,
) -> tuple[Sampling, _Rows, list[GridPointStatistics]]:
    from .statistics import grouped_statistics

    sampling = sampling_of(study)
    check_request(of, confidence, threshold)
    rows = _Rows(session, study, sampling, metric, of, filters)
    if not rows.valued:  # an unknown name, or no values yet
        _check_metric(metric, known_metrics or _known_metrics(session, study.id))
    thresholds = _thresholds(session, rows, metric, of, threshold)
    found = grouped_statistics(
        sampling,
        rows.groups,
        thresholds=thresholds,
        percentiles=percentiles,
        confidence=confidence,
        describe=describe,
        analyse=analyse,
        **({"resamples": resamples} if resamples is not None else {}),
    )
    return sampling, rows, found


def _reason(session: Session, study: Study, metric: str, of: str, found: list[GridPointStatistics], part: str) -> str | None:
    """Why no grid point has statistics (`part` 'summary' or 'sensitivity'), in one sentence; None when one has."""
    from .db.queries import amplification_unavailable, counts

    if any(getattr(point, part) is not None for point in found):
        return None
    if of == "amplification" and not found:
        return amplification_unavailable(session, study.id, metric)
    if not found:
        return "no case matches the filters"
    states = ", ".join(f"{n} {state}" for state, n in counts(session, study.id).items() if n)
    notes = sorted({note for point in found for note in point.notes})
    return (
        f"no grid point has {'statistics' if part == 'summary' else 'indices'} of {metric} yet"
        + (f" ({'; '.join(notes)})" if notes else "")
        + f"; the study's cases: {states}"
    )


def _point(rows: _Rows, point: GridPointStatistics) -> dict[str, Any]:
    """The fields of every grid point (service/api/schemas.py: GridPointBase), in its order."""
    return {
        "grid_point": point.grid_point,
        "speed": rows.speed(point.grid_point),
        "design_rows": point.design_rows,
        "missing": point.missing,
        "notes": point.notes,
    }


def _header(study: Study, metric: str, of: str, confidence: float, sampling: Sampling) -> dict[str, Any]:
    """The leading fields of every body here (service/api/schemas.py: StatisticsBase), in its order; `reason`
    follows."""
    unit, display_unit, display_factor = value_unit(metric, of)
    return {"study_id": study.id, "metric": metric, "of": of, "unit": unit, "display_unit": display_unit,
            "display_factor": display_factor, "confidence": confidence, "sampling": sampling_summary(sampling)}


def _described(point: GridPointStatistics) -> dict[str, Any]:
    """The descriptive fields of a grid point (service/api/schemas.py: GridPointStatistics): samples, summary,
    exceedances."""
    summary = point.summary
    return {
        "samples": summary.samples if summary is not None else 0,
        "summary": None
        if summary is None
        else {
            "interval_method": summary.interval_method,
            "mean": _estimate(summary.mean),
            "std": _estimate(summary.std),
            "percentiles": {name: _estimate(e) for name, e in summary.percentiles.items()},
            "characteristic": _estimate(summary.characteristic),
        },
        "exceedances": [
            {
                "threshold": e.threshold,
                "source": e.source,
                "samples": e.samples,
                "exceeding": e.exceeding,
                "method": e.method,
                "probability": _estimate(e.probability),
            }
            for e in point.exceedances
        ],
    }


def _analysed(point: GridPointStatistics) -> dict[str, Any]:
    """The sensitivity fields of a grid point (service/api/schemas.py: GridPointSensitivity): sobol, morris."""
    from .statistics import MorrisScreening, SobolIndices

    found = point.sensitivity
    sobol = morris = None
    if isinstance(found, SobolIndices):
        sobol = {
            "base_samples": found.base_samples,
            "first_order": {k: _estimate(e) for k, e in found.first_order.items()},
            "total": {k: _estimate(e) for k, e in found.total.items()},
            "second_order": None
            if found.second_order is None
            else {a: {b: _estimate(e) for b, e in row.items()} for a, row in found.second_order.items()},
        }
    elif isinstance(found, MorrisScreening):
        morris = {
            "trajectories": found.trajectories,
            "mu": {k: _number(v) for k, v in found.mu.items()},
            "mu_star": {k: _estimate(e) for k, e in found.mu_star.items()},
            "sigma": {k: _number(v) for k, v in found.sigma.items()},
        }
    return {"sobol": sobol, "morris": morris}


def study_statistics(
    session: Session,
    study: Study,
    metric: str,
    of: str = "peak",
    percentiles: Sequence[float] = PERCENTILES,
    threshold: float | None = None,
    confidence: float = CONFIDENCE,
    filters: list | None = None,
    known_metrics: Callable[[], list[str]] | None = None,
) -> dict[str, Any]:
    """Per grid point of a sampled study, the statistics of `metric` (its peaks, or with of='amplification' the
    factors of the defect cases over their twin baselines): the mean, std, percentiles and characteristic value with
    their intervals, and the probability of exceeding the standards' thresholds (of the deck type of the grid point's
    model) and `threshold` (SI units of the values). StatisticsError names the parameter it cannot take."""
    from .statistics import CHARACTERISTIC_FRACTILE

    sampling, rows, found = _grid(
        session, study, metric, of, confidence, filters, known_metrics, threshold, percentiles, analyse=False
    )
    items = [{**_point(rows, point), **_described(point)} for point in found]
    return {
        **_header(study, metric, of, confidence, sampling),
        "reason": _reason(session, study, metric, of, found, "summary"),
        "percentiles": [float(q) for q in percentiles],
        "characteristic_fractile": CHARACTERISTIC_FRACTILE,
        "threshold": _number(threshold),
        "items": items,
    }


def study_sensitivity(
    session: Session,
    study: Study,
    metric: str,
    of: str = "peak",
    confidence: float = CONFIDENCE,
    filters: list | None = None,
    known_metrics: Callable[[], list[str]] | None = None,
) -> dict[str, Any]:
    """Per grid point of a sampled study drawn for an analysis, the sensitivity of `metric` (peaks or factors) to
    its sampled fields: Sobol' indices S1, ST (and S2) with their intervals, or Morris's μ, μ* (with its interval)
    and σ in the values' unit per unit of probability. StatisticsError names study_id for a study drawn for no
    analysis."""
    sampling = sampling_of(study)
    if sampling.analysis == "none":
        raise StatisticsError(
            "study_id",
            f"study '{study.name}' was drawn for statistics only (sampling.analysis: none): Sobol' indices need "
            "analysis 'sobol' (a Saltelli design), Morris screening analysis 'morris' (docs/study.md, 'Sampled "
            "fields'); its statistics are in 'ttbi stats' and GET /studies/{id}/statistics",
        )
    sampling, rows, found = _grid(
        session, study, metric, of, confidence, filters, known_metrics, describe=False, resamples=SENSITIVITY_RESAMPLES
    )
    items = [{**_point(rows, point), **_analysed(point)} for point in found]
    return {
        **_header(study, metric, of, confidence, sampling),
        "reason": _reason(session, study, metric, of, found, "sensitivity"),
        "analysis": sampling.analysis,
        "items": items,
    }


COUNT_OF = {"none": "samples", "sobol": "base samples", "morris": "trajectories"}


def study_convergence(
    session: Session,
    study: Study,
    metric: str,
    of: str = "peak",
    percentiles: Sequence[float] = PERCENTILES,
    threshold: float | None = None,
    confidence: float = CONFIDENCE,
    filters: list | None = None,
    known_metrics: Callable[[], list[str]] | None = None,
) -> dict[str, Any]:
    """Per grid point of a sampled study, its statistics and (for a study drawn for an analysis) its sensitivity
    from the first n samples, for n = 4, 8, 16, ... and the study's N (base samples of a Saltelli design,
    trajectories of a Morris one; service/statistics.py: sample_counts): whether N samples are enough shows as
    estimates that stop moving and intervals that narrow. The fields of each step are those of study_statistics
    and study_sensitivity. StatisticsError names the parameter it cannot take."""
    from .statistics import CHARACTERISTIC_FRACTILE, convergence_statistics, first_samples, sample_counts

    sampling = sampling_of(study)
    check_request(of, confidence, threshold)
    rows = _Rows(session, study, sampling, metric, of, filters)
    if not rows.valued:
        _check_metric(metric, known_metrics or _known_metrics(session, study.id))
    thresholds = _thresholds(session, rows, metric, of, threshold)
    counts = sample_counts(sampling)
    described = convergence_statistics(
        sampling,
        rows.groups,
        counts,
        thresholds=thresholds,
        percentiles=percentiles,
        confidence=confidence,
        describe=sampling.analysis != "morris",
        analyse=False,
    )
    analysed = (
        convergence_statistics(
            sampling,
            rows.groups,
            counts,
            confidence=confidence,
            describe=False,
            analyse=True,
            resamples=SENSITIVITY_RESAMPLES,
        )
        if sampling.analysis != "none"
        else [(n, [None] * len(points)) for n, points in described]
    )
    full = described[-1][1]
    # A Morris design has no distribution to describe: its reason is that of its screening.
    reason_of = (analysed[-1][1], "sensitivity") if sampling.analysis == "morris" else (full, "summary")
    items = [{**_point(rows, point), "steps": []} for point in full]
    for (n, points), (_, sensitivities) in zip(described, analysed, strict=True):
        design_rows = row_count(first_samples(sampling, n))
        for item, point, sensitivity in zip(items, points, sensitivities, strict=True):
            described_fields = _described(point)
            step = {
                "samples": n,
                "design_rows": design_rows,
                "missing": point.missing,
                "values": described_fields.pop("samples"),
                **described_fields,
            }
            step.update(_analysed(sensitivity) if sensitivity is not None else {"sobol": None, "morris": None})
            item["steps"].append(step)
    return {
        **_header(study, metric, of, confidence, sampling),
        "reason": _reason(session, study, metric, of, *reason_of),
        "analysis": sampling.analysis,
        "count_of": COUNT_OF[sampling.analysis],
        "counts": counts,
        "extends_by_prefix": extends_by_prefix(sampling),
        "percentiles": [float(q) for q in percentiles],
        "characteristic_fractile": CHARACTERISTIC_FRACTILE,
        "threshold": _number(threshold),
        "items": items,
    }


def sample_values(
    session: Session,
    study: Study,
    metric: str,
    of: str = "peak",
    threshold: float | None = None,
    filters: list | None = None,
    known_metrics: Callable[[], list[str]] | None = None,
) -> list[dict[str, Any]]:
    """Per grid point the values its statistics describe (the rows that are samples of the distributions, in design
    order; service/statistics.py: sample_rows) with its speed and thresholds, for figures of the distribution:
    [{grid_point, speed, values (SI, a list), thresholds [(value, source)]}]. A Morris design has none (its rows lie
    on the level grid): StatisticsError naming study_id."""
    from .statistics import sample_rows

    sampling = sampling_of(study)
    check_request(of, CONFIDENCE, threshold)
    if sampling.analysis == "morris":
        raise StatisticsError(
            "study_id",
            "a Morris design's rows lie on its level grid, not samples of the distributions: it has no distribution "
            "to draw (its screening: ttbi sensitivity, the morris figure)",
        )
    rows = _Rows(session, study, sampling, metric, of, filters)
    if not rows.valued:
        _check_metric(metric, known_metrics or _known_metrics(session, study.id))
    thresholds = _thresholds(session, rows, metric, of, threshold)
    described = sample_rows(sampling).tolist()
    out = []
    for point, values in rows.groups:
        chosen = [values[i] for i in described if i in values]
        if chosen:
            out.append(
                {"grid_point": point, "speed": rows.speed(point), "values": chosen, "thresholds": list(thresholds(point))}
            )
    return out
