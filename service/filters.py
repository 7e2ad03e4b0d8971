"""Filter values checked against what exists: a state, an axis, a label, a defect or a channel that is not there is an
error listing the valid ones (never an empty answer that looks like "no cases"). Used by the API and the CLI."""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence

from sqlalchemy import distinct, select
from sqlalchemy.orm import Session

from .db.models import Case, Series, Study

LISTED = 40  # valid values named in a message; more are counted


class FilterError(ValueError):
    """A filter value that matches nothing that could exist; `field` is the filter, `valid` the values it takes."""

    def __init__(self, field: str, message: str, valid: Sequence[str]):
        super().__init__(f"{field}: {message}")
        self.field, self.message, self.valid = field, message, list(valid)


def check_known(field: str, given: Iterable[str], valid: Sequence[str], what: str) -> None:
    """Raise FilterError naming each value of `given` not in `valid` (with close matches) and listing `valid`."""
    valid = list(dict.fromkeys(valid))
    known = set(valid)
    unknown = [value for value in dict.fromkeys(given) if value not in known]
    if not unknown:
        return
    parts = []
    for value in unknown:
        close = difflib.get_close_matches(value, valid, n=3, cutoff=0.6)
        parts.append(f"'{value}'" + (f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""))
    listed = ", ".join(valid[:LISTED]) + (f", ... ({len(valid)} in all)" if len(valid) > LISTED else "")
    raise FilterError(field, f"unknown {what} {', '.join(parts)}; allowed: {listed or 'none'}", valid)


def split(text: str | None) -> list[str]:
    """The values of a comma-separated filter ('' and None: no filter)."""
    return [part.strip() for part in (text or "").split(",") if part.strip()]


def check_states(field: str, text: str | None, allowed: Sequence[str]) -> list[str] | None:
    """The states of a comma-separated filter, each one of `allowed`; None for no filter."""
    states = split(text)
    check_known(field, states, allowed, "state")
    return states or None


def _axis_labels(session: Session, study_id: str) -> dict[str, list[str]]:
    """Axis path -> its labels in the study's cases, in case order (added baselines' 'intact' included)."""
    labels: dict[str, dict[str, None]] = {}
    for params in session.execute(select(Case.params).where(Case.study_id == study_id)
                                  .order_by(Case.position)).scalars():
        for path, label in (params or {}).items():
            labels.setdefault(path, {})[str(label)] = None
    return {path: list(values) for path, values in labels.items()}


def _axes_of_studies(session: Session, owner: str | None) -> list[str]:
    """Axis paths of the studies a caller sees (from their definitions), for filters across studies."""
    stmt = select(Study.definition)
    if owner is not None:
        stmt = stmt.where(Study.owner == owner)
    paths: dict[str, None] = {}
    for definition in session.execute(stmt).scalars():
        paths.update(dict.fromkeys((definition or {}).get("axes") or {}))
        if (definition or {}).get("seeds"):
            paths["irregularity.seed"] = None
    return list(paths)


def _is_number(label: str) -> bool:
    """A numeric label: a number, or a number and its unit ('140 km/h', the label of a km/h range)."""
    try:
        float(label.split(" ", 1)[0])
    except ValueError:
        return False
    return True


def check_case_filters(session: Session, study_id: str | None, labels: dict[str, str],
                       ranges: Iterable[tuple[str, str]], defects: list[str] | None, owner: str | None = None) -> None:
    """Axis filters (param.PATH=labels, min./max.PATH=number) and defect labels against one study's cases; across
    studies (`study_id` None) the axis paths against the axes of the caller's studies."""
    ranges = list(ranges)
    if not (labels or ranges or defects):
        return
    if study_id is None:
        paths = _axes_of_studies(session, owner)
        for path in labels:
            check_known(f"param.{path}", [path], paths, "axis")
        for prefix, path in ranges:
            check_known(f"{prefix}{path}", [path], paths, "axis")
        return
    axes = _axis_labels(session, study_id)
    for path, text in labels.items():
        check_known(f"param.{path}", [path], list(axes), "axis")
        check_known(f"param.{path}", split(text), axes[path], f"value of {path}")
    for prefix, path in ranges:
        check_known(f"{prefix}{path}", [path], list(axes), "axis")
        words = [label for label in axes[path] if not _is_number(label)]
        if words:
            raise FilterError(f"{prefix}{path}", f"the values of {path} are not numbers ({', '.join(words[:5])}); "
                              f"filter them by label: param.{path}=a,b", axes[path])
    if defects:
        known = session.execute(select(distinct(Case.defect)).where(Case.study_id == study_id)
                                .order_by(Case.defect)).scalars()
        check_known("defect", defects, list(known), "defect")


def check_channels(session: Session, case: Case, channels: list[str]) -> None:
    """Channels of a case's stored time histories ('time' among them); before a result, those its model yields."""
    if case.result_case_id is not None:
        valid = list(session.execute(select(Series.channel).where(Series.case_id == case.result_case_id)
                                     .order_by(Series.channel)).scalars())
    else:
        from .study import names_of_models

        valid = ["time", *names_of_models([case.model])[1]] if case.model else []
    if not valid:
        valid_text = "this case keeps no time histories (the study's channels were empty, or output.keep_series false)"
        if channels:
            raise FilterError("channels", f"unknown channel {', '.join(repr(c) for c in channels)}; {valid_text}", [])
        return
    check_known("channels", channels, valid, "channel")
