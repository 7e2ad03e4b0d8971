"""SQL-first store operations: the database counts, joins and filters; Python only shapes rows."""

from __future__ import annotations

import fnmatch
import functools
import json
import zlib
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import Float, and_, bindparam, cast, delete, func, null, select, text, update
from sqlalchemy import case as sql_case
from sqlalchemy.orm import Session, aliased, defer

from solver.registry import is_void_metric

from ..states import CASE_FINISHED, CASE_STATES, UNFINISHED, CaseState
from ..study import DEFECT_AXIS, MAX_LABEL, MAX_SEED, CaseSpec, StudyDefinition, StudyError, spec_key
from .models import Case, Peak, Series, Study, new_id, utcnow

RUNNING_PROGRESS_CAP = 0.99


def _check_storable(specs: list[CaseSpec]) -> None:
    """Values the store cannot keep, refused as invalid input (derived values the definition's schema cannot see)."""
    for spec in specs:
        if len(spec.defect) > MAX_LABEL or "\x00" in spec.defect:
            raise StudyError(DEFECT_AXIS, f"the label '{spec.defect[:40]}...' has {len(spec.defect)} characters; a label "
                             f"has at most {MAX_LABEL} characters and no NUL (give the values as a mapping "
                             "label -> value)")
        if not 0 <= spec.seed <= MAX_SEED:
            raise StudyError("irregularity.seed", f"{spec.seed} is out of range; a seed is 0 to {MAX_SEED}")


def create_study(session: Session, definition: StudyDefinition, specs: list[CaseSpec], owner: str | None,
                 request_id: str | None = None) -> Study:
    """Insert a study and its cases (with the id of the request that submits them); cases identical to an earlier
    success of the same owner are marked reused.

    Only the owner's own results are reused: a case another owner has computed runs again, so that neither the
    other owner's timing nor the fact that someone ran that model ever shows (a case reused at once would tell).
    """
    _check_storable(specs)
    study = Study(name=definition.name, description=definition.description, owner=owner,
                  definition=definition.model_dump(mode="json"), state="queued")
    session.add(study)
    session.flush()
    from solver.fingerprint import solver_fingerprint

    reusable: dict[str, str] = {}  # model hash -> the owner's result case
    # Only results computed by this very solver (source and numeric libraries) are reused; results stored before
    # fingerprints existed (NULL) or by another solver build never are.
    fingerprint = solver_fingerprint()
    if not definition.force:
        hashes = list({s.model_hash for s in specs})
        for chunk in range(0, len(hashes), 500):
            rows = session.execute(
                select(Case.model_hash, Case.result_case_id).join(Study, Study.id == Case.study_id)
                .where(Case.model_hash.in_(hashes[chunk : chunk + 500]), Case.state == "succeeded",
                       Case.solver_fingerprint == fingerprint,
                       Study.owner.is_(None) if owner is None else Study.owner == owner)
            ).all()
            reusable.update(rows)
    ids: dict[str, str] = {}
    cases = []
    now = utcnow()
    for position, spec in enumerate(specs):
        case = Case(study_id=study.id, position=position, params=spec.params, model=spec.model,
                    model_hash=spec.model_hash, speed=spec.speed, defect=spec.defect, seed=spec.seed,
                    is_baseline=spec.is_baseline, added_baseline=spec.added_baseline, request_id=request_id)
        case.id = new_id()
        source = reusable.get(spec.model_hash)
        if source is not None:
            case.state, case.finished_at, case.progress = "reused", now, 1.0
            case.solver_fingerprint = fingerprint
            case.result_case_id = source
        ids[spec_key(spec)] = case.id
        cases.append(case)
    for case, spec in zip(cases, specs, strict=True):
        if spec.baseline_key is not None:
            case.baseline_case_id = ids.get(spec.baseline_key)
    session.add_all(cases)
    session.flush()
    refresh_study_state(session, study.id)
    return study


def counts(session: Session, study_id: str) -> dict[str, int]:
    rows = session.execute(
        select(Case.state, func.count()).where(Case.study_id == study_id).group_by(Case.state)
    ).all()
    out = dict.fromkeys(CASE_STATES, 0)
    out.update({state: n for state, n in rows})
    return out


def refresh_study_state(session: Session, study_id: str) -> Study:
    """Derive the study's state and times from its cases' counts (one aggregate query).

    The study row is locked first, so that two cases finishing at the same moment in two transactions are
    counted one after the other (otherwise each sees the other still running and the study never ends).
    """
    study = session.execute(select(Study).where(Study.id == study_id).with_for_update()
                            .execution_options(populate_existing=True)).scalar_one()
    c = counts(session, study_id)
    total = sum(c.values())
    done = sum(c[s] for s in CASE_FINISHED)
    if c["running"] and study.started_at is None:
        study.started_at = utcnow()
    if total and done == total:
        if study.cancel_requested and c["cancelled"]:
            state = "cancelled"
        else:
            state = "failed" if c["failed"] else "succeeded"
        if study.finished_at is None or study.state != state:
            study.finished_at = utcnow()
        if study.started_at is None:
            study.started_at = study.finished_at
    else:
        state = "running" if (c["running"] or done) else "queued"
        study.finished_at = None
    if state != study.state:
        study.state = state
    study.event_seq = (study.event_seq or 0) + 1
    return study


@functools.cache
def _summary_columns() -> tuple:
    """Aggregates of a study's cases, for a GROUP BY over studies LEFT JOIN cases. Built once: SQL expressions are
    immutable, and building these eight CASE sums took most of a status request's time."""
    columns = [func.coalesce(func.sum(sql_case((Case.state == state, 1), else_=0)), 0).label(state) for state in CASE_STATES]
    # A running case counts at most RUNNING_PROGRESS_CAP: its solver may have reported every step while its peaks are
    # still computed and stored, and a study must not show 100 % before its last case is finished.
    capped = sql_case((Case.progress > RUNNING_PROGRESS_CAP, RUNNING_PROGRESS_CAP), else_=Case.progress)
    running = func.sum(sql_case((Case.state == CaseState.running, capped), else_=0.0))
    return (*columns, func.coalesce(running, 0.0).label("running_progress"))


