"""The sensitivity analysis on ttbi itself, against a physics expectation stated before it was run.

A single moving force crosses a simply supported 25 m girder (examples/moving_force.yaml) at 30 m/s, well below
its first resonance (speed parameter v/(2·f1·L) ≈ 0.2), so the mid-span deflection is close to the static
P·L³/(48·E·I) times a dynamic factor near 1. With Young's modulus and the mass per length each uniform within ±20 %
and the damping ratio uniform in 1–3 %, the expectation written down first was: the deflection's variance comes from
E·I (total Sobol' index above 0.8), the mass moves it only through the small dynamic part (total index below 0.15),
and the damping, over one crossing far from resonance, hardly at all (below 0.02). Measured with 32 base samples:
0.97, 0.050, 0.002 (16 base samples gave 0.74 for E: too few for a total index). Each case takes about 0.1 s.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from service.statistics import grid_statistics
from service.study import StudyDefinition, expand
from service.yamlload import load_yaml
from solver import Model, simulate

ROOT = Path(__file__).resolve().parents[1]
E, MASS, DAMPING = "bridge.youngs_modulus", "bridge.mass_per_length", "bridge.damping_ratio"
METRIC = "bridge_displacement_vertical_span1"


@pytest.mark.slow
def test_the_girders_stiffness_drives_its_deflection() -> None:
    base = load_yaml((ROOT / "examples" / "moving_force.yaml").read_text())
    base["train"]["speed"] = 30.0
    e0, m0 = base["bridge"]["youngs_modulus"], base["bridge"]["mass_per_length"]
    definition = StudyDefinition.model_validate({
        "name": "girder-sensitivity",
        "base": base,
        "baseline": "none",
        "sampling": {
            "samples": 32,
            "analysis": "sobol",
            "distributions": {
                E: {"distribution": "uniform", "low": 0.8 * e0, "high": 1.2 * e0},
                MASS: {"distribution": "uniform", "low": 0.8 * m0, "high": 1.2 * m0},
                DAMPING: {"distribution": "uniform", "low": 0.01, "high": 0.03},
            },
        },
    })
    specs = expand(definition, max_cases=1000, max_steps=10**9)
    assert len(specs) == 32 * (3 + 2)
    cases = [(spec.params, simulate(Model.model_validate(spec.model)).peaks[METRIC]) for spec in specs]
    (point,) = grid_statistics(definition.sampling, cases, describe=False)
    total = {field: estimate.value for field, estimate in point.sensitivity.total.items()}
    assert total[E] > 0.8 and total[MASS] < 0.15 and total[DAMPING] < 0.02, total
    assert point.sensitivity.first_order[E].value > 0.7  # nearly additive: E alone explains most of it
    # The deflection itself follows 1/E: the stiffest sample deflects least.
    stiffest = max(cases, key=lambda case: float(case[0][E]))
    softest = min(cases, key=lambda case: float(case[0][E]))
    assert stiffest[1] < softest[1]
