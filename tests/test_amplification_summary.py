"""The answer of a study on a bridge of the user's own: per quantity the worst amplification over every span, output
point, side and void, the governing one (CLI, API, dashboard default, standard figures), the warnings of a factor
(small intact peak, a wheel off the rail) in every place a factor is shown, and figures that draw round-off flat."""

from __future__ import annotations

import csv
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient
from matplotlib.backends.backend_agg import FigureCanvasAgg
from sqlalchemy import select, update

import migrations
from service.api.app import create_app
from service.config import Settings
from service.db.models import Case, Peak, Study
from service.db.queries import (
    SMALL_BASELINE_FRACTION,
    WHEEL_UNLOADING_LIMIT,
    amplification,
    amplification_summary,
    peaks_of,
)
from service.db.session import session_scope
from solver import Model
from solver.registry import metric_family

from .conftest import IN_PROCESS, ttbi_in_process
from .test_service_api import NoExecutor

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(600)

# Three 25 m spans (piers at x = 37 m and 62 m), output points over the first pier and at mid-span 2, one car at two
# speeds; three sleepers gone over the pier, two under the left rail at mid-span 2.
THREE_SPANS = {
    "name": "three-spans",
    "base": {"bridge": {"start": 12.0, "spans": [25.0, 25.0, 25.0]},
             "track": {"length": 100.0, "lead_in": 20.0, "lead_out": 10.0, "elements_per_sleeper_bay": 1},
             "train": {"cars": 1}, "solver": {"time_step": 1e-3},
             "output": {"points": {"P1": 37.0, "M2": 49.5}}},
    "axes": {"train.speed": [50, 90],
             "unsupported_sleepers": {"pier": [{"x": 36.0}, {"x": 37.0}, {"x": 38.0}],
                                      "mid2": [{"x": 49.0, "side": "left"}, {"x": 50.0, "side": "left"}]}},
    "channels": ["rail_acceleration_vertical_left_P1"],
}


def _ttbi(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    if args[0] in IN_PROCESS:
        done = ttbi_in_process(*args, cwd=cwd, env=env)
        assert "Traceback" not in done.stderr, done.stderr
        return done
    environment = {k: v for k, v in os.environ.items() if not k.startswith(("TTBI_", "PROMETHEUS_"))}
    done = subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=500, env={**environment, "PYTHONPATH": str(ROOT), **(env or {})})
    assert "Traceback" not in done.stderr, done.stderr
    return done


@pytest.fixture(scope="module")
def three_spans(tmp_path_factory) -> dict:
    """`ttbi run` of the three-span study (6 cases) with its standard figures."""
    cwd = tmp_path_factory.mktemp("three-spans")
    (cwd / "study.yaml").write_text(yaml.safe_dump(THREE_SPANS))
    done = _ttbi("run", "study.yaml", "--workers", "1", "--plots", "figures", cwd=cwd)
    assert done.returncode == 0, (done.stdout, done.stderr)
    study_id = re.search(r"\(([0-9a-f]{32})\)", done.stdout).group(1)
    return {"cwd": cwd, "stdout": done.stdout, "url": f"sqlite:///{cwd / 'ttbi.db'}", "study_id": study_id}


def _worst_by_family(session, study_id: str) -> dict[str, tuple[float, str, str]]:
    """Per quantity the worst factor, found metric by metric through the amplification table (the summary's rule:
    factors over a small intact peak only for a quantity without any other; dimensionless metrics left out; equal
    factors to the first name)."""
    metrics = {m for peaks in (peaks_of(session, c) for c in session.scalars(
        select(Case).where(Case.study_id == study_id))) for m in peaks}
    found: dict[str, tuple[bool, float, str, str]] = {}
    for metric in sorted(metrics):
        family = metric_family(metric)
        if family.unit == "-":
            continue
        for row in amplification(session, study_id, metric):
            if row["amplification"] is None:
                continue
            significant = not any(w["code"] == "small_baseline" for w in row["warnings"])
            candidate = (significant, row["amplification"], metric, row["case_id"])
            current = found.get(family.key)
            # Metrics in name order: a factor equal within 1e-9 (both rails, round-off) stays with the first name.
            if current is None or candidate[0] > current[0] or (
                    candidate[0] == current[0] and candidate[1] > current[1] * (1 + 1e-9)):
                found[family.key] = candidate
    return {key: (value[1], value[2], value[3]) for key, value in found.items()}