def _summary(study: Study, c: dict[str, int], running_progress: float) -> dict[str, Any]:
    total = sum(c.values())
    done = sum(c[s] for s in CASE_FINISHED)
    progress = (done + running_progress) / total if total else 1.0
    eta = None
    if study.started_at is not None and study.finished_at is None and 0 < progress < 1:
        started = study.started_at if study.started_at.tzinfo else study.started_at.replace(tzinfo=UTC)
        elapsed = (datetime.now(UTC) - started).total_seconds()
        computed = done - c["reused"]
        if computed + running_progress > 0:
            eta = elapsed / (computed + running_progress) * (total - done - running_progress)
    return {
        "id": study.id, "name": study.name, "description": study.description, "owner": study.owner,
        "state": study.state, "counts": c, "total": total, "progress": progress,
        "created_at": study.created_at, "started_at": study.started_at, "finished_at": study.finished_at,
        "eta_seconds": eta, "cancel_requested": study.cancel_requested,
    }


def study_summaries(session: Session, where: list | None = None, limit: int | None = None) -> list[tuple[Study, dict]]:
    """Studies (newest first) with their summaries, in one query: the page of studies is chosen first, then its
    cases are counted by state in the same statement."""
    page = select(Study.id).where(*(where or [])).order_by(Study.created_at.desc(), Study.id.desc())
    if limit is not None:
        page = page.limit(limit)
    page_cte = page.cte("page")
    stmt = (select(Study, *_summary_columns()).join(page_cte, page_cte.c.id == Study.id)
            .outerjoin(Case, Case.study_id == Study.id).group_by(Study.id)
            .order_by(Study.created_at.desc(), Study.id.desc()))
    out = []
    for row in session.execute(stmt):
        study = row[0]
        c = {state: int(row._mapping[state]) for state in CASE_STATES}
        out.append((study, _summary(study, c, float(row._mapping["running_progress"]))))
    return out


@functools.cache
def _study_summary_statement():
    """One study's aggregates, the study id a bound parameter: the statement and its cache key are made once, not
    at every status request and event poll."""
    return select(*_summary_columns()).where(Case.study_id == bindparam("study_id"))


def study_summary(session: Session, study: Study) -> dict[str, Any]:
    rows = session.execute(_study_summary_statement(), {"study_id": study.id}).one()
    c = {state: int(rows._mapping[state]) for state in CASE_STATES}
    return _summary(study, c, float(rows._mapping["running_progress"]))


def visible_study(session: Session, study_id: str, owner: str | None) -> Study | None:
    """The study if the caller may see it (`owner` None: the caller sees every study)."""
    study = session.get(Study, study_id)
    if study is None or (owner is not None and study.owner != owner):
        return None
    return study


def visible_case(session: Session, case_id: str, owner: str | None) -> Case | None:
    found = session.get(Case, case_id)
    if found is None or visible_study(session, found.study_id, owner) is None:
        return None
    return found


def study_page(session: Session, owner: str | None, states: list[str] | None, name: str | None,
               after: tuple[datetime, str] | None, limit: int) -> tuple[list[dict], tuple[datetime, str] | None]:
    """One page of study summaries, newest first; the keyset of the next page or None."""
    where = []
    if owner is not None:
        where.append(Study.owner == owner)
    if states:
        where.append(Study.state.in_(states))
    if name:
        where.append(Study.name.contains(name, autoescape=True))  # % and _ match themselves
    if after is not None:
        created, sid = after
        where.append((Study.created_at < created) | ((Study.created_at == created) & (Study.id < sid)))
    rows = study_summaries(session, where, limit + 1)
    items = [summary for _, summary in rows[:limit]]
    last = rows[limit - 1][0] if len(rows) > limit else None
    return items, ((last.created_at, last.id) if last is not None else None)


def case_row(c: Case) -> dict[str, Any]:
    return {"id": c.id, "study_id": c.study_id, "position": c.position, "params": c.params, "speed": c.speed,
            "defect": c.defect, "state": c.state, "is_baseline": c.is_baseline, "baseline_case_id": c.baseline_case_id,
            "result_case_id": c.result_case_id,
            "deliveries": c.deliveries, "progress": c.progress, "started_at": c.started_at,
            "finished_at": c.finished_at, "wall_time": c.wall_time, "error": c.error,
            "warnings": warnings_of(c.meta)}


def warnings_of(meta: dict | None, metric: str | None = None) -> list[dict]:
    """The result's warnings (e.g. a time step coarser than recommended); with `metric`, only those that concern it
    (a warning's `metrics` are name patterns such as rail_acceleration_*)."""
    found = list((meta or {}).get("warnings") or [])
    if metric is not None:
        found = [w for w in found if any(fnmatch.fnmatchcase(metric, p) for p in w.get("metrics", ["*"]))]
    return found


def case_page(session: Session, study_id: str, filters: list, after_position: int, limit: int
              ) -> tuple[list[dict], int | None]:
    rows = session.execute(  # without the resolved models: a page does not show them, and they are most of a row
        select(Case).options(defer(Case.model)).where(Case.study_id == study_id, Case.position >= after_position,
                                                      *filters)
        .order_by(Case.position).limit(limit + 1)).scalars().all()
    return [case_row(c) for c in rows[:limit]], (rows[limit].position if len(rows) > limit else None)


def results_page(session: Session, filters: list, owner: str | None, metrics: list[str] | None,
                 study_id: str | None, after: tuple[str, str] | None, limit: int
                 ) -> tuple[list[dict], tuple[str, str] | None]:
    """Peaks across the caller's studies, ordered by case id and metric (keyset pagination)."""
    stmt = (select(Case.id, Case.study_id, Case.speed, Case.defect, Case.params, Peak.metric, Peak.value)
            .join(Peak, Peak.case_id == Case.result_case_id).where(*filters).order_by(Case.id, Peak.metric))
    if owner is not None:
        stmt = stmt.join(Study, Study.id == Case.study_id).where(Study.owner == owner)
    if metrics:
        stmt = stmt.where(Peak.metric.in_(metrics))
    if study_id:
        stmt = stmt.where(Case.study_id == study_id)
    if after is not None:
        after_case, after_metric = after
        stmt = stmt.where((Case.id > after_case) | ((Case.id == after_case) & (Peak.metric > after_metric)))
    rows = session.execute(stmt.limit(limit + 1)).all()
    items = [{"case_id": r[0], "study_id": r[1], "speed": r[2], "defect": r[3], "params": r[4], "metric": r[5],
              "value": r[6]} for r in rows[:limit]]
    return items, ((rows[limit - 1][0], rows[limit - 1][5]) if len(rows) > limit else None)


