"""The CSV files of a study, one builder each, used by the command line and the API alike: the same query gives the
same bytes from `ttbi ... --csv` and from the API's format=csv.

Every cell goes through service/csvsafe.py (no cell a spreadsheet runs as a formula); lines end in "\\n"; headers
carry SI units ('peak [m/s²]'); numbers are written as Python writes them (repr), so nothing is rounded.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from typing import Any

from . import csvsafe


def si_unit(metric: str) -> str:
    """The SI unit of a metric (solver/registry.py), '-' for a name the registry does not know."""
    from solver.registry import UnknownMetricError, describe  # imported only by the exports that need it

    try:
        return describe(metric).unit
    except UnknownMetricError:
        return "-"


def si_header(metric: str) -> str:
    """CSV column of a metric: its name and SI unit, e.g. 'rail_acceleration_vertical_left_A [m/s²]'."""
    return f"{metric} [{si_unit(metric)}]"


def csv_text(header: list[str], rows: Iterable[Iterable[Any]]) -> str:
    buffer = io.StringIO()
    writer = csvsafe.writer(buffer, lineterminator="\n")  # no cell a spreadsheet runs as a formula
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def axes_of(rows: list[dict]) -> list[str]:
    """The study axes of a table's rows (their params), sorted: one column each."""
    return sorted({k for r in rows for k in r["params"]})


def warnings_text(warnings: list[dict] | None) -> str:
    return "; ".join(w.get("message", "") for w in warnings or [])


def amplification_csv(rows: list[dict], metric: str) -> str:
    """Amplification factors of one metric: defect case, its baseline, the axes, both peaks, the factor and the
    warnings of the pair (rows of service.db.queries.amplification, or the same rows read back from the API)."""
    axes = axes_of(rows)
    unit = f"[{si_unit(metric)}]"
    return csv_text(["case_id", "baseline_case_id", *axes, "metric", f"peak {unit}", f"baseline_peak {unit}",
                     "amplification [-]", "warnings"],
                    [[r["case_id"], r["baseline_case_id"], *(r["params"].get(a, "") for a in axes), metric, r["peak"],
                      r["baseline_peak"], r["amplification"], warnings_text(r.get("warnings"))] for r in rows])


def cases_csv(items: list[dict]) -> str:
    """The cases of a study: state, axes, speed, defect, baseline, wall time and error."""
    axes = axes_of(items)
    return csv_text(["case_id", "state", *axes, "speed [m/s]", "defect", "is_baseline", "baseline_case_id",
                     "wall_time [s]", "error"],
                    [[c["id"], c["state"], *(c["params"].get(a, "") for a in axes), c["speed"], c["defect"],
                      c["is_baseline"], c["baseline_case_id"], c["wall_time"], c["error"]] for c in items])


def peaks_csv(items: list[dict], peaks: dict[str, dict[str, float]], metrics: list[str]) -> str:
    """Every case of a study with its axes and the peaks of `metrics` (case id -> metric -> SI value)."""
    axes = axes_of(items)
    return csv_text(["case_id", "state", *axes, "speed [m/s]", "defect", "baseline_case_id", "wall_time [s]",
                     *(si_header(m) for m in metrics)],
                    [[c["id"], c["state"], *(c["params"].get(a, "") for a in axes), c["speed"], c["defect"],
                      c["baseline_case_id"], c["wall_time"], *(peaks.get(c["id"], {}).get(m) for m in metrics)]
                     for c in items])


def _grid_axes(items: list[dict]) -> list[str]:
    return sorted({k for item in items for k in item["grid_point"]})


def _estimate_cells(estimate: dict | None) -> list:
    return [None, None, None] if estimate is None else [estimate["value"], estimate["low"], estimate["high"]]