def test_run_summary_names_the_governing_point_span_and_case(three_spans) -> None:
    out, study_id = three_spans["stdout"], three_spans["study_id"]
    with session_scope(three_spans["url"]) as session:
        summary = amplification_summary(session, study_id)
        expected = _worst_by_family(session, study_id)
        cases = {c.id: c for c in session.scalars(select(Case).where(Case.study_id == study_id))}
    # Every quantity's worst factor over both points, all three spans and both rails, as the tables give it.
    got = {r["quantity_key"]: (r["amplification"], r["metric"], r["case_id"]) for r in summary["quantities"]}
    assert got.keys() == expected.keys()
    for key, (factor, metric, case_id) in expected.items():
        assert got[key][0] == pytest.approx(factor, rel=1e-12) and got[key][1:] == (metric, case_id), key
    # Sleepers gone over the pier govern: the rail over the pier (point P1; either rail, both seats are gone), at
    # the higher speed; the bridge answers on span 2, not on span 1 where a summary of span 1 and A would look.
    governing = summary["governing"]
    assert re.fullmatch(r"rail_(acceleration|displacement)_vertical_(left|right)_P1", governing["metric"])
    assert governing["metric"] == summary["metric"]
    assert (cases[governing["case_id"]].defect, cases[governing["case_id"]].speed) == ("pier", 90.0)
    assert governing["amplification"] == max(r["amplification"] for r in summary["quantities"])
    bridge = next(r for r in summary["quantities"] if r["quantity_key"] == "bridge_acceleration_vertical")
    assert bridge["metric"] == "bridge_acceleration_vertical_span2" and bridge["location"] == "span 2"
    assert {"rail_displacement_vertical", "wheel_rail_force_vertical"} <= got.keys()
    # The CLI prints the same rows and names the governing metric, point and case; nothing of points A or B.
    assert "per quantity, over every span, point, side and void" in out
    assert (f"governing: {governing['quantity'][0].lower()}{governing['quantity'][1:]}, {governing['location']} "
            f"({governing['metric']}), {governing['amplification']:.3f} × the intact peak in pier at 90.0 m/s") in out
    assert "span 2 (bridge_acceleration_vertical_span2)" in out
    for row in summary["quantities"]:
        assert f"{row['amplification']:.3f}" in out and row["metric"] in out
    assert not re.search(r"_(A|B)\b", out)


