"""Figures from the API and the CLI: every kind in PNG and SVG, and errors that name the parameter."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from fastapi.testclient import TestClient
from matplotlib.colors import to_hex
from sqlalchemy import select

import migrations
from service.api.app import create_app
from service.config import Settings
from service.db.models import Case
from service.db.session import session_scope
from service.runner import run_case

from .test_service_api import NoExecutor

STUDY = {
    "name": "plots",
    "base": {"train": {"cars": 1}, "track": {"lead_in": 20.0, "lead_out": 10.0, "elements_per_sleeper_bay": 1},
             "solver": {"time_step": 1e-3}},
    "axes": {"train.speed": [80, 100],
             "unsupported_sleepers": {"A1_both": [{"x": 6.0}], "A2_both": [{"x": 6.0}, {"x": 7.0}],
                                      "B1_left": [{"x": 28.0, "side": "left"}]}},
    "channels": ["rail_acceleration_vertical_left_A"],
}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A small study (2 speeds x intact, 1 and 2 sleepers at A, 1 at B) run to the end in this process."""
    url = f"sqlite:///{tmp_path_factory.mktemp('plots') / 'ttbi.db'}"
    migrations.upgrade(url)
    settings = Settings(database_url=url, executor="local")
    with TestClient(create_app(settings, NoExecutor())) as client:
        study_id = client.post("/api/v1/studies", json=STUDY).json()["id"]
        with session_scope(url) as session:
            ids = session.execute(select(Case.id).where(Case.study_id == study_id)).scalars().all()
        assert len(ids) == 8
        for case_id in ids:
            assert run_case(url, case_id) == "succeeded"
        yield client, study_id, url


@pytest.mark.parametrize("kind", ["speed", "sleepers", "heatmap", "history"])
@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_every_kind_renders_in_png_and_svg(finished, kind: str, fmt: str) -> None:
    client, study_id, _ = finished
    r = client.get(f"/api/v1/studies/{study_id}/plots/{kind}", params={"format": fmt})
    assert r.status_code == 200, r.text
    if fmt == "png":
        assert r.headers["content-type"] == "image/png" and r.content.startswith(b"\x89PNG")
    else:
        assert r.headers["content-type"].startswith("image/svg+xml") and b"<svg" in r.content[:2000]
        # Axes carry quantities with units, and the intact baseline is in every figure.
        text = r.content.decode()
        assert ("(m/s" in text or "Amplification" in text) and ("intact" in text or "1 = intact" in text)