def statistics_csv(body: dict) -> str:
    """The statistics of a sampled study (service/study_statistics.py: study_statistics, or the same body read back
    from the API): one row per grid point with its axes, speed, counts, each estimate with its interval ends, and
    per threshold its value, source, count and probability."""
    items = body["items"]
    axes = _grid_axes(items)
    unit = f"[{body['unit']}]"
    names = [("mean", "mean"), ("std", "std")] + [(f"p{q:g}", None) for q in body["percentiles"]]
    names.append(("characteristic", "characteristic"))
    thresholds = max((len(item["exceedances"]) for item in items), default=0)
    header = [*axes, "speed [m/s]", "samples", "missing"]
    for name, _ in names:
        header += [f"{name} {unit}", f"{name} low {unit}", f"{name} high {unit}"]
    for i in range(1, thresholds + 1):
        header += [f"threshold {i} {unit}", f"threshold {i} source", f"exceeding {i}", f"P(> threshold {i}) [-]",
                   f"P(> threshold {i}) low [-]", f"P(> threshold {i}) high [-]"]
    header += ["interval_method", "notes"]
    rows = []
    for item in items:
        summary = item["summary"] or {}
        row = [*(item["grid_point"].get(a, "") for a in axes), item["speed"], item["samples"], item["missing"]]
        for name, key in names:
            estimate = summary.get(key) if key else (summary.get("percentiles") or {}).get(name[1:])
            row += _estimate_cells(estimate)
        for i in range(thresholds):
            found = item["exceedances"][i] if i < len(item["exceedances"]) else None
            row += ([found["threshold"], found["source"], found["exceeding"], *_estimate_cells(found["probability"])]
                    if found else [None] * 6)
        row += [summary.get("interval_method"), "; ".join(item["notes"])]
        rows.append(row)
    return csv_text(header, rows)


def sensitivity_csv(body: dict) -> str:
    """The sensitivity of a sampled study (service/study_statistics.py: study_sensitivity, or the API's body): one
    row per grid point, sampled field and index (S1, ST, S2 with another field; mu, mu_star, sigma) with its
    interval ends, the unit of the index and the count it rests on."""
    items = body["items"]
    axes = _grid_axes(items)
    header = [*axes, "speed [m/s]", "field", "index", "with field", "value", "low", "high", "unit", "samples"]
    rows = []
    for item in items:
        lead = [*(item["grid_point"].get(a, "") for a in axes), item["speed"]]
        sobol, morris = item["sobol"], item["morris"]
        if sobol is not None:
            for index, key in (("S1", "first_order"), ("ST", "total")):
                for field, estimate in sobol[key].items():
                    rows.append([*lead, field, index, "", *_estimate_cells(estimate), "-", sobol["base_samples"]])
            for field, pairs in (sobol["second_order"] or {}).items():
                for other, estimate in pairs.items():
                    rows.append([*lead, field, "S2", other, *_estimate_cells(estimate), "-", sobol["base_samples"]])
        if morris is not None:
            for field in morris["mu_star"]:
                for index, cells in (("mu", [morris["mu"][field], None, None]),
                                     ("mu_star", _estimate_cells(morris["mu_star"][field])),
                                     ("sigma", [morris["sigma"][field], None, None])):
                    rows.append([*lead, field, index, "", *cells, body["unit"], morris["trajectories"]])
    return csv_text(header, rows)


def convergence_csv(body: dict) -> str:
    """How a sampled study's estimates settle with the number of samples (service/study_statistics.py:
    study_convergence, or the API's body): one row per grid point, n and estimate (mean, std, percentiles,
    characteristic, P(> threshold), S1/ST or mu_star of a field) with its interval ends, its unit and the values it
    rests on."""
    items = body["items"]
    axes = _grid_axes(items)
    header = [*axes, "speed [m/s]", f"n ({body['count_of']})", "estimate", "field", "value", "low", "high", "unit",
              "values", "missing", "source"]
    rows = []
    for item in items:
        lead = [*(item["grid_point"].get(a, "") for a in axes), item["speed"]]
        for step in item["steps"]:
            at = [*lead, step["samples"]]
            summary = step["summary"]
            if summary is not None:
                named = [("mean", summary["mean"]), ("std", summary["std"])]
                named += [(f"p{q}", e) for q, e in summary["percentiles"].items()]
                named.append(("characteristic", summary["characteristic"]))
                for name, estimate in named:
                    rows.append([*at, name, "", *_estimate_cells(estimate), body["unit"], step["values"],
                                 step["missing"], ""])
            for i, found in enumerate(step["exceedances"], start=1):
                rows.append([*at, f"P(> threshold {i})", "", *_estimate_cells(found["probability"]), "-",
                             found["samples"], step["missing"], f"{found['threshold']!r} {body['unit']}, "
                             f"{found['source']}"])
            sobol, morris = step["sobol"], step["morris"]
            for index, key in (("S1", "first_order"), ("ST", "total")):
                for field, estimate in (sobol or {}).get(key, {}).items():
                    rows.append([*at, index, field, *_estimate_cells(estimate), "-", sobol["base_samples"],
                                 step["missing"], ""])
            for field, estimate in (morris or {}).get("mu_star", {}).items():
                rows.append([*at, "mu_star", field, *_estimate_cells(estimate), body["unit"], morris["trajectories"],
                             step["missing"], ""])
    return csv_text(header, rows)
