"""The states of cases and studies: one definition, and the sets the service acts on drawn from it."""

from __future__ import annotations

from service.db.models import CASE_STATE_CHECK
from service.states import (
    CASE_FINISHED,
    CASE_RETRIED,
    CASE_STATES,
    CASE_WITH_RESULT,
    STUDY_FINISHED,
    STUDY_STATES,
    UNFINISHED,
)


def test_every_state_is_finished_or_unfinished_and_the_subsets_are_states() -> None:
    assert sorted(CASE_FINISHED + UNFINISHED) == sorted(CASE_STATES)
    assert sorted(STUDY_FINISHED + UNFINISHED) == sorted(STUDY_STATES)
    assert set(CASE_WITH_RESULT) <= set(CASE_FINISHED) and set(CASE_RETRIED) <= set(CASE_FINISHED)
    assert not set(CASE_WITH_RESULT) & set(CASE_RETRIED)


def test_the_store_accepts_exactly_the_case_states() -> None:
    listed = CASE_STATE_CHECK.removeprefix("state IN (").removesuffix(")").split(", ")
    assert listed == [f"'{state}'" for state in CASE_STATES]
