"""The estimators of sampled studies against closed forms: a linear response of a normal parameter (mean, standard
deviation, percentiles, exceedance, characteristic value), the Ishigami function's Sobol' indices and a linear
function's Morris effects, each through the path a study's metrics take (expand, then grid_statistics on the cases'
params and values); the intervals' coverage; EN 1990's k_n."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from service.sampling import SAMPLE_LABEL, Sampling, unit_design
from service.statistics import (
    BOOTSTRAP_MAX_VALUES,
    MorrisScreening,
    SobolIndices,
    characteristic_factor,
    exceedance,
    grid_statistics,
    interval_kind,
    large_sample_intervals,
    percentile_intervals,
    sobol_indices,
    standard_thresholds,
    summarize,
)
from service.study import StudyDefinition, expand, spec_key

MASS = "train.vehicle.car_body_mass"
MEAN, STD = 40e3, 2e3
SPEED = "train.speed"
STIFFNESS = "contact.vertical_stiffness"
DAMPING = "bridge.damping_ratio"
RANGES = {SPEED: (20.0, 80.0), STIFFNESS: (1e8, 2e8), DAMPING: (0.01, 0.05)}


def _value(model: dict, path: str) -> float:
    node = model
    for key in path.split("."):
        node = node[key]
    return node


def _linear_peak(model: dict) -> float:
    """A response linear in the car body mass whose slope depends on the speed (a grid axis): b = speed / 10."""
    return 1000.0 + model["train"]["speed"] / 10.0 * model["train"]["vehicle"]["car_body_mass"]


def test_a_linear_response_of_a_normal_parameter_has_its_closed_form_statistics() -> None:
    n = 1000
    definition = StudyDefinition.model_validate(
        {
            "name": "linear",
            "axes": {SPEED: [20, 40]},
            "sampling": {
                "samples": n,
                "seed": 5,
                "distributions": {MASS: {"distribution": "normal", "mean": MEAN, "std": STD}},
            },
        }
    )
    specs = expand(definition, max_cases=2 * n, max_steps=10**9)
    slope = {"20": 2.0, "40": 4.0}
    thresholds = {speed: 1000.0 + b * (MEAN + STD * stats.norm.ppf(0.9)) for speed, b in slope.items()}
    for speed, b in slope.items():
        cases = [(s.params, _linear_peak(s.model)) for s in specs if s.params[SPEED] == speed]
        (point,) = grid_statistics(
            definition.sampling, cases, thresholds=[(thresholds[speed], "P = 0.1")], percentiles=(5, 50, 95, 99)
        )
        assert point.grid_point == {SPEED: speed} and point.missing == 0
        summary = point.summary
        mean, std = 1000.0 + b * MEAN, b * STD  # the closed form of Y = 1000 + b·X, X ~ N(40 t, 2 t)
        assert summary.samples == n
        assert summary.mean.low <= mean <= summary.mean.high and summary.mean.value == pytest.approx(mean, abs=1e-3 * std)
        assert summary.std.low <= std <= summary.std.high and summary.std.value == pytest.approx(std, rel=0.01)
        for name, p in (("5", 0.05), ("50", 0.5), ("95", 0.95), ("99", 0.99)):
            exact = mean + std * stats.norm.ppf(p)
            estimate = summary.percentiles[name]
            assert estimate.low <= exact <= estimate.high, name
            assert estimate.value == pytest.approx(exact, abs=0.03 * std), name
        # EN 1990 D7.2 with n = 1000: m + k_n·s, k_n → z_0.95 = 1.645 as n grows.
        assert summary.characteristic.value == pytest.approx(mean + 1.6449 * std, abs=0.02 * std)
        assert summary.characteristic.low <= mean + characteristic_factor(n) * std <= summary.characteristic.high
        (above,) = point.exceedances
        assert (above.samples, above.source) == (n, "P = 0.1")
        assert abs(above.probability.value - 0.1) <= 1.5 / n  # one Latin hypercube stratum from the exact 0.1
        assert above.probability.low <= 0.1 <= above.probability.high


def test_the_amplification_of_twins_is_the_ratio_of_the_same_sample() -> None:
    """Factors pair each defect case with its twin: a defect that scales the intact peak by g(X) = 1 + 0.05·z (z the
    standardised mass) gives factors with mean 1 and standard deviation 0.05, whatever the intact peak does."""
    n = 400
    definition = StudyDefinition.model_validate(
        {
            "name": "factors",
            "axes": {"unsupported_sleepers": {"intact": [], "A1": [{"x": 6.0}]}},
            "sampling": {
                "samples": n,
                "seed": 9,
                "distributions": {MASS: {"distribution": "normal", "mean": MEAN, "std": STD}},
            },
        }
    )
    specs = expand(definition, max_cases=2 * n, max_steps=10**9)

    def peak(spec) -> float:
        mass = _value(spec.model, MASS)
        intact = (mass / MEAN) ** 3  # any intact response
        return intact if spec.is_baseline else intact * (1 + 0.05 * (mass - MEAN) / STD)

    by_key = {spec_key(s): s for s in specs}
    factors = [(s.params, peak(s) / peak(by_key[s.baseline_key])) for s in specs if not s.is_baseline]
    (point,) = grid_statistics(definition.sampling, factors, thresholds=[(1.1, "user")])
    assert point.grid_point == {"unsupported_sleepers": "A1"}
    assert point.summary.mean.value == pytest.approx(1.0, abs=1e-4)
    assert point.summary.std.value == pytest.approx(0.05, rel=0.02)
    assert point.exceedances[0].probability.value == pytest.approx(stats.norm.sf(2.0), abs=1.5 / n)


def _ishigami(model: dict) -> float:
    """Ishigami's function (a = 7, b = 0.1) of the three sampled fields, each carried linearly onto [−π, π]."""
    x = [-math.pi + 2 * math.pi * (_value(model, path) - low) / (high - low) for path, (low, high) in RANGES.items()]
    return math.sin(x[0]) + 7 * math.sin(x[1]) ** 2 + 0.1 * x[2] ** 4 * math.sin(x[0])