def study_models(session: Session, study_id: str) -> list[dict]:
    """The resolved models of a study's cases (to know which metric names it yields)."""
    return [m for m in session.scalars(select(Case.model).where(Case.study_id == study_id)).all() if m]


def study_trains(session: Session, study_id: str):
    """Each case's train and unsupported sleepers, in case order, read in batches as the caller iterates (the
    result, a server-side cursor on PostgreSQL, is closed when the caller stops early)."""
    rows = session.execute(select(Case.model["train"], Case.model["unsupported_sleepers"])
                           .where(Case.study_id == study_id).order_by(Case.position)
                           .execution_options(yield_per=500))
    try:
        for train, voids in rows:
            yield {"train": train, "unsupported_sleepers": voids}
    finally:
        rows.close()


def database_reachable(session: Session) -> None:
    session.execute(text("SELECT 1"))


def case_filters(params: dict[str, str] | None = None, state: str | None = None, speed_min: float | None = None,
                 speed_max: float | None = None, defects: list[str] | None = None,
                 ranges: dict[str, tuple[float | None, float | None]] | None = None) -> list:
    """WHERE clauses for case queries: state, speed range, defect IN list, other axes by label (IN list) or by
    numeric range of their values."""
    clauses = []
    if state:
        clauses.append(Case.state.in_(state.split(",")))
    if speed_min is not None:
        clauses.append(Case.speed >= speed_min)
    if speed_max is not None:
        clauses.append(Case.speed <= speed_max)
    if defects:
        clauses.append(Case.defect.in_(defects))
    for path, labels in (params or {}).items():
        clauses.append(Case.params[path].as_string().in_(labels.split(",")))
    for path, (low, high) in (ranges or {}).items():
        value = cast(Case.params[path].as_string(), Float)
        if low is not None:
            clauses.append(value >= low)
        if high is not None:
            clauses.append(value <= high)
    return clauses


# Warnings of an amplification factor (docs/study.md, 'Reading the answer'): the one rule, used by the CLI, the
# API, the CSV files and the dashboard.
SMALL_BASELINE_FRACTION = 0.1  # an intact peak below this fraction of the study's largest intact peak of the metric
WHEEL_UNLOADING_LIMIT = 0.9  # ΔP/P0 at or above it: a wheel (nearly) off the rail over a 2 m window
UNLOADING_METRIC = "wheel_unloading_ratio"


def _display(metric: str, si_value: float) -> str:
    from solver.registry import metric_label

    _, unit, factor = metric_label(metric)
    return f"{si_value * factor:.3g}" + ("" if unit == "-" else f" {unit}")


def amplification_warnings(metric: str, baseline_peak: float, largest_intact: float | None,
                           cases: list[tuple[str, float | None, dict | None]]) -> list[dict]:
    """Why a factor may mislead: its intact peak is small against the study's largest intact peak of the metric, or
    a wheel of the defect case or of its baseline (`cases`: (which, ΔP/P0 peak, meta)) left the rail."""
    found = []
    if largest_intact and baseline_peak < SMALL_BASELINE_FRACTION * largest_intact:
        found.append({
            "code": "small_baseline", "field": "baseline_peak", "value": baseline_peak,
            "recommended": SMALL_BASELINE_FRACTION * largest_intact, "metrics": [metric],
            "message": f"{metric}: the intact peak is below {SMALL_BASELINE_FRACTION * 100:g} % of the study's largest "
                       f"intact peak of this metric ({_display(metric, largest_intact)}), so the factor divides by a "
                       "small number; judge by the peak itself (column peak) and by the larger factors of other "
                       "speeds, points and spans"})
    for which, unloading, meta in cases:
        lift_offs = int((meta or {}).get("lift_off_events") or 0)
        unloaded = unloading is not None and unloading >= WHEEL_UNLOADING_LIMIT
        if not (unloaded or lift_offs):
            continue
        seen = " and ".join(part for part, on in ((f"ΔP/P0 ≥ {WHEEL_UNLOADING_LIMIT:g}", unloaded),
                                                  ("wheel lift-offs in the section of interest", lift_offs)) if on)
        found.append({
            "code": "wheel_off_rail", "field": UNLOADING_METRIC if unloaded else "meta.lift_off_events",
            "value": unloading if unloaded else lift_offs, "recommended": WHEEL_UNLOADING_LIMIT if unloaded else 0,
            "metrics": ["*"],
            "message": f"{seen} in the {which}: a wheel left the rail, so its peaks include the wheel landing again "
                       f"(outside the rolling contact the comparison assumes); look at {UNLOADING_METRIC} and "
                       "meta.lift_off_events of that case (ttbi results, GET /cases/{id}) and at its "
                       "wheel_rail_force series"})
    return found


# The aliases of the pairing joins, made once: making an aliased entity and adapting its columns anew cost more than
# the query it joins (most of an amplification request). One statement never uses one of them in two roles.
_COMPARED, _INTACT, _BASELINE = aliased(Case), aliased(Case), aliased(Case)
_DEFECT_PEAK, _BASE_PEAK, _DEFECT_UNLOADING, _BASE_UNLOADING = (aliased(Peak) for _ in range(4))


def _largest_intact(study_id: str, metric: str | None):
    """metric -> the largest peak of it over the study's baselines (the cases defect cases are compared with), over
    the whole study whatever the filters of the rows."""
    compared, intact = _COMPARED, _INTACT  # own names: never correlated with the enclosing query's cases
    baselines = select(compared.baseline_case_id).where(compared.study_id == study_id,
                                                        compared.baseline_case_id.is_not(None))
    stmt = (select(Peak.metric.label("metric"), func.max(Peak.value).label("largest"))
            .join(intact, intact.result_case_id == Peak.case_id).where(intact.id.in_(baselines)))
    if metric is not None:
        stmt = stmt.where(Peak.metric == metric)
    return stmt.group_by(Peak.metric).subquery("largest_intact")


