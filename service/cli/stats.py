"""ttbi stats and ttbi sensitivity: the statistics and the sensitivity of a sampled study's metric per grid point, on
the local store or a server (service/study_statistics.py, GET /studies/{id}/statistics and /sensitivity), as a
table with units, CSV (service/exports.py) or JSON (SI units, the API's body)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from ..exports import convergence_csv, sensitivity_csv, statistics_csv
from .backend import CsvOpt, DatabaseOpt, JsonOpt, OutOpt, ServerOpt, TokenOpt, backend
from .files import check_out_file, emit
from .format import axis_title, console, fail, metric_label, number, quantity, short

MetricOpt = Annotated[str | None, typer.Option(help="Metric name (docs/metrics.md; default: the study's governing metric)")]
OfOpt = Annotated[
    str,
    typer.Option(
        "--of",
        help="peak: the peaks of every case; amplification: the factors of the defect cases over "
        "their twin intact baselines",
    ),
]
ConfidenceOpt = Annotated[float, typer.Option(help="Confidence level of the intervals, 0.5 ≤ confidence < 1")]
# The parameters of the API (and of service/study_statistics.py) as the options that set them.
OPTIONS = {
    "study_id": "ID",
    "metric": "--metric",
    "of": "--of",
    "percentiles": "--percentiles",
    "threshold": "--threshold",
    "confidence": "--confidence",
}


def _refused(error) -> None:
    fail(f"{OPTIONS.get(error.field, error.field)}: {error.message}")


def _default_metric(store, study_id: str, metric: str | None) -> str:
    metric = metric or store.amplification_summary(study_id)["metric"]
    if metric is None:
        fail(f"study {study_id} has no peaks yet: give --metric (docs/metrics.md) once cases have succeeded")
    return metric


def interval_text(estimate: dict | None, factor: float = 1.0) -> str:
    """'4.20 [4.10, 4.29]' in display units; '–' for an end that is not given, '-' for no value."""
    if estimate is None or estimate["value"] is None:
        return "-"
    ends = [("–" if end is None else number(end * factor)) for end in (estimate["low"], estimate["high"])]
    text = number(estimate["value"] * factor)
    return text if estimate["low"] is None and estimate["high"] is None else f"{text} [{ends[0]}, {ends[1]}]"


def _grid_columns(items: list[dict]) -> list[str]:
    return sorted({k for item in items for k in item["grid_point"]})


def _what(body: dict) -> str:
    """'peaks of Rail vertical acceleration, left rail at A (m/s²) [metric]', markup-safe for a table title."""
    if body["of"] == "peak":
        name = f"peaks of {quantity(body['metric'])}"
    else:
        name = f"amplification factors (-) of {metric_label(body['metric'])[0]}"
    return escape(f"{name} [{body['metric']}]")


def _sampling_line(body: dict) -> str:
    sampling = body["sampling"]
    fields = ", ".join(f["path"] for f in sampling["fields"])
    return (
        f"sampling: {sampling['rows_text']} per grid point of {fields} ({sampling['design']} design, seed "
        f"{sampling['seed']}); intervals at {body['confidence']:.0%}"
    )


def print_statistics(body: dict) -> None:
    items = [i for i in body["items"] if i["summary"] is not None]
    console.print(_sampling_line(body), highlight=False, soft_wrap=True)
    if not items:
        console.print(f"no statistics of {body['metric']}: {body['reason']}", highlight=False, soft_wrap=True)
        return
    factor, unit = body["display_factor"], body["display_unit"]
    axes = _grid_columns(items)
    thresholds = max(len(i["exceedances"]) for i in items)
    shown = f" ({unit})" if unit != "-" else " (-)"
    fractile = f"{body['characteristic_fractile']:.0%}"
    table = Table(
        *(axis_title(a) for a in axes),
        "samples",
        f"mean{shown}",
        f"std{shown}",
        *(f"p{q:g}{shown}" for q in body["percentiles"]),
        f"characteristic {fractile}{shown}",
        *(f"P(> threshold {i + 1})" for i in range(thresholds)),
        title=f"Statistics of the {_what(body)}, per grid point",
        title_justify="left",
    )
    for item in items:
        summary = item["summary"]
        cells = [short(item["grid_point"].get(a, "")) for a in axes]
        counted = str(item["samples"]) + (f" ({item['missing']} missing)" if item["missing"] else "")
        cells += [counted, interval_text(summary["mean"], factor), interval_text(summary["std"], factor)]
        cells += [interval_text(summary["percentiles"].get(f"{q:g}"), factor) for q in body["percentiles"]]
        cells.append(interval_text(summary["characteristic"], factor))
        for i in range(thresholds):
            found = item["exceedances"][i] if i < len(item["exceedances"]) else None
            cells.append(
                "-" if found is None else f"{interval_text(found['probability'])} ({found['exceeding']}/{found['samples']})"
            )
        table.add_row(*cells)
    console.print(table)
    sources = {}
    for item in items:
        for i, found in enumerate(item["exceedances"], start=1):
            limit = number(found["threshold"] * factor) + ("" if unit == "-" else f" {unit}")
            sources.setdefault(i, set()).add(f"{limit}, {found['source']}")
    for i, texts in sources.items():
        console.print(f"threshold {i}: {'; '.join(sorted(texts))}", highlight=False, soft_wrap=True)
    methods = sorted({i["summary"]["interval_method"] for i in items})
    console.print(
        f"intervals: mean, std, characteristic value by {', '.join(methods)}; percentiles from order "
        "statistics ('–': an end the samples cannot give); P(> threshold) Wilson",
        highlight=False,
        soft_wrap=True,
    )
    _print_notes(body)


def _print_notes(body: dict) -> None:
    """The grid points' notes, each once, with how many grid points it concerns when not all of them."""
    items = body["items"]
    counts: dict[str, int] = {}
    for item in items:
        for note in item["notes"]:
            counts[note] = counts.get(note, 0) + 1
    for note, count in sorted(counts.items()):
        which = "" if count == len(items) else f" ({count} of {len(items)} grid points)"
        console.print(f"note: {note}{which}", highlight=False, soft_wrap=True)