def _ishigami_indices() -> tuple[list[float], list[float], float]:
    """Analytic S1, ST and S13 of the Ishigami function (a = 7, b = 0.1)."""
    a, b = 7.0, 0.1
    v1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = 8 * b**2 * math.pi**8 / 225
    total = v1 + v2 + v13
    return [v1 / total, v2 / total, 0.0], [(v1 + v13) / total, v2 / total, v13 / total], v13 / total


def _uniform_sampling(samples: int, analysis: str, **options) -> dict:
    return {
        "samples": samples,
        "analysis": analysis,
        "seed": 0,
        **options,
        "distributions": {
            path: {"distribution": "uniform", "low": low, "high": high} for path, (low, high) in RANGES.items()
        },
    }


def test_sobol_indices_of_the_ishigami_function_through_a_study() -> None:
    definition = StudyDefinition.model_validate({"name": "ishigami", "sampling": _uniform_sampling(1024, "sobol")})
    specs = expand(definition, max_cases=1024 * 5, max_steps=10**9)
    (point,) = grid_statistics(definition.sampling, [(s.params, _ishigami(s.model)) for s in specs])
    indices = point.sensitivity
    assert isinstance(indices, SobolIndices) and indices.base_samples == 1024 and point.missing == 0
    first, total, _ = _ishigami_indices()
    assert [round(v, 4) for v in first + total] == [0.3139, 0.4424, 0.0, 0.5576, 0.4424, 0.2437]
    for path, s1, st in zip(RANGES, first, total, strict=True):
        for estimate, exact in ((indices.first_order[path], s1), (indices.total[path], st)):
            assert estimate.low <= exact <= estimate.high, path
            assert estimate.value == pytest.approx(exact, abs=0.03), path
    # The Saltelli design's A and B rows are samples of the distributions: the mean of the function is a/2 = 3.5.
    assert point.summary.samples == 2 * 1024
    assert point.summary.mean.low <= 3.5 <= point.summary.mean.high


def test_sobol_intervals_are_the_same_for_the_same_values_and_seed() -> None:
    y = np.random.default_rng(0).normal(size=32 * 4)
    runs = [sobol_indices(["a", "b"], y, seed=seed) for seed in (0, 0, 1)]
    assert runs[0] == runs[1] and runs[0].first_order["a"].low != runs[2].first_order["a"].low


