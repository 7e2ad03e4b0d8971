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