def print_sensitivity(body: dict) -> None:
    console.print(_sampling_line(body), highlight=False, soft_wrap=True)
    items = [i for i in body["items"] if i["sobol"] is not None or i["morris"] is not None]
    if not items:
        console.print(f"no sensitivity of {body['metric']}: {body['reason']}", highlight=False, soft_wrap=True)
        return
    axes = _grid_columns(items)
    if body["analysis"] == "sobol":
        table = Table(
            *(axis_title(a) for a in axes),
            "field",
            "first order S1 (-)",
            "total ST (-)",
            "base samples",
            title=f"Sobol' indices of the {_what(body)}, largest total first",
            title_justify="left",
        )
        for item in items:
            sobol = item["sobol"]
            for field in sorted(sobol["total"], key=lambda f: -(sobol["total"][f]["value"] or 0.0)):
                table.add_row(
                    *(short(item["grid_point"].get(a, "")) for a in axes),
                    field,
                    interval_text(sobol["first_order"][field]),
                    interval_text(sobol["total"][field]),
                    str(sobol["base_samples"]),
                )
    else:
        factor, unit = body["display_factor"], body["display_unit"]
        table = Table(
            *(axis_title(a) for a in axes),
            "field",
            f"μ* ({unit})",
            f"μ ({unit})",
            f"σ ({unit})",
            "trajectories",
            title=f"Morris screening of the {_what(body)}, largest μ* first; effects per "
            "unit of the field's non-exceedance probability",
            title_justify="left",
        )
        for item in items:
            morris = item["morris"]
            for field in sorted(morris["mu_star"], key=lambda f: -(morris["mu_star"][f]["value"] or 0.0)):
                table.add_row(
                    *(short(item["grid_point"].get(a, "")) for a in axes),
                    field,
                    interval_text(morris["mu_star"][field], factor),
                    number(None if morris["mu"][field] is None else morris["mu"][field] * factor),
                    number(None if morris["sigma"][field] is None else morris["sigma"][field] * factor),
                    str(morris["trajectories"]),
                )
    console.print(table)
    _print_notes(body)


def print_convergence(body: dict) -> None:
    """Per grid point, one row per n: the estimates from the first n samples (and the indices of an analysis)."""
    console.print(_sampling_line(body), highlight=False, soft_wrap=True)
    items = [i for i in body["items"] if any(s["summary"] or s["sobol"] or s["morris"] for s in i["steps"])]
    if not items:
        console.print(f"no convergence of {body['metric']}: {body['reason']}", highlight=False, soft_wrap=True)
        return
    factor, unit = body["display_factor"], body["display_unit"]
    shown = f" ({unit})"
    for item in items:
        point = ", ".join(f"{axis_title(a)} = {short(v)}" for a, v in sorted(item["grid_point"].items())) or "the study"
        steps = item["steps"]
        thresholds = max(len(s["exceedances"]) for s in steps)
        fields = next((list(s["sobol"]["total"]) for s in steps if s["sobol"]), None) or next(
            (list(s["morris"]["mu_star"]) for s in steps if s["morris"]), []
        )
        index = "ST" if body["analysis"] == "sobol" else "μ*"
        columns = [body["count_of"], "values"]
        if body["analysis"] != "morris":
            columns += [f"mean{shown}", f"std{shown}", *(f"p{q:g}{shown}" for q in body["percentiles"])]
            columns += [f"P(> threshold {i + 1})" for i in range(thresholds)]
        columns += [escape(f"{index} {f}") + ("" if index == "ST" else shown) for f in fields]
        table = Table(*columns, title=f"{_what(body)} at {escape(point)}, from the first n", title_justify="left")
        for step in steps:
            summary = step["summary"]
            cells = [str(step["samples"]), str(step["values"] if summary else step["design_rows"] - step["missing"])]
            if body["analysis"] != "morris":
                cells += [interval_text(summary and summary[key], factor) for key in ("mean", "std")]
                cells += [
                    interval_text(summary and summary["percentiles"].get(f"{q:g}"), factor) for q in body["percentiles"]
                ]
                for i in range(thresholds):
                    found = step["exceedances"][i] if i < len(step["exceedances"]) else None
                    cells.append("-" if found is None else interval_text(found["probability"]))
            if body["analysis"] == "sobol":
                cells += [interval_text(step["sobol"] and step["sobol"]["total"][f]) for f in fields]
            elif body["analysis"] == "morris":
                cells += [interval_text(step["morris"] and step["morris"]["mu_star"][f], factor) for f in fields]
            table.add_row(*cells)
        console.print(table)
    if not body["extends_by_prefix"]:
        console.print(
            "note: the first n rows of a Latin hypercube are independent draws, not a hypercube of n: its estimates "
            "at n < N are less precise than a study of n would give, and a study with more samples draws a new "
            "hypercube (every case computed again); sampling.design sobol, halton or monte_carlo extend by adding rows",
            highlight=False,
            soft_wrap=True,
        )
    _print_notes(body)