def test_api_cli_and_figures_follow_the_governing_quantity(three_spans, processes) -> None:
    cwd, url, study_id = three_spans["cwd"], three_spans["url"], three_spans["study_id"]
    with session_scope(url) as session:
        summary = amplification_summary(session, study_id)
    with TestClient(create_app(Settings(database_url=url, executor="local"), NoExecutor())) as client:
        answer = client.get(f"/api/v1/studies/{study_id}/amplification-summary")
        assert answer.status_code == 200, answer.text
        assert answer.json() == json.loads(json.dumps(summary))  # the dashboard's default metric is the CLI's
        assert client.get(f"/api/v1/studies/{'0' * 32}/amplification-summary").status_code == 404
    # `ttbi amplification ID` without --metric shows the governing metric, on the store and through a server.
    local = _ttbi("amplification", study_id, "--json", cwd=cwd)
    assert local.returncode == 0 and json.loads(local.stdout)["metric"] == summary["metric"]
    base = processes.api({"TTBI_DATABASE_URL": url, "TTBI_EXECUTOR": "local", "TTBI_WORKERS": "1"})
    assert _ttbi("amplification", study_id, "--json", "--server", base, cwd=cwd).stdout == local.stdout
    # `ttbi results ID` shows the peaks of each quantity's worst metric (not of points A and B, which this study
    # does not have), here and through the server.
    peaks = _ttbi("results", study_id, "--csv", cwd=cwd).stdout
    header = next(csv.reader(io.StringIO(peaks)))
    assert [h.split(" [")[0] for h in header[-len(summary["quantities"]):]] == [
        r["metric"] for r in summary["quantities"]]
    assert _ttbi("results", study_id, "--csv", "--server", base, cwd=cwd).stdout == peaks
    # The amplification CSV of the governing metric: the same here, through the server, and from the API.
    amplification_csv = _ttbi("amplification", study_id, "--csv", cwd=cwd).stdout
    assert _ttbi("amplification", study_id, "--csv", "--server", base, cwd=cwd).stdout == amplification_csv
    assert httpx.get(f"{base}/api/v1/studies/{study_id}/amplification",
                     params={"metric": summary["metric"], "format": "csv"}).text == amplification_csv
    # The standard figures: the governing metric's speed, sleepers, heat map and history; rail acceleration and
    # wheel force at each output point; bridge acceleration at each span.
    figures = {p.name for p in (cwd / "figures" / "three-spans").iterdir()}
    governing = summary["metric"]
    worst = {r["quantity_key"]: r["metric"] for r in summary["quantities"]}

    def side(key: str) -> str:
        return "right" if "_right" in worst[key] else "left"

    wanted = {f"{kind}-{governing}.png" for kind in ("speed", "sleepers", "heatmap")}
    # The history of the governing metric's worst case, of the study's stored channel if the metric is not one.
    channel = governing if governing in THREE_SPANS["channels"] else THREE_SPANS["channels"][0]
    wanted.add(f"history-{channel}.png")
    wanted |= {f"speed-rail_acceleration_vertical_{side('rail_acceleration_vertical')}_{p}.png" for p in ("P1", "M2")}
    wanted |= {f"speed-wheel_rail_force_vertical_{side('wheel_rail_force_vertical')}_{p}.png" for p in ("P1", "M2")}
    wanted |= {f"speed-bridge_acceleration_vertical_span{i}.png" for i in (1, 2, 3)}
    assert wanted <= figures, wanted - figures


def test_wheel_off_the_rail_is_warned_of_in_every_table(three_spans) -> None:
    cwd, url, study_id = three_spans["cwd"], three_spans["url"], three_spans["study_id"]
    metric = "wheel_rail_force_vertical_left_M2"
    with session_scope(url) as session:
        rows = amplification(session, study_id, metric)
        cases = {c.id: c for c in session.scalars(select(Case).where(Case.study_id == study_id))}
        unloading = {cid: peaks_of(session, c).get("wheel_unloading_ratio") for cid, c in cases.items()}

    def off_rail(case_id: str) -> bool:
        return unloading[case_id] >= WHEEL_UNLOADING_LIMIT or bool((cases[case_id].meta or {}).get("lift_off_events"))

    warned = {r["case_id"]: [w for w in r["warnings"] if w["code"] == "wheel_off_rail"] for r in rows}
    for r in rows:
        expected = [which for which, cid in (("defect case", r["case_id"]), ("intact baseline", r["baseline_case_id"]))
                    if off_rail(cid)]
        assert [w["message"].split(": ")[0].rsplit(" in the ", 1)[1] for w in warned[r["case_id"]]] == expected
    pier = next(r for r in rows if cases[r["case_id"]].defect == "pier" and r["speed"] == 90)
    (warning,) = warned[pier["case_id"]]  # three sleepers gone at 90 m/s: the wheel leaves the rail
    assert warning["field"] == "wheel_unloading_ratio" and warning["value"] >= WHEEL_UNLOADING_LIMIT
    assert f"ΔP/P0 ≥ {WHEEL_UNLOADING_LIMIT:g}" in warning["message"] and "wheel_unloading_ratio" in warning["message"]
    # The CLI's table marks the row and prints the message; its CSV and the API's CSV carry it in a column.
    table = _ttbi("amplification", study_id, "--metric", metric, cwd=cwd)
    assert table.returncode == 0 and "⚠" in table.stdout and warning["message"][:60] in table.stdout
    cli_text = _ttbi("amplification", study_id, "--metric", metric, "--csv", cwd=cwd).stdout
    cli_csv = list(csv.DictReader(io.StringIO(cli_text)))
    with TestClient(create_app(Settings(database_url=url, executor="local"), NoExecutor())) as client:
        api_text = client.get(f"/api/v1/studies/{study_id}/amplification",
                              params={"metric": metric, "format": "csv"}).text
        api_csv = list(csv.DictReader(io.StringIO(api_text)))
        api_rows = client.get(f"/api/v1/studies/{study_id}/amplification", params={"metric": metric}).json()["items"]
    for listed in (cli_csv, api_csv):
        by_case = {r["case_id"]: r["warnings"] for r in listed}
        assert warning["message"] in by_case[pier["case_id"]]
        assert all(("wheel left the rail" in by_case[cid]) == bool(w) for cid, w in warned.items())
    assert [w["code"] for w in next(r for r in api_rows if r["case_id"] == pier["case_id"])["warnings"]] == \
        [w["code"] for w in pier["warnings"]]
    assert cli_text == api_text  # one exporter: the same CSV, baseline ids and warnings included
    assert all(r["baseline_case_id"] == next(p for p in rows if p["case_id"] == r["case_id"])["baseline_case_id"]
               for r in cli_csv)


