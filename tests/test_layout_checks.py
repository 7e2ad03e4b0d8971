"""Layout checks of a user's own bridge: the track covers the bridge, the deck type follows the track, and
`ttbi validate` says where the spans and output points are."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from pydantic import ValidationError

from service.study import StudyDefinition, StudyError, expand
from solver import Model, simulate
from solver.layout import layout_lines, point_location

ROOT = Path(__file__).resolve().parents[1]
THREE_SPANS = {"bridge": {"spans": [25.0, 25.0, 25.0]}}  # 12-87 m


def test_default_track_length_covers_a_long_bridge_and_says_so() -> None:
    model = Model.model_validate(THREE_SPANS)
    assert model.track.length is None and model.track.section_length == 99.0  # 12 m of track after it, as before
    assert model.track_length_rule() == {"length": 99.0, "chosen_by": "bridge", "default": 99.0,
                                         "rule": "max(56 m, bridge.start + bridge end)"}
    assert model.section_of_interest_end() == 99.0
    # The paper's layout keeps its 56 m; a resolved model keeps the length unset, so the rule survives a round trip.
    assert Model.model_validate({}).track_length_rule()["chosen_by"] == "default"
    again = Model.model_validate(model.model_dump(mode="json"))
    assert again.track.section_length == 99.0 and again.track_length_rule()["chosen_by"] == "bridge"
    given = Model.model_validate({**THREE_SPANS, "track": {"length": 90.0}})
    assert given.track_length_rule()["chosen_by"] == "user" and given.track.x_max == 170.0


def test_track_length_meta_of_a_run() -> None:
    model = Model.model_validate({"bridge": {"start": 4.0, "spans": [30.0, 30.0]}, "train": {"cars": 1},
                                  "track": {"lead_in": 5.0, "lead_out": 5.0}, "solver": {"time_step": 1e-3},
                                  "output": {"keep_series": False, "points": {"A": 34.0}}})
    meta = simulate(model).meta
    assert meta["track_length_rule"]["length"] == 68.0 and meta["track_length_rule"]["chosen_by"] == "bridge"


@pytest.mark.parametrize(("data", "words"), [
    ({**THREE_SPANS, "track": {"length": 56.0}},
     ["track.length = 56 m ends before the bridge does (12–87 m)", "allowed range 87 m ≤ track.length ≤ 2000 m",
      "leave track.length out for 99 m"]),
    ({"bridge": {"start": -2.0}}, ["bridge.start = -2 m", "allowed range bridge.start ≥ 0 m"]),
])
def test_a_track_that_does_not_cover_the_bridge_is_an_error_naming_the_field(data: dict, words: list[str]) -> None:
    with pytest.raises(ValidationError) as error:
        Model.model_validate(data)
    message = error.value.errors()[0]["msg"]
    for word in words:
        assert word in message
    # A study names it too, as one line, before anything runs.
    with pytest.raises(StudyError, match="track.length|bridge.start"):
        expand(StudyDefinition(name="short", base=data), 100, 10**7)


def test_deck_type_follows_track_kind_unless_given() -> None:
    assert Model.model_validate({"track": {"kind": "ballasted"}}).bridge.deck_type == "ballasted"
    assert Model.model_validate({}).bridge.deck_type == "direct_fastening"
    given = Model.model_validate({"track": {"kind": "ballasted"}, "bridge": {"deck_type": "direct_fastening"}})
    assert given.bridge.deck_type == "direct_fastening"
    # The resolved model of a study carries the followed value (what the EN check of the results reads).
    (case,) = expand(StudyDefinition(name="deck", base={"track": {"kind": "ballasted"}}), 10, 10**7)
    assert case.model["bridge"]["deck_type"] == "ballasted"


def test_point_locations_relative_to_the_spans() -> None:
    model = Model.model_validate({**THREE_SPANS, "track": {"lead_in": 20.0}})
    assert point_location(model, 37.0) == "over the pier between spans 1 and 2"
    assert point_location(model, 49.5) == "at mid-span of span 2"
    assert point_location(model, 70.0) == "in span 3, 8 m from its left bearing (0.32 of the span)"
    assert point_location(model, 6.0) == "on the approach, 6 m before the bridge"
    assert point_location(model, 12.0) == "over the bridge's first bearing (abutment)"
    assert point_location(model, 87.0) == "over the bridge's last bearing (abutment)"
    assert point_location(model, 90.0) == "past the bridge, 3 m after its end"
    assert point_location(model, -5.0) == "in the lead-in, 5 m before the section of interest"
    assert point_location(model, 100.0) == "in the lead-out, 1 m past the section of interest"
    lines = layout_lines(model, given=set())
    assert "point A (output.points not given: the default A and B): x = 6 m, on the approach" in "\n".join(lines)
    assert "bridge.deck_type direct_fastening (follows track.kind, EN 1990 limit 5 m/s²)" in lines[1]


def test_validate_echoes_the_layout_and_output_points(tmp_path: Path) -> None:
    study = {"name": "three spans", "base": {**THREE_SPANS, "track": {"kind": "ballasted"},
                                             "output": {"points": {"P1": 37.0, "M2": 49.5}}},
             "axes": {"train.speed": [50, 90]}}
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(study))
    done = subprocess.run([sys.executable, "-m", "service.cli", "validate", str(path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "section of interest: 0–99 m (track.length not given: max(56 m, bridge.start + bridge end))" in out
    assert "spans 1: 12–37 m, 2: 37–62 m, 3: 62–87 m" in out
    assert "bridge.deck_type ballasted (follows track.kind, EN 1990 limit 3.5 m/s²)" in out
    assert "point P1 (output.points): x = 37 m, over the pier between spans 1 and 2" in out
    assert "point M2 (output.points): x = 49.5 m, at mid-span of span 2" in out
