"""A sampled study in a store without running the solver: its cases as `expand` makes them, marked succeeded with
peaks computed from each case's model by a closed form, so that statistics, sensitivity and figures have known
answers."""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy import select, update

import migrations
from service.db.models import Case, Peak
from service.db.queries import create_study, refresh_study_state
from service.db.session import session_scope
from service.study import StudyDefinition, expand
from solver.fingerprint import solver_fingerprint

MASS = "train.vehicle.car_body_mass"
MEAN, STD = 40e3, 2e3
DECK = "bridge_deck_acceleration_en_span1"
RAIL = "rail_acceleration_vertical_left_A"
DEFECT_FACTOR = 1.25  # every defect case's peaks: this times its twin's

SAMPLED_STUDY = {
    "name": "sampled-store",
    "base": {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0}, "solver": {"time_step": 1e-3}},
    "axes": {"train.speed": [40, 60], "unsupported_sleepers": {"intact": [], "A1": [{"x": 6.0}]}},
    "sampling": {
        "samples": 16,
        "seed": 3,
        "distributions": {MASS: {"distribution": "normal", "mean": MEAN, "std": STD}},
    },
}


def value(model: dict, path: str) -> float:
    node = model
    for key in path.split("."):
        node = node[key]
    return node


def deck_peak(model: dict) -> float:
    """A deck acceleration linear in the car body mass, 3.5 m/s² at the mean mass and 50 m/s, times the defect's
    factor: at 60 m/s a part of the samples exceeds the ballasted deck's limit of 3.5 m/s²."""
    linear = 3.5 * (value(model, MASS) / MEAN) * (model["train"]["speed"] / 50.0)
    return linear * (DEFECT_FACTOR if model["unsupported_sleepers"] else 1.0)


def peaks(model: dict) -> dict[str, float]:
    return {DECK: deck_peak(model), RAIL: 10.0 * deck_peak(model)}


def store_sampled_study(
    url: str,
    study: dict | None = None,
    peaks_of: Callable[[dict], dict[str, float]] = peaks,
    skip: Callable[[dict], bool] = lambda params: False,
    owner: str | None = None,
) -> str:
    """Store the study (migrating the database first) with every case succeeded and its peaks from `peaks_of`
    (cases for which `skip(params)` is true stay queued); returns its id."""
    migrations.upgrade(url)
    definition = StudyDefinition.model_validate(study or SAMPLED_STUDY)
    specs = expand(definition, max_cases=100_000, max_steps=10**9)
    with session_scope(url) as session:
        study_id = create_study(session, definition, specs, owner).id
    fingerprint = solver_fingerprint()  # as the runner records it: the results are this solver's, so reusable
    with session_scope(url) as session:
        for case_id, params, model in session.execute(
            select(Case.id, Case.params, Case.model).where(Case.study_id == study_id)
        ).all():
            if skip(params):
                continue
            session.execute(
                update(Case)
                .where(Case.id == case_id)
                .values(state="succeeded", result_case_id=case_id, progress=1.0, meta={}, solver_fingerprint=fingerprint)
            )
            session.add_all(Peak(case_id=case_id, metric=m, value=v) for m, v in peaks_of(model).items())
        session.flush()
        refresh_study_state(session, study_id)
    return study_id
