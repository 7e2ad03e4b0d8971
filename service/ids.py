"""Ids given by their start: the one resolver of study and case ids, for the CLI's local store and for the API.

An id is 32 hex characters; `ttbi run` and the tables print its first 8. Any prefix of at least MIN_PREFIX characters
that only one visible study (or case) has stands for that id; a prefix that several have is an error listing them.
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from .db.models import Case, Study

MIN_PREFIX = 8  # characters: what the CLI prints, and enough to be unique among millions of ids
LISTED = 10  # matching ids named in the message of an ambiguous prefix


class AmbiguousId(LookupError):
    """A prefix that several ids start with; `matches` are some of them (at most LISTED), `field` what was given."""

    def __init__(self, field: str, kind: str, prefix: str, matches: list[str]):
        shown = ", ".join(matches[:LISTED]) + (", ..." if len(matches) > LISTED else "")
        super().__init__(f"'{prefix}' is the start of several {kind} ids ({shown}); give more of it")
        self.field, self.prefix, self.matches = field, prefix, matches[:LISTED]


def _resolve(session: Session, column, text: str, where: list, field: str, kind: str) -> str | None:
    """The id equal to `text`, else the only one starting with it (MIN_PREFIX characters or more), else None."""
    exact = session.execute(select(column).where(column == text, *where)).scalar()
    if exact is not None:
        return exact
    if len(text) < MIN_PREFIX:
        return None
    matches = list(session.execute(select(column).where(column.startswith(text, autoescape=True), *where)
                                   .order_by(column).limit(LISTED + 1)).scalars())
    if len(matches) > 1:
        raise AmbiguousId(field, kind, text, matches)
    return matches[0] if matches else None


def study_id_of(session: Session, text: str, owner: str | None = None, field: str = "study_id") -> str | None:
    """The id of the study given by its id or its start; `owner`: only that owner's studies (None: every study)."""
    where = [] if owner is None else [Study.owner == owner]
    return _resolve(session, Study.id, text, where, field, "study")


def case_id_of(session: Session, text: str, owner: str | None = None, study_id: str | None = None,
               field: str = "case_id") -> str | None:
    """The id of the case given by its id or its start, among one study's cases or (None) every visible case."""
    where = [] if study_id is None else [Case.study_id == study_id]
    if owner is not None:
        where.append(Case.study_id.in_(select(Study.id).where(Study.owner == owner)))
    return _resolve(session, Case.id, text, where, field, "case")