def _pairs(study_id: str, filters: list, metric: str | None = None, details: bool = True, largest_intact: bool = True):
    """Every (defect case, baseline, metric) with both peaks and the study's largest intact peak of the metric, as
    one SQL join; one metric's only if `metric` is given; with `details`, also what the warnings need (both cases'
    meta and ΔP/P0 peaks); without `largest_intact`, NULL for the largest intact peak (what only the warnings
    need, an aggregate over every baseline)."""
    baseline, defect_peak, base_peak = _BASELINE, _DEFECT_PEAK, _BASE_PEAK
    largest = _largest_intact(study_id, metric) if largest_intact else None
    columns = [Case.id.label("case_id"), Case.position, baseline.id.label("baseline_case_id"), defect_peak.metric,
               defect_peak.value.label("peak"), base_peak.value.label("baseline_peak"),
               largest.c.largest if largest is not None else null().label("largest")]
    stmt = (select(*columns)
            .join(baseline, baseline.id == Case.baseline_case_id)
            .join(defect_peak, defect_peak.case_id == Case.result_case_id)
            .join(base_peak, and_(base_peak.case_id == baseline.result_case_id,
                                  base_peak.metric == defect_peak.metric)))
    if largest is not None:
        stmt = stmt.outerjoin(largest, largest.c.metric == defect_peak.metric)
    stmt = stmt.where(Case.study_id == study_id, *filters,
                      *([defect_peak.metric == metric] if metric is not None else []))
    if details:
        defect_unloading, base_unloading = _DEFECT_UNLOADING, _BASE_UNLOADING
        stmt = (stmt.add_columns(Case.params, Case.speed, Case.defect, Case.meta.label("meta"),
                                 baseline.meta.label("baseline_meta"), defect_unloading.value.label("unloading"),
                                 base_unloading.value.label("baseline_unloading"))
                .outerjoin(defect_unloading, and_(defect_unloading.case_id == Case.result_case_id,
                                                  defect_unloading.metric == UNLOADING_METRIC))
                .outerjoin(base_unloading, and_(base_unloading.case_id == baseline.result_case_id,
                                                base_unloading.metric == UNLOADING_METRIC)))
    return stmt, defect_peak, base_peak


def _amplification_row(case_id: str, base_id: str, params: dict, speed: float, defect: str, metric: str,
                       value: float, base_value: float, meta: dict | None, base_meta: dict | None,
                       largest: float | None = None, unloading: float | None = None,
                       base_unloading: float | None = None) -> dict:
    cases = [("defect case", unloading, meta), ("intact baseline", base_unloading, base_meta)]
    # A warning of either case that concerns this metric (the same one twice only once), then the factor's own.
    warnings = {w.get("message", ""): w for w in warnings_of(meta, metric) + warnings_of(base_meta, metric)
                + amplification_warnings(metric, base_value, largest, cases)}
    return {"case_id": case_id, "baseline_case_id": base_id, "params": params, "speed": speed, "defect": defect,
            "metric": metric, "peak": value, "baseline_peak": base_value,
            "amplification": value / base_value if base_value else None, "warnings": list(warnings.values())}


def _pair_row(r) -> dict:
    return _amplification_row(r.case_id, r.baseline_case_id, r.params, r.speed, r.defect, r.metric, r.peak,
                              r.baseline_peak, r.meta, r.baseline_meta, r.largest, r.unloading, r.baseline_unloading)


def amplification(session: Session, study_id: str, metric: str, filters: list | None = None) -> list[dict]:
    """Peak of every defect case over the peak of its baseline, by one SQL join, with the warnings of each factor;
    a void metric over its baseline's peak at the same rail seat (seat_amplification)."""
    if is_void_metric(metric):
        return seat_amplification(session, study_id, metric, filters)
    stmt, _, _ = _pairs(study_id, filters or [], metric)
    stmt = stmt.order_by(Case.position)
    return [_pair_row(r) for r in session.execute(stmt)]


def sampled_values(session: Session, study_id: str, metric: str, of: str, labels: list[str],
                   filters: list | None = None) -> list[tuple[str, tuple[str | None, ...], str | None, float | None]]:
    """(case id, the case's labels of `labels` (None where it has none), its `sample` label, value) of a study's
    cases for one metric: the rows the statistics of a sampled study group by grid point
    (service/study_statistics.py). The labels come out of the JSON in SQL, so no row's params are parsed here.
    `of` 'peak': every case with its peak (None without one yet); 'amplification': every defect case whose baseline
    has the metric, with its factor, paired as `amplification` pairs them (one SQL join; by rail seat for a void
    metric), None for an intact peak of 0."""
    from ..sampling import SAMPLE_LABEL

    columns = [Case.params[path].as_string() for path in [*labels, SAMPLE_LABEL]]
    if of == "peak":
        stmt = (select(Case.id, Peak.value, *columns)
                .outerjoin(Peak, and_(Peak.case_id == Case.result_case_id, Peak.metric == metric))
                .where(Case.study_id == study_id, *(filters or [])).order_by(Case.position))
        return [(r[0], tuple(r[2:-1]), r[-1], r[1]) for r in session.execute(stmt)]
    if is_void_metric(metric):
        return [(r["case_id"], tuple(r["params"].get(path) for path in labels), r["params"].get(SAMPLE_LABEL),
                 r["amplification"]) for r in seat_amplification(session, study_id, metric, filters)]
    stmt, _, _ = _pairs(study_id, filters or [], metric, details=False, largest_intact=False)
    stmt = stmt.add_columns(*columns).order_by(Case.position)
    return [(r[0], tuple(r[7:-1]), r[-1], r.peak / r.baseline_peak if r.baseline_peak else None)
            for r in session.execute(stmt)]


def case_speeds(session: Session, case_ids: list[str]) -> dict[str, float]:
    """case id -> its train speed (m/s), for a few cases (one per grid point, say)."""
    found: dict[str, float] = {}
    for chunk in range(0, len(case_ids), 500):
        found.update(session.execute(select(Case.id, Case.speed)
                                     .where(Case.id.in_(case_ids[chunk : chunk + 500]))).all())
    return found


