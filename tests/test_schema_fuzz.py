"""Schemathesis against the app's own OpenAPI schema: no 5xx and no response that contradicts the schema.

Bounded: a fixed number of generated requests per operation, derandomized so CI is repeatable.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import positive_data_acceptance

import migrations
from service.api.app import create_app
from service.config import Settings

from .test_service_api import NoExecutor

_URL = f"sqlite:///{Path(tempfile.mkdtemp(prefix='ttbi-fuzz-')) / 'ttbi.db'}"
migrations.upgrade(_URL)
APP = create_app(Settings(database_url=_URL, executor="local", max_cases_per_study=20, max_steps_per_case=3000),
                 NoExecutor())
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@schema.parametrize()
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_api_conforms_to_its_schema(case) -> None:
    # Every check but "schema-valid data must be accepted": ids and cursors of the schema are free strings,
    # and an unknown one is rightly a 404 or 400 problem.
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