def test_plot_errors_are_422_naming_the_parameter(finished) -> None:
    client, study_id, _ = finished
    cases = [({"format": "gif"}, "speed", "format"), ({"metric": "no_such_metric"}, "speed", "metric"),
             ({"x_axis": "bridge.span"}, "heatmap", "x_axis"), ({"speed": 55}, "sleepers", "speed"),
             ({}, "pie", "kind"), ({"channel": "nope"}, "history", "channel")]
    for params, kind, field in cases:
        r = client.get(f"/api/v1/studies/{study_id}/plots/{kind}", params=params)
        assert r.status_code == 422, (kind, params, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.json()["errors"][0]["field"] == field
    assert client.get("/api/v1/studies/nope/plots/speed").status_code == 404


def test_cli_plot_reads_the_local_store(finished, tmp_path) -> None:
    _, study_id, url = finished
    database = url.removeprefix("sqlite:///")
    out = tmp_path / "speed.svg"
    done = subprocess.run([sys.executable, "-m", "service.cli", "plot", study_id, "speed", "-o", str(out),
                           "--database", database, "--metric", "wheel_rail_force_vertical_left_A"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "<svg" in out.read_text()[:2000] and "kN" in out.read_text()
    bad = subprocess.run([sys.executable, "-m", "service.cli", "plot", study_id, "speed", "-o", "x.gif",
                          "--database", database], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--out" in bad.stderr and "Traceback" not in bad.stderr


def _figure(url: str, study_id: str, draw, *args):
    from service.db.models import Study

    with session_scope(url) as session:
        return draw(session, session.get(Study, study_id), *args)


def _curves(fig) -> dict[str, object]:
    ax = fig.axes[0]
    return {line.get_label(): line for line in ax.get_lines() if not line.get_label().startswith("_")}


def test_speed_plot_shows_every_curve_even_on_the_baseline(finished) -> None:
    from service.plots import plot_speed

    _, study_id, url = finished
    fig = _figure(url, study_id, plot_speed, "wheel_rail_force_vertical_left_A")
    curves = _curves(fig)
    assert set(curves) == {"intact (baseline)", "A1_both", "A2_both", "B1_left (= intact)"}, set(curves)
    baseline = curves.pop("intact (baseline)")
    # A defect at B does not change the force at A: its curve lies on the baseline, drawn over it with its own
    # open marker, and the legend says so.
    styles = {(line.get_color(), line.get_marker(), line.get_linestyle()) for line in curves.values()}
    assert len(styles) == 3 and all(line.get_marker() not in ("None", "", None) for line in curves.values())
    assert all(line.get_zorder() > baseline.get_zorder() for line in curves.values())
    assert baseline.get_alpha() < 1 and baseline.get_linewidth() > max(c.get_linewidth() for c in curves.values())
    title = fig.axes[0].get_title()
    assert "Wheel–rail vertical force, left wheels at A (kN)" in title and "A at x = 6 m" in title
    assert "before the bridge 12–44 m" in title and "(kN)" in fig.axes[0].get_ylabel()


def test_one_colour_per_defect_in_every_figure(finished) -> None:
    # Each defect's curve or points carry the same colour (and marker where there are markers) in the speed plots
    # of every metric, the sleeper plots and the history plot: read from the matplotlib artists before saving.
    from service.plots import plot_history, plot_sleepers, plot_speed

    _, study_id, url = finished
    defects = ("A1_both", "A2_both", "B1_left")

    def styles(fig) -> dict[str, tuple[str, str]]:
        found = {}
        for label, line in _curves(fig).items():
            name = label.split(" ")[0]
            if name in defects:
                assert name not in found, f"{name} drawn twice in one legend"
                found[name] = (to_hex(line.get_color()), line.get_marker())
        return found

    figures = [_figure(url, study_id, plot_speed, m) for m in ("rail_acceleration_vertical_left_A",
                                                                "rail_acceleration_vertical_left_B",
                                                                "bridge_acceleration_vertical_span1")]
    figures += [_figure(url, study_id, plot_sleepers, m, speed) for m in ("rail_acceleration_vertical_left_A",
                                                                          "wheel_rail_force_vertical_left_A")
                for speed in (80.0, None)]
    seen = [styles(fig) for fig in figures]
    assert all(set(s) == set(defects) for s in seen), seen
    assert all(s == seen[0] for s in seen), seen
    assert len({colour for colour, _ in seen[0].values()}) == 3 and len({m for _, m in seen[0].values()}) == 3
    # The sleeper plot's lines per location and side are neutral: no defect colour on a line of another defect.
    sleepers = _curves(figures[3])
    groups = {label: line for label, line in sleepers.items() if label.startswith("from x =")}
    assert set(groups) == {"from x = 6 m, both", "from x = 28 m, left"}
    assert not {to_hex(line.get_color()) for line in groups.values()} & {c for c, _ in seen[0].values()}
    assert groups["from x = 6 m, both"].get_xdata().tolist() == [0, 1, 2]  # from the intact baseline at 0
    history = _curves(_figure(url, study_id, plot_history, "rail_acceleration_vertical_left_A", None, None))
    (defect,) = [label for label in history if not label.startswith("intact")]
    assert to_hex(history[defect].get_color()) == seen[0][defect][0]


def test_history_draws_the_baseline_visibly_over_the_defect(finished) -> None:
    from service.plots import plot_history

    _, study_id, url = finished
    fig = _figure(url, study_id, plot_history, "rail_acceleration_vertical_left_A", None, None)
    curves = _curves(fig)
    baseline = curves.pop("intact (baseline)")
    (defect,) = curves.values()
    assert baseline.get_zorder() > defect.get_zorder() and baseline.get_linewidth() < defect.get_linewidth()
    assert defect.get_alpha() < 1  # the baseline shows through where they overlap
    title = fig.axes[0].get_title()
    assert "Rail vertical acceleration, left rail at A (m/s²)" in title and "A at x = 6 m" in title
    assert "at 100 m/s" in title or "at 80 m/s" in title


def test_positions_of_the_points_relative_to_the_bridge() -> None:
    from service.plots import positions_text
    from solver import Model

    model = Model().model_dump(mode="json")
    assert positions_text(model, "rail_acceleration_vertical_left_B") == "B at x = 28 m (on the bridge 12–44 m)"
    assert positions_text(model, "bridge_acceleration_vertical_span1") == "span 1 mid-span at x = 28 m"
    both = positions_text(model, "wheel_rail_force_vertical_left")
    assert both.startswith("A at x = 6 m (subgrade, 6 m before the bridge") and "B at x = 28 m" in both


# Each snippet runs in a fresh interpreter, then reports whether matplotlib was loaded: the API and the command line
# start without it (service/plot_kinds.py); service/plots.py loads it only to draw a figure.
_STARTS = {
    "the API module": "import service.api.app",
    "the API built by its factory, with its OpenAPI document": (
        "from service.api.app import create_app\n"
        "from service.config import Settings\n"
        "create_app(Settings(database_url='sqlite://', executor='local')).openapi()"
    ),
    "the command line and its help ('ttbi --help', 'ttbi plot --help', 'ttbi en1991 --help')": (
        "import service.cli\n"
        "for args in (['--help'], ['plot', '--help'], ['en1991', '--help']):\n"
        "    try:\n"
        "        service.cli.app(args)\n"
        "    except SystemExit as done:\n"
        "        assert done.code == 0, (args, done.code)"
    ),
    "the figure module": "import service.plots",
}
_LOADED = "\nimport sys\nprint('matplotlib' in sys.modules)"


def _loads_matplotlib(code: str) -> bool:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TTBI_", "PROMETHEUS_"))}
    done = subprocess.run([sys.executable, "-c", code + _LOADED], capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip().splitlines()[-1] == "True"


@pytest.mark.parametrize("start", list(_STARTS))
def test_api_and_cli_start_without_matplotlib(start: str) -> None:
    assert not _loads_matplotlib(_STARTS[start]), f"{start} imports matplotlib"


def test_drawing_a_figure_loads_matplotlib() -> None:
    # The check above sees matplotlib when it is loaded: drawing a figure does load it.
    assert _loads_matplotlib("from service.plots import _new_figure\n_new_figure()")