def models_of(session: Session, case_ids: list[str]) -> dict[str, dict]:
    """case id -> its resolved model, for a few cases (one per grid point, say)."""
    found: dict[str, dict] = {}
    for chunk in range(0, len(case_ids), 500):
        found.update(session.execute(select(Case.id, Case.model)
                                     .where(Case.id.in_(case_ids[chunk : chunk + 500]))).all())
    return found


def amplification_summary(session: Session, study_id: str) -> dict[str, Any]:
    """The answer of a study in one place, for `ttbi run`, GET /studies/{id}/amplification-summary, the dashboard and
    the standard figures: per quantity (a metric family: rail vertical acceleration, wheel–rail vertical force, ...)
    the worst amplification over every span, point, side and void, and the governing one of them.

    Rules: a factor whose intact peak is small (SMALL_BASELINE_FRACTION) speaks for a quantity only when the
    quantity has no other, and governs only when no quantity has another; dimensionless metrics (φ'_dyn,
    utilisation, ΔP/P0, Q/P: already ratios) are left out; the governing quantity is the one with the largest worst
    factor. `metric` is the study's default metric (dashboard, plots): the governing one, or without any factor the
    first rail (else bridge) vertical acceleration the study stores.
    """
    from solver.registry import UnknownMetricError, metric_family

    stmt, _, base_peak = _pairs(study_id, [], details=False)
    pairs = stmt.where(base_peak.value > 0).subquery("pairs")
    significant = (pairs.c.largest.is_(None) | (pairs.c.baseline_peak >= SMALL_BASELINE_FRACTION * pairs.c.largest))
    ratio = pairs.c.peak / pairs.c.baseline_peak
    rank = func.row_number().over(partition_by=(pairs.c.metric, significant),
                                  order_by=(ratio.desc(), pairs.c.position)).label("rank")
    ranked = select(pairs.c.metric, pairs.c.case_id, significant.label("significant"), ratio.label("ratio"),
                    rank).subquery("ranked")
    best = session.execute(select(ranked.c.metric, ranked.c.case_id, ranked.c.significant, ranked.c.ratio)
                           .where(ranked.c.rank == 1)).all()
    stored = _study_metrics(session, study_id)
    # Void metrics pair by rail seat, not by name (seat_amplification): their candidates are rows already.
    candidates: list[tuple[bool, float, str, str, dict | None]] = [
        (bool(is_significant), float(ratio_value), metric, case_id, None)
        for metric, case_id, is_significant, ratio_value in best if not is_void_metric(metric)]
    for metric in (m for m in stored if is_void_metric(m)):
        for row in seat_amplification(session, study_id, metric):
            if row["amplification"] is not None:
                small = any(w["code"] == "small_baseline" for w in row["warnings"])
                candidates.append((not small, row["amplification"], metric, row["case_id"], row))
    # Per family: the worst significant factor; the worst of any kind only when it has no significant one.
    chosen: dict[str, tuple[bool, float, str, str, dict | None]] = {}
    for candidate in candidates:
        try:
            family = metric_family(candidate[2])
        except UnknownMetricError:
            continue
        if family.unit == "-":
            continue
        current = chosen.get(family.key)
        if current is None or _worse(candidate[:4], current[:4]):
            chosen[family.key] = candidate
    rows: list[dict] = []
    if chosen:
        detail, detail_peak, _ = _pairs(study_id, [])
        wanted = {(metric, case_id) for _, _, metric, case_id, row in chosen.values() if row is None}
        found = {(r.metric, r.case_id): r for r in session.execute(
            detail.where(detail_peak.metric.in_({m for m, _ in wanted}), Case.id.in_({c for _, c in wanted})))
            } if wanted else {}
        for key, (is_significant, _, metric, case_id, row) in chosen.items():
            family = metric_family(metric)
            row = row or _pair_row(found[(metric, case_id)])
            rows.append({**row, "quantity_key": key, "quantity": family.quantity, "location": family.location,
                         "small_baseline": not is_significant})
    # Factors over a small intact peak last: they govern only when no quantity has another.
    rows.sort(key=lambda r: (r["small_baseline"], -(r["amplification"] or 0.0), r["quantity_key"]))
    with_factor = {r["quantity_key"] for r in rows}
    without: dict[str, str] = {}
    for metric in stored:
        try:
            family = metric_family(metric)
        except UnknownMetricError:
            continue
        if family.unit != "-" and family.key not in with_factor:
            without.setdefault(family.key, family.quantity)
    governing = rows[0] if rows else None
    return {"study_id": study_id, "small_baseline_fraction": SMALL_BASELINE_FRACTION,
            "wheel_unloading_limit": WHEEL_UNLOADING_LIMIT,
            "metric": governing["metric"] if governing else _fallback_metric(stored),
            "governing": governing, "quantities": rows, "without_factor": sorted(without.values())}


SAME_FACTOR = 1e-9  # relative: factors this close are equal (both rails of a symmetric case differ by round-off)


def _worse(candidate: tuple[bool, float, str, str], current: tuple[bool, float, str, str]) -> bool:
    """Whether (significant, factor, metric, case) is the worse factor of its quantity: a significant one first,
    then the larger factor; equal factors go to the first name (left before right, A before B)."""
    if candidate[0] != current[0]:
        return candidate[0]
    if abs(candidate[1] - current[1]) > SAME_FACTOR * max(abs(candidate[1]), abs(current[1])):
        return candidate[1] > current[1]
    return candidate[2] < current[2]


def _study_metrics(session: Session, study_id: str) -> list[str]:
    """The names of the peaks stored for a study's cases, sorted."""
    return sorted(session.execute(select(Peak.metric).join(Case, Case.result_case_id == Peak.case_id)
                                  .where(Case.study_id == study_id).distinct()).scalars())


def _fallback_metric(stored: list[str]) -> str | None:
    for prefix in ("rail_acceleration_vertical_", "bridge_acceleration_vertical_span"):
        for metric in stored:
            if metric.startswith(prefix):
                return metric
    return stored[0] if stored else None
