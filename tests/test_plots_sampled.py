"""Figures of sampled studies: histogram and CDF with the limit, the percentile band against speed, Sobol' and Morris
bars render as PNG and SVG from the API and `ttbi plot`; refusals name the parameter; the speed, sleepers and heat
map figures of a sampled study draw the mean over the samples (and the speed figure its band), never a line per
sample, and take no sampled label as an axis."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.config import Settings
from service.db.models import Study
from service.db.session import session_scope
from service.plots import plot_heatmap, plot_histogram, plot_percentiles, plot_sleepers, plot_speed
from service.study import StudyDefinition, expand

from .sampled import DECK, DEFECT_FACTOR, SAMPLED_STUDY, deck_peak, store_sampled_study
from .test_api_statistics import MORRIS, _morris_peaks
from .test_cli_stats import SOBOL, _sobol_peaks
from .test_service_api import NoExecutor

ROOT = Path(__file__).resolve().parents[1]
PNG, SVG = b"\x89PNG\r\n\x1a\n", b"<?xml"


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> tuple[str, dict[str, str]]:
    directory = tmp_path_factory.mktemp("sampled-plots")
    url = f"sqlite:///{directory / 'ttbi.db'}"
    one_speed = {**SAMPLED_STUDY, "name": "one-speed", "axes": {**SAMPLED_STUDY["axes"], "train.speed": [50]}}
    ids = {
        "sampled": store_sampled_study(url),
        "sobol": store_sampled_study(url, SOBOL, _sobol_peaks),
        "morris": store_sampled_study(url, MORRIS, _morris_peaks),
        "one_speed": store_sampled_study(url, one_speed),
    }
    return url, ids


@pytest.fixture(scope="module")
def client(store):
    url, ids = store
    with TestClient(create_app(Settings(database_url=url, executor="local"), NoExecutor())) as c:
        c.ids = ids
        yield c


@pytest.mark.parametrize(
    ("study", "kind", "params"),
    [
        ("sampled", "histogram", {"threshold": "4.5"}),
        ("sampled", "histogram", {"of": "amplification", "speed": "40"}),
        ("sampled", "percentiles", {"percentiles": "10,50,90", "threshold": "4.5"}),
        ("sampled", "speed", {}),
        ("sampled", "sleepers", {}),
        ("sampled", "heatmap", {}),
        ("sobol", "sobol", {}),
        ("morris", "morris", {"of": "peak"}),
    ],
)
def test_sampled_figures_render_as_png_and_svg(client, study, kind, params) -> None:
    for fmt, magic in (("png", PNG), ("svg", SVG)):
        r = client.get(f"/api/v1/studies/{client.ids[study]}/plots/{kind}", params={"metric": DECK, "format": fmt, **params})
        assert r.status_code == 200, r.text
        assert r.content.startswith(magic) and len(r.content) > 5000, (kind, fmt)


@pytest.mark.parametrize(
    ("study", "kind", "params", "field", "says"),
    [
        ("morris", "sobol", {}, "kind", "drawn for morris: kind morris"),
        ("sobol", "morris", {}, "kind", "drawn for sobol: kind sobol"),
        ("sampled", "sobol", {}, "study_id", "sampling.analysis: none"),
        ("morris", "histogram", {}, "study_id", "level grid"),
        ("one_speed", "percentiles", {}, "kind", "one speed"),
        ("sampled", "histogram", {"speed": "99"}, "speed", "no grid point at 99 m/s; the study has 40, 60"),
        ("sampled", "heatmap", {"x_axis": "sample"}, "x_axis", "'sample' is sampled, not an axis"),
        ("sampled", "percentiles", {"percentiles": "5,500"}, "percentiles", "outside 0..100"),
        ("sampled", "histogram", {"metric": "wheel_force"}, "metric", "unknown metric 'wheel_force'"),
    ],
)
def test_figures_that_cannot_be_drawn_are_422_naming_the_parameter(client, study, kind, params, field, says) -> None:
    r = client.get(f"/api/v1/studies/{client.ids[study]}/plots/{kind}", params={"metric": DECK, **params})
    assert r.status_code == 422, r.text
    (error,) = r.json()["errors"]
    assert error["field"] == field and says in error["message"], error


def _expected() -> dict[tuple[str, str], np.ndarray]:
    found: dict[tuple[str, str], list[float]] = {}
    for spec in expand(StudyDefinition.model_validate(SAMPLED_STUDY), 10**5, 10**9):
        found.setdefault((spec.params["unsupported_sleepers"], spec.params["train.speed"]), []).append(deck_peak(spec.model))
    return {key: np.array(values) for key, values in found.items()}


def test_speed_sleepers_and_heatmap_draw_the_mean_over_the_samples(store) -> None:
    url, ids = store
    expected = _expected()
    with session_scope(url) as session:
        study = session.get(Study, ids["sampled"])
        speed = plot_speed(session, study, DECK).axes[0]
        sleepers = plot_sleepers(session, study, DECK, 60.0).axes[0]
        heatmap = plot_heatmap(session, study, DECK, "train.speed", "unsupported_sleepers").axes[0]
        histogram = plot_histogram(session, study, DECK, "peak", 4.5, None)
    lines = {line.get_label(): line for line in speed.get_lines()}
    assert set(lines) == {"intact (baseline)", "A1"}  # two lines, not one per sample
    for label, defect in (("intact (baseline)", "intact"), ("A1", "A1")):
        means = [expected[(defect, s)].mean() for s in ("40", "60")]
        assert np.allclose(lines[label].get_ydata(), means, rtol=1e-12)
    assert len(speed.collections) == 2  # the 5–95 % band of each line
    band = speed.collections[1].get_paths()[0].vertices[:, 1]  # A1's band, drawn after the baseline's
    assert band.max() == pytest.approx(np.percentile(expected[("A1", "60")], 95), rel=1e-12)
    assert "mean peak over the samples" in speed.get_title()
    baseline = next(line for line in sleepers.get_lines() if line.get_label() == "intact (baseline)")
    assert baseline.get_ydata()[0] == pytest.approx(expected[("intact", "60")].mean(), rel=1e-12)
    cells = heatmap.get_images()[0].get_array()
    assert cells.shape == (1, 2) and np.allclose(cells, DEFECT_FACTOR, rtol=1e-12)
    assert "mean amplification over the samples" in heatmap.get_title()
    hist_ax, cdf_ax = histogram.axes
    assert {line.get_label().split(":")[0] for line in hist_ax.get_lines()} == {
        "EN 1990 A2.4.4.2.1 deck acceleration limit (direct_fastening deck)",
        "given threshold",
    }
    steps = {line.get_label(): line for line in cdf_ax.get_lines()}
    assert np.array_equal(steps["A1"].get_xdata(), np.sort(expected[("A1", "60")]))  # the highest speed's samples


def test_the_percentile_band_has_the_probability_of_exceeding_each_threshold_beside_it(store) -> None:
    url, ids = store
    expected = _expected()
    with session_scope(url) as session:
        figure = plot_percentiles(session, session.get(Study, ids["sampled"]), DECK, "peak", 4.5, None)
    band, side = figure.axes
    assert side.get_ylabel() == "Probability of exceeding (-)"
    containers = {c.get_label(): c for c in side.containers}  # errorbar: one per grid point and threshold
    assert set(containers) == {"intact", "A1", "intact (given threshold)", "A1 (given threshold)"}
    for label, defect in (("A1", "A1"), ("A1 (given threshold)", "A1")):
        limit = 4.5 if "given" in label else 5.0  # the direct-fastening deck's 5 m/s², then the given 4.5
        shares = [float(np.mean(expected[(defect, s)] > limit)) for s in ("40", "60")]
        assert np.allclose(containers[label].lines[0].get_ydata(), shares, rtol=1e-12), label
    notes = {t.get_text() for t in side.texts}
    count = int(np.sum(expected[("A1", "60")] > 4.5))
    assert f"{count}/{expected[('A1', '60')].size}" in notes  # exceeding/samples at each point


def test_ttbi_plot_draws_a_sampled_figure_on_the_local_store(store, tmp_path: Path) -> None:
    url, ids = store
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TTBI_")}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "plot",
            ids["sampled"],
            "histogram",
            "--metric",
            DECK,
            "--threshold",
            "4.5",
            "-o",
            "hist.svg",
            "--database",
            url.removeprefix("sqlite:///"),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**environment, "PYTHONPATH": str(ROOT)},
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "hist.svg").read_bytes().startswith(SVG)
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "plot",
            ids["sampled"],
            "percentiles",
            "--metric",
            DECK,
            "--of",
            "factor",
            "--database",
            url.removeprefix("sqlite:///"),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**environment, "PYTHONPATH": str(ROOT)},
    )
    assert bad.returncode == 2 and "--of: 'factor' is not allowed" in bad.stderr