def test_second_order_indices_of_the_ishigami_function() -> None:
    sampling = Sampling.model_validate(_uniform_sampling(1024, "sobol", second_order=True))
    unit = unit_design(sampling)
    x = -math.pi + 2 * math.pi * unit
    y = np.sin(x[:, 0]) + 7 * np.sin(x[:, 1]) ** 2 + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0])
    indices = sobol_indices(list(RANGES), y, second_order=True)
    _, _, s13 = _ishigami_indices()
    pairs = indices.second_order
    for estimate, exact in ((pairs[SPEED][DAMPING], s13), (pairs[SPEED][STIFFNESS], 0.0), (pairs[STIFFNESS][DAMPING], 0.0)):
        assert estimate.low <= exact <= estimate.high and estimate.value == pytest.approx(exact, abs=0.05)


def test_morris_effects_of_a_linear_function_through_a_study_are_its_slopes_times_the_ranges() -> None:
    slopes = {SPEED: 0.5, STIFFNESS: -3e-8, DAMPING: 100.0}
    definition = StudyDefinition.model_validate({"name": "morris", "sampling": _uniform_sampling(10, "morris")})
    specs = expand(definition, max_cases=40, max_steps=10**9)
    cases = [(s.params, sum(b * _value(s.model, p) for p, b in slopes.items())) for s in specs]
    (point,) = grid_statistics(definition.sampling, cases)
    screening = point.sensitivity
    assert isinstance(screening, MorrisScreening) and screening.trajectories == 10
    for path, b in slopes.items():
        low, high = RANGES[path]
        effect = b * (high - low)  # per unit of probability: the whole range of a uniform distribution
        assert screening.mu[path] == pytest.approx(effect, rel=1e-9)
        assert screening.mu_star[path].value == pytest.approx(abs(effect), rel=1e-9)
        assert screening.sigma[path] == pytest.approx(0.0, abs=1e-9 * abs(effect))
    assert point.summary is None and "level grid" in point.notes[0]


def test_rows_without_a_value_leave_their_block_out() -> None:
    definition = StudyDefinition.model_validate(
        {
            "name": "gaps",
            "axes": {SPEED: [20, 40]},
            "sampling": _uniform_sampling(8, "sobol")
            | {
                "distributions": {
                    STIFFNESS: {"distribution": "uniform", "low": 1e8, "high": 2e8},
                    DAMPING: {"distribution": "uniform", "low": 0.01, "high": 0.05},
                }
            },
        }
    )
    specs = expand(definition, max_cases=100, max_steps=10**9)

    def value(spec) -> float | None:
        if spec.params[SPEED] == "40" and spec.params[SAMPLE_LABEL] in ("5", "6"):  # both in base sample 1 (rows 4..7)
            return None
        return _value(spec.model, STIFFNESS) * 1e-8 + 10 * _value(spec.model, DAMPING)

    points = {p.grid_point[SPEED]: p for p in grid_statistics(definition.sampling, [(s.params, value(s)) for s in specs])}
    assert (points["20"].missing, points["20"].sensitivity.base_samples) == (0, 8)
    assert (points["40"].missing, points["40"].sensitivity.base_samples) == (2, 7)
    assert points["40"].summary.samples == 2 * 8  # the A and B rows (0, 3, 4, 7, ...): rows 5, 6 are AB rows
    with pytest.raises(ValueError, match="is not a sample of this design"):
        grid_statistics(definition.sampling, [({SPEED: "20", SAMPLE_LABEL: "40"}, 1.0)])


def test_bootstrap_intervals_cover_the_mean_and_median_as_often_as_they_say() -> None:
    rng = np.random.default_rng(2024)
    trials, n = 200, 40
    covered = {"mean": 0, "std": 0, "50": 0}
    for trial in range(trials):
        summary = summarize(rng.normal(10.0, 2.0, n), percentiles=(50,), resamples=1000, seed=trial)
        covered["mean"] += summary.mean.low <= 10.0 <= summary.mean.high
        covered["std"] += summary.std.low <= 2.0 <= summary.std.high
        covered["50"] += summary.percentiles["50"].low <= 10.0 <= summary.percentiles["50"].high
    for name, count in covered.items():
        assert 0.88 <= count / trials <= 0.99, (name, count)