def seat_amplification(session: Session, study_id: str, metric: str, filters: list | None = None) -> list[dict]:
    """A void metric (`..._void{n}[_prev|_next]`) of every defect case over its baseline's value at the same rail
    seat: void{n} numbers each case's own sleepers, and the baseline records the seats of all its defect cases
    (output.sleepers, service/study.py), so the pair is found by sleeper and side in the two models."""
    from solver import Model
    from solver.registry import same_seat_metric

    baseline, defect_peak = _BASELINE, _DEFECT_PEAK
    found = session.execute(
        select(Case.id, Case.params, Case.speed, Case.defect, baseline.id, baseline.result_case_id, defect_peak.value,
               Case.model, baseline.model, Case.meta, baseline.meta)
        .join(baseline, baseline.id == Case.baseline_case_id)
        .join(defect_peak, and_(defect_peak.case_id == Case.result_case_id, defect_peak.metric == metric))
        .where(Case.study_id == study_id, baseline.result_case_id.is_not(None), *(filters or []))
        .order_by(Case.position)).all()
    models: dict[str, Model] = {}

    def model_of(data: dict) -> Model:
        key = json.dumps(data, sort_keys=True)
        if key not in models:
            models[key] = Model.model_validate(data)
        return models[key]

    wanted = [same_seat_metric(metric, model_of(row[7]), model_of(row[8])) for row in found]
    results = sorted({row[5] for row, name in zip(found, wanted, strict=True) if name is not None})
    names = sorted({name for name in wanted if name is not None})
    values: dict[tuple[str, str], float] = {}
    for chunk in range(0, len(results), 500):
        for case_id, name, value in session.execute(
                select(Peak.case_id, Peak.metric, Peak.value)
                .where(Peak.case_id.in_(results[chunk : chunk + 500]), Peak.metric.in_(names))):
            values[(case_id, name)] = value
    # What the factor warnings need: both cases' ΔP/P0 peaks, and the largest intact peak of the seat's metric.
    unloading: dict[str, float] = {}
    cases = sorted({row[0] for row in found} | {row[4] for row in found})
    for chunk in range(0, len(cases), 500):
        unloading.update(session.execute(
            select(Case.id, Peak.value).join(Peak, Peak.case_id == Case.result_case_id)
            .where(Case.id.in_(cases[chunk : chunk + 500]), Peak.metric == UNLOADING_METRIC)).all())
    paired = [(row, values.get((row[5], name)) if name is not None else None)
              for row, name in zip(found, wanted, strict=True)]
    largest = max((base for _, base in paired if base is not None), default=None)
    rows = []
    for (case_id, params, speed, defect, base_id, _, value, _, _, meta, base_meta), base_value in paired:
        if base_value is not None:
            rows.append(_amplification_row(case_id, base_id, params, speed, defect, metric, value, base_value, meta,
                                           base_meta, largest, unloading.get(case_id), unloading.get(base_id)))
    return rows


def _state_counts(states: list[str]) -> str:
    counted: dict[str, int] = {}
    for state in states:
        counted[state] = counted.get(state, 0) + 1
    return ", ".join(f"{n} {state}" for state, n in sorted(counted.items()))


def amplification_unavailable(session: Session, study_id: str, metric: str) -> str:
    """Why a study has no amplification of `metric` (for an empty amplification table), in one sentence."""
    baseline = aliased(Case)
    defects = session.execute(
        select(Case.state, Case.result_case_id, Case.baseline_case_id, baseline.state, baseline.result_case_id)
        .outerjoin(baseline, baseline.id == Case.baseline_case_id)
        .where(Case.study_id == study_id, Case.is_baseline.is_(False))).all()
    if not defects:
        return f"the study has no defect cases ({DEFECT_AXIS}): there is nothing to compare with an intact baseline"
    paired = [d for d in defects if d[2] is not None]
    if not paired:
        return (f"none of the {len(defects)} defect cases has an intact baseline (the study's baseline is 'none', "
                "or no case without unsupported sleepers matches them)")
    computed = [d for d in paired if d[1] is not None]
    if not computed:
        states = [d[0] for d in paired]
        if any(state in UNFINISHED for state in states):
            return (f"none of the {len(paired)} defect cases has a result yet ({_state_counts(states)}); a factor "
                    "appears when a defect case and its intact baseline have both finished")
        return f"none of the {len(paired)} defect cases has a result ({_state_counts(states)})"
    both = [d for d in computed if d[4] is not None]
    if not both:
        states = list({d[2]: d[3] for d in computed}.values())
        pending = any(state in UNFINISHED for state in states)
        return (f"{len(computed)} defect cases have a result, but none of their intact baselines does"
                + (" yet" if pending else "") + f" (baselines: {_state_counts(states)})")
    results = sorted({d[1] for d in both})
    bases = sorted({d[4] for d in both})
    if not _has_peak(session, results, metric):
        return f"the finished defect cases do not compute {metric} (list a case's metrics with 'ttbi results')"
    if is_void_metric(metric):
        return (f"the intact baselines do not record the rail seat of {metric}: their output.sleepers lack that "
                "sleeper (a study stored before intact baselines recorded their defect cases' seats; "
                "'ttbi run FILE --new' records them)")
    if not _has_peak(session, bases, metric):
        return f"the intact baselines do not compute {metric}"
    return f"no defect case with a result has a baseline with a result for {metric}"


def _has_peak(session: Session, case_ids: list[str], metric: str) -> bool:
    for chunk in range(0, len(case_ids), 500):
        if session.execute(select(Peak.case_id).where(Peak.case_id.in_(case_ids[chunk : chunk + 500]),
                                                      Peak.metric == metric).limit(1)).first():
            return True
    return False


def peaks_of(session: Session, case: Case) -> dict[str, float]:
    if case.result_case_id is None:
        return {}
    return dict(session.execute(select(Peak.metric, Peak.value).where(Peak.case_id == case.result_case_id)).all())


def encode_series(values: np.ndarray) -> bytes:
    return zlib.compress(np.asarray(values, "<f4").tobytes(), 6)


def decode_series(data: bytes) -> np.ndarray:
    return np.frombuffer(zlib.decompress(data), "<f4")