@pytest.fixture(params=["sqlite", "postgresql"])
def stored(request, tmp_path):
    """A study stored through the API (SQLite, PostgreSQL); `fill(values)` gives its cases results:
    metric -> {(defect, speed): peak}."""
    url = f"sqlite:///{tmp_path / 'ttbi.db'}" if request.param == "sqlite" else request.getfixturevalue("postgres_url")
    migrations.upgrade(url)
    study = {"name": "stored", "base": {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0,
                                                                       "elements_per_sleeper_bay": 1},
                                        "solver": {"time_step": 1e-3}},
             "axes": {"train.speed": [40, 100], "unsupported_sleepers": {"A2": [{"x": 6.0}, {"x": 7.0}]}}}
    with TestClient(create_app(Settings(database_url=url, executor="local"), NoExecutor())) as client:
        study_id = client.post("/api/v1/studies", json=study).json()["id"]

    def fill(values: dict[str, dict[tuple[str, float], float]]) -> dict[tuple[str, float], str]:
        with session_scope(url) as session:
            ids = {(c.defect, c.speed): c.id for c in session.scalars(select(Case).where(Case.study_id == study_id))}
            session.execute(update(Case).where(Case.study_id == study_id).values(
                state="succeeded", result_case_id=Case.id, progress=1.0, meta={"static_wheel_load": 71613.0}))
            for metric, peaks in values.items():
                session.add_all(Peak(case_id=ids[key], metric=metric, value=v) for key, v in peaks.items())
        return ids

    return url, study_id, fill


