"""Schemathesis against the app's own OpenAPI schema with every check: no 5xx, no response that contradicts the
schema, every request the schema allows accepted and every one it forbids refused.

The app runs as deployed (bearer tokens required); requests carry a valid token, and schemathesis' own negative
checks send some without one. POST /studies is fuzzed with generated StudyDefinition bodies (JSON and YAML); the
one tuning (schemathesis.toml) lets it refuse with 422 what JSON Schema cannot say, and the test checks that such a
refusal never names a type, a bound or a field the schema could have stated.
Bounded: a fixed number of generated requests per operation, derandomized so CI is repeatable.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.config import SchemathesisConfig

import migrations
from service.api.app import create_app
from service.auth import create_token
from service.config import Settings
from service.db.session import session_scope

from .conftest import ROOT
from .test_service_api import NoExecutor

_URL = f"sqlite:///{Path(tempfile.mkdtemp(prefix='ttbi-fuzz-')) / 'ttbi.db'}"
migrations.upgrade(_URL)
with session_scope(_URL) as _session:
    TOKEN = create_token(_session, "fuzzer")
APP = create_app(Settings(database_url=_URL, executor="local", max_cases_per_study=20, max_steps_per_case=3000,
                          auth_required=True), NoExecutor())
schema = schemathesis.openapi.from_asgi("/openapi.json", APP,
                                        config=SchemathesisConfig.from_path(str(ROOT / "schemathesis.toml")))
# pydantic's messages for what a JSON Schema states: a schema-valid body refused with one of them means the schema
# is looser than the validation behind it.
SCHEMA_LEVEL = ("Input should", "Field required", "Extra inputs are not permitted", "String should", "List should",
                "Dictionary should", "Object has no attribute", "Value should")


@schema.auth()
class BearerToken:
    """The fuzzer's token on every generated request (schemathesis' auth checks still send some without)."""

    def get(self, case, context) -> str:
        return TOKEN

    def set(self, case, data: str, context) -> None:
        case.headers = {**(case.headers or {}), "Authorization": f"Bearer {data}"}


@schema.parametrize()
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_api_conforms_to_its_schema(case) -> None:
    response = case.call_and_validate()  # every check
    if (case.operation.label in ("POST /api/v1/studies", "POST /api/v1/studies/{study_id}/extend")
            and response.status_code == 422
            and case.meta is not None and case.meta.generation.mode.is_positive):
        for error in response.json().get("errors", []):
            assert not error["message"].startswith(SCHEMA_LEVEL), (error, case.body)


def test_the_event_stream_conforms_to_its_event_schema() -> None:
    """A whole stream (progress, then end) checked event by event against the schema the OpenAPI gives each event."""
    from sqlalchemy import update

    from service.db.models import Case
    from service.db.queries import refresh_study_state
    from service.studies import submit_study
    from service.study import StudyDefinition

    from .conftest import SMALL_STUDY

    settings = Settings(database_url=_URL, executor="local", auth_required=True)
    study_id = submit_study(settings, StudyDefinition.model_validate(SMALL_STUDY), None, owner="fuzzer")
    with session_scope(_URL) as session:
        session.execute(update(Case).where(Case.study_id == study_id).values(state="succeeded", progress=1.0))
        refresh_study_state(session, study_id)
    operation = schema["/api/v1/studies/{study_id}/events"]["GET"]
    case = operation.Case(path_parameters={"study_id": study_id}, headers={"Authorization": f"Bearer {TOKEN}"})
    response = case.call_and_validate()
    events = [line for line in response.text.splitlines() if line.startswith("event:")]
    assert events == ["event: progress", "event: end"], response.text