def series_of(session: Session, case: Case, channels: list[str] | None) -> dict[str, np.ndarray]:
    if case.result_case_id is None:
        return {}
    stmt = select(Series.channel, Series.data).where(Series.case_id == case.result_case_id)
    if channels:
        stmt = stmt.where(Series.channel.in_(channels))
    return {channel: decode_series(data) for channel, data in session.execute(stmt)}


def server_cases():
    """Cases of the studies the server runs (not those of a local `ttbi run`): the only ones its reaper touches."""
    return Case.study_id.in_(select(Study.id).where(Study.local_run.is_(None)))


def stale_running(session: Session, older_than: float, *where, study_id: str | None = None) -> list[str]:
    """Running cases whose heartbeat is older than `older_than` s (only the study's, with `study_id`)."""
    cutoff = utcnow() - timedelta(seconds=older_than)
    if study_id is not None:
        where = (*where, Case.study_id == study_id)
    return list(session.execute(
        select(Case.id).where(Case.state == "running", Case.heartbeat_at < cutoff, *where)
    ).scalars())


def requeue(session: Session, case_ids: list[str], keep_claim: bool = False) -> None:
    """Running cases back to queued. `keep_claim`: their owner re-queues them for a late heartbeat, and a process
    of its that still runs one may take it back (service.runner); otherwise (the study changed hands, its run
    stopped) the claim is cleared, so that no earlier process writes into the case."""
    if case_ids:
        cleared = {} if keep_claim else {"claimed_by": None, "worker": None}
        session.execute(update(Case).where(Case.id.in_(case_ids), Case.state == "running")
                        .values(state="queued", progress=0.0, queued_at=utcnow(), **cleared))


def unsent_queued(session: Session, *where, limit: int = 10000) -> list[str]:
    """Queued cases that were never handed to the executor (marked by a NULL queued_at); stamped as sent now."""
    ids = list(session.execute(
        select(Case.id).where(Case.state == "queued", Case.queued_at.is_(None), *where).order_by(Case.position)
        .limit(limit)
    ).scalars())
    for chunk in range(0, len(ids), 500):
        session.execute(update(Case).where(Case.id.in_(ids[chunk : chunk + 500])).values(queued_at=utcnow()))
    return ids


def lost_queued(session: Session, older_than: float, *where, exclude: set[str] = frozenset(),
                limit: int = 10000) -> list[str]:
    """Queued cases handed to the executor more than `older_than` seconds ago (their message may be lost), except
    those in `exclude` (messages known to exist), in their order: oldest study first, then by position. Stamped as
    sent now."""
    cutoff = utcnow() - timedelta(seconds=older_than)
    rows = session.execute(
        select(Case.id).join(Study, Study.id == Case.study_id)
        .where(Case.state == "queued", Case.queued_at < cutoff, *where)
        .order_by(Study.created_at, Study.id, Case.position).limit(limit + len(exclude))
    ).scalars()
    ids = [case_id for case_id in rows if case_id not in exclude][:limit]
    for chunk in range(0, len(ids), 500):
        session.execute(update(Case).where(Case.id.in_(ids[chunk : chunk + 500])).values(queued_at=utcnow()))
    return ids


def mark_unsent(session: Session, case_ids: list[str]) -> None:
    """Queued cases the executor did not take (the broker is down): the reaper sends them once it answers."""
    for chunk in range(0, len(case_ids), 500):
        session.execute(update(Case).where(Case.id.in_(case_ids[chunk : chunk + 500]), Case.state == "queued")
                        .values(queued_at=None))


def mark_sent(session: Session, case_ids: list[str]) -> None:
    for chunk in range(0, len(case_ids), 500):
        session.execute(update(Case).where(Case.id.in_(case_ids[chunk : chunk + 500])).values(queued_at=utcnow()))


def request_ids(session: Session, case_ids: list[str]) -> dict[str, str | None]:
    """case id -> the id of the request that submitted (or last retried) it."""
    found: dict[str, str | None] = {}
    for chunk in range(0, len(case_ids), 500):
        found.update(session.execute(select(Case.id, Case.request_id)
                                     .where(Case.id.in_(case_ids[chunk : chunk + 500]))).all())
    return found


def queued_cases(session: Session, study_id: str) -> list[str]:
    """The queued cases of a study, in their order."""
    return list(session.execute(
        select(Case.id).where(Case.study_id == study_id, Case.state == "queued").order_by(Case.position)
    ).scalars())


def locked_study(session: Session, study_id: str, owner: str | None = None) -> Study | None:
    """The study, locked until the end of the transaction and read afresh, if it exists and the caller may change it
    (`owner` None: any study); None otherwise, nothing locked. A change made after it in the same transaction cannot
    be overtaken by a concurrent delete or change of hands.

    The lock is a write that changes nothing: on PostgreSQL the row's lock (as SELECT ... FOR UPDATE takes), on
    SQLite the database's write lock, which its driver takes only at a transaction's first write (a SELECT there
    runs outside the transaction and locks nothing)."""
    mine = [Study.owner == owner] if owner is not None else []
    locked = session.execute(update(Study).where(Study.id == study_id, *mine).values(event_seq=Study.event_seq)
                             .execution_options(synchronize_session=False)).rowcount
    if not locked:
        return None
    return session.execute(select(Study).where(Study.id == study_id)
                           .execution_options(populate_existing=True)).scalar_one()


def running_claims(session: Session, study_id: str) -> list[tuple[str, str | None]]:
    """(case id, claimed_by) of the study's running cases."""
    return [tuple(row) for row in session.execute(
        select(Case.id, Case.claimed_by).where(Case.study_id == study_id, Case.state == "running")).all()]


def active_count(session: Session, study_id: str) -> int:
    """How many of the study's cases are queued or running."""
    return session.execute(select(func.count()).where(Case.study_id == study_id,
                                                      Case.state.in_(UNFINISHED))).scalar_one()


def request_cancel(session: Session, study_id: str) -> None:
    """Mark the study cancelled (its running cases stop at their next progress check) and cancel its queued cases."""
    session.execute(update(Study).where(Study.id == study_id).values(cancel_requested=True))
    session.execute(update(Case).where(Case.study_id == study_id, Case.state == "queued").values(state="cancelled"))


