"""The states of a case and of a study, and the sets of them the service acts on: their one definition.

The store's models (db/models.py: the CHECK constraint of a case's state), the queries, the runner, the API's
schemas and filters, the metrics and the command line all read them from here.
"""

from __future__ import annotations

from enum import StrEnum


class CaseState(StrEnum):
    """Where a case is: waiting, computing, finished (succeeded, failed, cancelled) or reusing an earlier result."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"
    reused = "reused"


class StudyState(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


CASE_STATES = tuple(state.value for state in CaseState)
STUDY_STATES = tuple(state.value for state in StudyState)

# Waiting or computing, for a case and for a study: the states a process still acts on.
UNFINISHED = (CaseState.queued.value, CaseState.running.value)
# A study in one of these has ended: it changes no more unless its cases are retried or resumed.
STUDY_FINISHED = (StudyState.succeeded.value, StudyState.failed.value, StudyState.cancelled.value)
# A case in one of these is done: it counts whole in its study's progress, and when every case of a study is, the
# study ends.
CASE_FINISHED = (CaseState.succeeded.value, CaseState.failed.value, CaseState.cancelled.value,
                 CaseState.reused.value)
# A case in one of these has a result to read (its own, or the one it reused).
CASE_WITH_RESULT = (CaseState.succeeded.value, CaseState.reused.value)
# The cases `ttbi retry` and POST /studies/{id}/retry queue again.
CASE_RETRIED = (CaseState.failed.value, CaseState.cancelled.value)