def test_percentile_intervals_are_the_order_statistics_of_scipys_quantile_test() -> None:
    """The distribution-free interval of a percentile: [x_(l), x_(u)] as scipy.stats.quantile_test gives it, with no
    end where the samples cannot bound the percentile at that confidence (the 95th percentile of fewer than 72)."""
    rng = np.random.default_rng(7)
    for n in (5, 20, 71, 72, 500):
        x = rng.normal(size=n)
        found = percentile_intervals(x, (5, 50, 95))
        for (low, high), p in zip(found, (0.05, 0.5, 0.95), strict=True):
            expected = stats.quantile_test(x, q=0, p=p).confidence_interval(0.95)
            for end, reference in ((low, expected.low), (high, expected.high)):
                assert (end is None and math.isnan(reference)) or end == reference, (n, p)
        assert (found[2][1] is None) == (n < 72), n
    single = summarize([2.5], percentiles=(50,))
    assert (single.percentiles["50"].value, single.percentiles["50"].low, single.percentiles["50"].high) == (2.5, None, None)


@pytest.mark.parametrize("distribution", ["normal", "lognormal"])
def test_large_sample_intervals_cover_as_often_as_they_say(distribution: str) -> None:
    rng = np.random.default_rng(11)
    trials, n = 400, 300
    sigma = 0.5  # of the lognormal's logarithm
    if distribution == "normal":
        mean, std = 10.0, 2.0
    else:
        mean = math.exp(sigma**2 / 2)
        std = mean * math.sqrt(math.expm1(sigma**2))
    characteristic = mean + characteristic_factor(n) * std
    covered = np.zeros(3)
    for _ in range(trials):
        x = rng.normal(mean, std, n) if distribution == "normal" else rng.lognormal(0.0, sigma, n)
        low, high = large_sample_intervals(x)
        covered += (low <= [mean, std, characteristic]) & ([mean, std, characteristic] <= high)
    # The standard deviation of a skewed response is covered a little less often (the BCa bootstrap's does too:
    # about 0.9 for this lognormal at n = 300).
    for name, count in zip(("mean", "std", "characteristic"), covered, strict=True):
        assert 0.88 <= count / trials <= 0.99, (distribution, name, count)