def cancel_running(session: Session, case_ids: list[str]) -> None:
    if case_ids:
        session.execute(update(Case).where(Case.id.in_(case_ids), Case.state == "running")
                        .values(state="cancelled", finished_at=utcnow()))


def case_states(session: Session, study_id: str) -> list[tuple[str, str]]:
    """(case id, state) of the study's cases, in their order."""
    return [tuple(row) for row in session.execute(select(Case.id, Case.state).where(Case.study_id == study_id)
                                                  .order_by(Case.position)).all()]


def restart_cases(session: Session, study_id: str, case_ids: list[str], request_id: str | None) -> None:
    """Queue the cases again from scratch (with the id of the request that does it, if any) and reopen the study."""
    retried = {"request_id": request_id} if request_id else {}
    session.execute(update(Case).where(Case.id.in_(case_ids))
                    .values(state="queued", deliveries=0, error=None, progress=0.0, finished_at=None,
                            heartbeat_at=None, **retried))
    session.execute(update(Study).where(Study.id == study_id).values(cancel_requested=False, finished_at=None))


def renew_local_run(session: Session, study_id: str, local_run: str, release: bool = False) -> bool:
    """Renew (or, with `release`, release) a local run's lease on its study; False if the run no longer holds it."""
    return bool(session.execute(update(Study).where(Study.id == study_id, Study.local_run == local_run)
                                .values(local_run_heartbeat_at=None if release else utcnow())).rowcount)


def sent_counts(session: Session, *where) -> dict[str, int]:
    """Queued and running cases handed to the executor, by state."""
    return dict(session.execute(
        select(Case.state, func.count()).where(Case.state.in_(UNFINISHED), Case.queued_at.is_not(None),
                                               *where).group_by(Case.state)).all())


def running_rows(session: Session, *where) -> list:
    """Running cases with what judges whether their process is gone: (id, study_id, claimed_by, heartbeat_at,
    worker, request_id, deliveries)."""
    return session.execute(select(Case.id, Case.study_id, Case.claimed_by, Case.heartbeat_at, Case.worker,
                                  Case.request_id, Case.deliveries).where(Case.state == "running", *where)).all()


def requeue_unchanged(session: Session, case_id: str, claimed_by: str | None, heartbeat_at: datetime | None) -> bool:
    """Re-queue a running case only under the claim and heartbeat judged (a case claimed again meanwhile, or that
    just beat, stays running); returns whether it was re-queued."""
    same_claim = Case.claimed_by.is_(None) if claimed_by is None else Case.claimed_by == claimed_by
    same_beat = Case.heartbeat_at.is_(None) if heartbeat_at is None else Case.heartbeat_at == heartbeat_at
    return bool(session.execute(update(Case).where(Case.id == case_id, Case.state == "running", same_claim, same_beat)
                                .values(state="queued", progress=0.0, queued_at=utcnow())).rowcount)


def delete_study_rows(session: Session, study_id: str) -> dict[str, int]:
    """Delete a study, its cases, peaks and time histories, in the caller's transaction.

    Results that other studies reuse are kept: they move to one of the reusing cases, which then owns them.
    """
    own = select(Case.id).where(Case.study_id == study_id)
    heirs = session.execute(
        select(Case.result_case_id, func.min(Case.id))
        .where(Case.result_case_id.in_(own), Case.study_id != study_id)
        .group_by(Case.result_case_id)
    ).all()
    for source, heir in heirs:
        source_case = session.get(Case, source)
        session.execute(update(Peak).where(Peak.case_id == source).values(case_id=heir))
        session.execute(update(Series).where(Series.case_id == source).values(case_id=heir))
        session.execute(update(Case).where(Case.result_case_id == source, Case.study_id != study_id)
                        .values(result_case_id=heir))
        session.execute(update(Case).where(Case.id == heir)
                        .values(meta=source_case.meta, wall_time=source_case.wall_time))
    own_ids = list(session.execute(own).scalars())
    counted = {"cases": len(own_ids), "results_kept_for_other_studies": len(heirs)}
    for chunk in range(0, len(own_ids), 500):
        ids = own_ids[chunk : chunk + 500]
        session.execute(delete(Series).where(Series.case_id.in_(ids)))
        session.execute(delete(Peak).where(Peak.case_id.in_(ids)))
        session.execute(delete(Case).where(Case.id.in_(ids)))
    session.execute(delete(Study).where(Study.id == study_id))
    return counted


# Read helpers of the CLI's local store (service/backends.py); the API answers the same questions over HTTP.


def list_studies(session: Session, name: str | None = None, limit: int = 50) -> list[Study]:
    """Studies newest first, optionally only those whose name contains `name`."""
    stmt = select(Study).order_by(Study.created_at.desc(), Study.id.desc()).limit(limit)
    if name:
        stmt = stmt.where(Study.name.contains(name, autoescape=True))  # % and _ match themselves
    return list(session.execute(stmt).scalars())


def study_cases(session: Session, study_id: str, state: str | None = None) -> list[Case]:
    """The cases of a study in their order, optionally only those in the states of `state` (comma-separated)."""
    return list(session.execute(select(Case).where(Case.study_id == study_id, *case_filters(state=state))
                                .order_by(Case.position)).scalars())


def study_peaks(session: Session, study_id: str, metrics: list[str] | None = None) -> dict[str, dict[str, float]]:
    """case id -> {metric: peak} for the cases of a study (a reused case reports the peaks of its result)."""
    stmt = (select(Case.id, Peak.metric, Peak.value).join(Peak, Peak.case_id == Case.result_case_id)
            .where(Case.study_id == study_id))
    if metrics:
        stmt = stmt.where(Peak.metric.in_(metrics))
    out: dict[str, dict[str, float]] = {}
    for case_id, metric, value in session.execute(stmt):
        out.setdefault(case_id, {})[metric] = value
    return out


def same_study(session: Session, definition: StudyDefinition) -> Study | None:
    """The newest study stored with exactly this definition (any state): what `ttbi run` of the same file reuses."""
    wanted = definition.model_dump(mode="json")
    for study in session.execute(select(Study).where(Study.name == definition.name)
                                 .order_by(Study.created_at.desc())).scalars():
        if study.definition == wanted:
            return study
    return None