def test_small_intact_peak_is_warned_of_and_does_not_govern(stored) -> None:
    url, study_id, fill = stored
    acc, force = "rail_acceleration_vertical_left_A", "wheel_rail_force_vertical_left_A"
    # At 40 m/s the intact rail acceleration is 2.5 % of its largest intact peak (at 100 m/s): 10× on it is a
    # factor of a small number; 1.5× at 100 m/s is the answer. The force's only factor is over a small peak (its
    # defect case at 100 m/s has no result).
    ids = fill({acc: {("intact", 40.0): 0.05, ("A2", 40.0): 0.5, ("intact", 100.0): 2.0, ("A2", 100.0): 3.0},
                force: {("intact", 40.0): 1.0, ("A2", 40.0): 4.0, ("intact", 100.0): 100e3}})
    with session_scope(url) as session:
        rows = {r["case_id"]: r for r in amplification(session, study_id, acc)}
        summary = amplification_summary(session, study_id)
    (small,) = [w for w in rows[ids[("A2", 40.0)]]["warnings"] if w["code"] == "small_baseline"]
    assert small["field"] == "baseline_peak" and small["value"] == 0.05
    assert small["recommended"] == pytest.approx(SMALL_BASELINE_FRACTION * 2.0)
    assert f"below {SMALL_BASELINE_FRACTION * 100:g} % of the study's largest intact peak of this metric (2 m/s²)" in \
        small["message"]
    assert not rows[ids[("A2", 100.0)]]["warnings"]
    by_key = {r["quantity_key"]: r for r in summary["quantities"]}
    assert by_key["rail_acceleration_vertical"]["case_id"] == ids[("A2", 100.0)]
    assert by_key["rail_acceleration_vertical"]["amplification"] == pytest.approx(1.5)
    assert by_key["wheel_rail_force_vertical"]["small_baseline"] and \
        by_key["wheel_rail_force_vertical"]["amplification"] == pytest.approx(4.0)
    assert summary["governing"]["metric"] == acc  # 1.5 over a real intact peak outranks 4.0 over a small one
    # The fraction is stated where users read it.
    assert f"{SMALL_BASELINE_FRACTION * 100:g} %" in (ROOT / "docs" / "study.md").read_text()


def test_round_off_is_drawn_flat_without_an_offset_axis(stored) -> None:
    from service.db.models import Series
    from service.db.queries import encode_series
    from service.plots import plot_history, plot_sleepers, plot_speed

    url, study_id, fill = stored
    flat, real = "wheel_rail_force_vertical_left_A", "rail_acceleration_vertical_left_A"
    # A force equal within 1e-7 N (the floor: 1e-9 of the static wheel load, 7.2e-5 N), and a real variation.
    base = 72241.84842
    fill({flat: {("intact", 40.0): base, ("A2", 40.0): base + 1e-7, ("intact", 100.0): base + 2e-7,
                 ("A2", 100.0): base + 3e-7},
          real: {("intact", 40.0): 2.0, ("A2", 40.0): 2.5, ("intact", 100.0): 3.0, ("A2", 100.0): 4.0}})
    with session_scope(url) as session:
        study = session.get(Study, study_id)
        for draw, args in ((plot_speed, ()), (plot_sleepers, (100.0,))):
            fig = draw(session, study, flat, *args)
            FigureCanvasAgg(fig).draw()
            ax = fig.axes[0]
            assert ax.yaxis.get_offset_text().get_text() == ""  # no '1e-10 + 7.224e1'
            for line in ax.get_lines():
                y = np.asarray(line.get_ydata(), dtype=float)
                assert np.ptp(y) == 0.0, line.get_label()
            low, high = ax.get_ylim()
            assert low == pytest.approx(base * 1e-3 * 0.95, rel=1e-6) and high == pytest.approx(base * 1e-3 * 1.05,
                                                                                              rel=1e-6)
            labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
            assert len(set(labels)) == len(labels) and all(len(t) <= 6 for t in labels), labels
        fig = plot_speed(session, study, real)  # a real trend stays a trend
        assert {np.ptp(np.asarray(line.get_ydata(), dtype=float)) for line in fig.axes[0].get_lines()} == {1.0, 1.5}
        # A history whose samples differ only by the float32 storage's last bit (a constant force in float64).
        value = np.float32(base)
        steps = np.array([value, np.nextafter(value, np.float32(np.inf))] * 50, dtype=np.float32)
        channel = "wheel_rail_force_vertical_left"
        for case in session.scalars(select(Case).where(Case.study_id == study_id)):
            session.add_all([Series(case_id=case.id, channel="time", points=steps.size,
                                    data=encode_series(np.arange(steps.size) * 1e-3)),
                             Series(case_id=case.id, channel=channel, points=steps.size, data=encode_series(steps))])
        session.flush()
        fig = plot_history(session, study, flat, None, channel)
        FigureCanvasAgg(fig).draw()
        ax = fig.axes[0]
        assert ax.yaxis.get_offset_text().get_text() == ""
        drawn = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
        assert len(drawn) == 2 and all(np.ptp(np.asarray(line.get_ydata(), dtype=float)) == 0 for line in drawn)
        assert ax.get_ylim()[1] - ax.get_ylim()[0] == pytest.approx(0.1 * float(value) * 1e-3, rel=1e-6)