def test_many_values_get_large_sample_intervals_and_few_the_bootstrap() -> None:
    """Every grid point of a call gets the same kind of interval: the bootstrap while the call has at most
    BOOTSTRAP_MAX_VALUES values, the large-sample intervals beyond; both near each other for a normal response."""
    n = 1200
    definition = StudyDefinition.model_validate(
        {
            "name": "kinds",
            "axes": {SPEED: [20, 40]},
            "sampling": {"samples": n, "distributions": {MASS: {"distribution": "normal", "mean": MEAN, "std": STD}}},
        }
    )
    specs = expand(definition, max_cases=2 * n, max_steps=10**9)
    cases = [(s.params, _linear_peak(s.model)) for s in specs]
    assert interval_kind([n, n]) == "large_sample" and interval_kind([n]) == "bootstrap"
    assert interval_kind([1] * 10_000) == "bootstrap"  # a single value has no interval to compute
    assert interval_kind([2] * (BOOTSTRAP_MAX_VALUES // 20 + 1)) == "large_sample"  # each grid point costs 20 at least
    both = grid_statistics(definition.sampling, cases)
    assert {p.summary.interval_method for p in both} == {"large-sample"}
    (alone,) = grid_statistics(definition.sampling, [c for c in cases if c[0][SPEED] == "40"])
    assert alone.summary.interval_method == "BCa"
    large = next(p for p in both if p.grid_point[SPEED] == "40").summary
    assert large.mean.value == pytest.approx(alone.summary.mean.value, rel=1e-12)
    for name in ("mean", "std", "characteristic"):
        a, b = getattr(large, name), getattr(alone.summary, name)
        width = b.high - b.low
        assert abs(a.low - b.low) < 0.1 * width and abs(a.high - b.high) < 0.1 * width, name
    assert large.percentiles == alone.summary.percentiles  # order statistics either way


def test_binomial_intervals_have_their_coverage() -> None:
    """Coverage computed exactly from the binomial distribution: Clopper–Pearson never covers less than 95 %, the
    Wilson interval 95 % on average over p."""
    n = 60
    counts = np.arange(n + 1)
    intervals = {
        method: [exceedance(np.r_[np.ones(k), np.zeros(n - k)], 0.5, method=method).probability for k in counts]
        for method in ("wilson", "clopper_pearson")
    }
    coverage = {method: [] for method in intervals}
    for p in np.linspace(0.02, 0.98, 49):
        weights = stats.binom.pmf(counts, n, p)
        for method, found in intervals.items():
            coverage[method].append(sum(w for w, e in zip(weights, found, strict=True) if e.low <= p <= e.high))
    assert min(coverage["clopper_pearson"]) >= 0.95 - 1e-12
    assert np.mean(coverage["wilson"]) == pytest.approx(0.95, abs=0.01)
    none = exceedance([1.0, 2.0, 3.0], 3.0)
    assert (none.exceeding, none.probability.value, none.probability.low) == (0, 0.0, 0.0)
    assert none.probability.high == pytest.approx(0.5615, abs=1e-4)  # Wilson: z²/(n + z²) at k = 0, n = 3


def test_the_characteristic_factor_is_en1990_table_d1() -> None:
    # EN 1990 Table D1, 5 % fractile, V_X unknown, as printed (two decimals; D7.2's formula t_{p, n−1}·√(1 + 1/n)
    # is up to 0.012 above the printed value, at n = 8 and n = 20: 2.010 and 1.772).
    table = {3: 3.37, 4: 2.63, 5: 2.33, 6: 2.18, 8: 2.00, 10: 1.92, 20: 1.76, 30: 1.73, 10**7: 1.64}
    for n, k_n in table.items():
        assert k_n - 0.005 <= -characteristic_factor(n, 0.05) <= k_n + 0.015, n
        assert characteristic_factor(n, 0.95) == pytest.approx(-characteristic_factor(n, 0.05))
    assert -characteristic_factor(20, 0.05) == pytest.approx(stats.t.ppf(0.95, 19) * math.sqrt(1.05), rel=1e-12)
    with pytest.raises(ValueError, match="at least 2 samples"):
        characteristic_factor(1)


def test_constant_values_have_intervals_of_no_width_and_one_value_has_none() -> None:
    constant = summarize([2.5] * 10)
    assert (constant.mean.value, constant.mean.low, constant.mean.high) == (2.5, 2.5, 2.5)
    assert (constant.std.value, constant.std.low, constant.std.high) == (0.0, 0.0, 0.0)
    single = summarize([2.5])
    assert (single.samples, single.mean.value, single.mean.low, single.mean.high) == (1, 2.5, None, None)


def test_the_standards_thresholds_by_metric() -> None:
    assert standard_thresholds("bridge_deck_acceleration_en_span2", "ballasted")[0][0] == 3.5
    assert standard_thresholds("bridge_deck_acceleration_en_span1", "direct_fastening")[0][0] == 5.0
    assert standard_thresholds("wheel_unloading_ratio")[0][0] == 0.6
    assert standard_thresholds("derailment_coefficient")[0][0] == 0.8
    assert standard_thresholds("bridge_deck_acceleration_utilisation")[0][0] == 1.0
    assert standard_thresholds("rail_acceleration_vertical_left_A") == []


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: summarize([1.0, 2.0], percentiles=(101,)), "percentiles are between 0 and 100, got 101"),
        (lambda: summarize([1.0, 2.0], confidence=1.0), "confidence must be between 0 and 1"),
        (lambda: summarize([1.0, math.nan]), "every value must be a finite number"),
        (lambda: summarize([]), "no values"),
        (lambda: summarize([1.0, 2.0], intervals="jackknife"), "allowed: bootstrap, large_sample"),
        (lambda: large_sample_intervals([1.0]), "at least 2 samples"),
        (lambda: exceedance([1.0], 0.5, method="normal"), "allowed: wilson, clopper_pearson"),
        (lambda: sobol_indices(["a", "b"], np.ones(7)), "multiple of 4 rows, got 7"),
        (lambda: sobol_indices(["a", "b"], np.ones(8)), "do not vary"),
    ],
)
def test_invalid_input_is_refused_saying_what_is_allowed(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()