def stats_cmd(
    study_id: Annotated[str, typer.Argument(help="Study id or its start")],
    metric: MetricOpt = None,
    of: OfOpt = "peak",
    percentiles: Annotated[str | None, typer.Option(help="Comma-separated percentiles, 0..100")] = "5,50,95",
    threshold: Annotated[
        float | None,
        typer.Option(
            help="A threshold of your own in the SI unit of the values (the "
            "metric's for peaks, - for factors): P(value > it)"
        ),
    ] = None,
    confidence: ConfidenceOpt = 0.95,
    convergence: Annotated[
        bool,
        typer.Option(
            "--convergence",
            help="The estimates from the first n samples, n = 4, 8, 16, ... and N (with the "
            "indices of a sobol or morris study): whether N samples are enough",
        ),
    ] = False,
    as_csv: CsvOpt = False,
    as_json: JsonOpt = False,
    out: OutOpt = None,
    server: ServerOpt = None,
    database: DatabaseOpt = None,
    token: TokenOpt = None,
) -> None:
    """Statistics of a sampled study per grid point: mean, std, percentiles, EN 1990 characteristic value with their
    intervals, and the probability of exceeding the standards' limit and --threshold.

    Example: ttbi stats ID --metric bridge_deck_acceleration_en_span1 --percentiles 5,50,95,99
    """
    from ..study_statistics import StatisticsError, check_request

    check_out_file(out)
    try:
        check_request(of, confidence, threshold)  # here: the same message from the local store and a server
        with backend(server, database, token) as store:
            ask = store.convergence if convergence else store.statistics
            body = ask(study_id, _default_metric(store, study_id, metric), of, percentiles, threshold, confidence)
    except StatisticsError as error:
        _refused(error)
    if convergence:
        _emit(body, as_csv, as_json, out, convergence_csv, print_convergence)
    else:
        _emit(body, as_csv, as_json, out, statistics_csv, print_statistics)


def sensitivity_cmd(
    study_id: Annotated[str, typer.Argument(help="Study id or its start")],
    metric: MetricOpt = None,
    of: OfOpt = "peak",
    confidence: ConfidenceOpt = 0.95,
    as_csv: CsvOpt = False,
    as_json: JsonOpt = False,
    out: OutOpt = None,
    server: ServerOpt = None,
    database: DatabaseOpt = None,
    token: TokenOpt = None,
) -> None:
    """Sensitivity of a sampled study's metric to its sampled fields per grid point: Sobol' indices S1, ST (studies
    with sampling.analysis sobol) or Morris's μ*, μ, σ (analysis morris), with their intervals.

    Example: ttbi sensitivity ID --metric rail_acceleration_vertical_left_A --of amplification
    """
    from ..study_statistics import StatisticsError, check_request

    check_out_file(out)
    try:
        check_request(of, confidence)
        with backend(server, database, token) as store:
            body = store.sensitivity(study_id, _default_metric(store, study_id, metric), of, confidence)
    except StatisticsError as error:
        _refused(error)
    _emit(body, as_csv, as_json, out, sensitivity_csv, print_sensitivity)


def _emit(body: dict, as_csv: bool, as_json: bool, out: Path | None, to_csv, to_table) -> None:
    if as_csv and as_json:
        fail("--csv and --json: give one")
    if as_json:
        emit(json.dumps(body, indent=2) + "\n", out)
    elif as_csv:
        emit(to_csv(body), out)
    else:
        to_table(body)