def test_history_is_drawn_along_the_track_with_its_point_marked(three_spans) -> None:
    from service.plots import plot_history

    url, study_id = three_spans["url"], three_spans["study_id"]
    with session_scope(url) as session:
        study = session.get(Study, study_id)
        fig = plot_history(session, study, "rail_acceleration_vertical_left_P1", None, None)
        (worst,) = [r for r in amplification(session, study_id, "rail_acceleration_vertical_left_P1")
                    if r["amplification"] == max(x["amplification"] for x in
                                                 amplification(session, study_id, "rail_acceleration_vertical_left_P1"))]
        model = Model.model_validate(session.get(Case, worst["case_id"]).model)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "Position of the leading axle along the track, x (m)"
    curves = {line.get_label(): np.asarray(line.get_xdata(), dtype=float) for line in ax.get_lines()
              if not line.get_label().startswith("_")}
    assert set(curves) == {"pier", "intact (baseline)"}
    x = curves["pier"]
    assert x[0] == pytest.approx(model.start_position()) and np.all(np.diff(x) > 0)
    assert x[-1] == pytest.approx(model.start_position() + model.train.speed * model.duration(), abs=5.0)
    marks = [line for line in ax.get_lines() if line.get_label().startswith("_")]
    assert [tuple(np.asarray(m.get_xdata(), dtype=float)) for m in marks] == [(37.0, 37.0)]
    assert "P1: x = 37 m" in [t.get_text() for t in ax.texts]


def test_a_metric_s_quantity_and_location_come_from_the_registry() -> None:
    cases = {"rail_acceleration_vertical_right_M2": ("rail_acceleration_vertical", "right rail at M2"),
             "wheel_rail_force_vertical_left": ("wheel_rail_force_vertical", "left wheels"),
             "wheel_rail_force_vertical_left_P1": ("wheel_rail_force_vertical", "left wheels at P1"),
             "bridge_displacement_lateral_span3": ("bridge_displacement_lateral", "span 3"),
             "sleeper_ballast_force_left_void2_prev": ("sleeper_ballast_force",
                                                       "left rail seat, void 2, the sleeper before it"),
             "car_body_acceleration_vertical": ("car_body_acceleration_vertical", "")}
    for name, (key, location) in cases.items():
        family = metric_family(name)
        assert (family.key, family.location) == (key, location), name
    assert metric_family("rail_acceleration_vertical_left_A").quantity == "Rail vertical acceleration"
    assert metric_family("bridge_dynamic_factor_span2").unit == "-"  # a ratio: not in the summary


def test_a_history_draws_the_metric_or_a_stored_channel_at_its_place() -> None:
    from types import SimpleNamespace

    from service.plots import history_channel

    study = SimpleNamespace(definition={"channels": ["bridge_displacement_vertical_span1",
                                                     "bridge_acceleration_vertical_span1",
                                                     "rail_acceleration_vertical_left_A"]})
    assert history_channel(study, "bridge_acceleration_vertical_span1") == "bridge_acceleration_vertical_span1"
    assert history_channel(study, "rail_acceleration_vertical_right_B") == "rail_acceleration_vertical_left_A"
    # The EN-filtered deck acceleration is not stored: the unfiltered one at the same span.
    assert history_channel(study, "bridge_deck_acceleration_en_span1") == "bridge_acceleration_vertical_span1"
    assert history_channel(study, "car_body_acceleration_vertical") == "bridge_displacement_vertical_span1"
    assert history_channel(SimpleNamespace(definition={"channels": []}), "wheel_unloading_ratio") is None
