"""Figures of a study (matplotlib, PNG or SVG): the one place that turns stored peaks and series into plots.

Kinds (the paper's figures in brackets):
- ``speed``: peak of a metric against train speed, one line per defect, the intact baseline dashed (Figs. 10, 16);
- ``sleepers``: peak against the number of unsupported sleepers per location and side, from the intact
  baseline at 0 (Figs. 8, 14);
- ``heatmap``: amplification factor over two study axes (1 = intact baseline);
- ``history``: time history of a channel, defect case and its intact baseline overlaid (Figs. 6, 7, 9);
- ``en1991_envelope``: EN-filtered deck acceleration against speed per HSLM-A train and its envelope over all
  trains, with the limit of bridge.deck_type, the governing point and the resonance speeds v = f0·D/i;
- ``en1991_factor``: φ'_dyn of the deflection and of the bending moment (stress) against speed per HSLM-A train.

Figures are built with matplotlib's object API (no pyplot state), so they are safe in API threads.
"""

from __future__ import annotations

import io
import re
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from matplotlib.colors import TwoSlopeNorm
from matplotlib.figure import Figure
from sqlalchemy import and_, select
from sqlalchemy.orm import Session

from solver.registry import UnknownMetricError, check_names, metric_label

from .db.models import Case, Peak, Study
from .db.queries import amplification, amplification_unavailable, series_of
from .en1991 import KMH, En1991Error, en1991_summary, variant_label
from .study import DEFECT_AXIS, INTACT, names_of_models

EN1991_KINDS = ("en1991_envelope", "en1991_factor")  # fixed quantities: no metric, channel or axes
KINDS = ("speed", "sleepers", "heatmap", "history", *EN1991_KINDS)
FORMATS = {"png": "image/png", "svg": "image/svg+xml"}
SPEED_AXIS = "train.speed"
DEFAULT_METRIC = "rail_acceleration_vertical_left_A"


class PlotError(ValueError):
    """A plot that cannot be drawn from this study; `field` names the parameter at fault."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


@dataclass
class _PeakRow:
    case_id: str
    params: dict[str, str]
    speed: float
    defect: str
    is_baseline: bool
    sleepers: list[dict]
    sleeper_spacing: float  # m
    peak: float


def _peak_rows(session: Session, study_id: str, metric: str) -> list[_PeakRow]:
    stmt = (
        select(Case.id, Case.params, Case.speed, Case.defect, Case.is_baseline, Case.model, Peak.value)
        .join(Peak, and_(Peak.case_id == Case.result_case_id, Peak.metric == metric))
        .where(Case.study_id == study_id)
        .order_by(Case.position)
    )
    rows = [_PeakRow(i, p, s, d, b, (m or {}).get("unsupported_sleepers") or [],
                     float(((m or {}).get("track") or {}).get("sleeper_spacing", 1.0)), v)
            for i, p, s, d, b, m, v in session.execute(stmt)]
    if not rows:
        raise PlotError("metric", f"no stored peaks of '{metric}' in this study (see docs/metrics.md for names; "
                        "peaks exist once cases have succeeded)")
    return rows


def _other_axes(row: _PeakRow, *skip: str) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in sorted(row.params.items()) if k not in skip)


def _y_label(metric: str) -> tuple[str, float]:
    text, unit, factor = metric_label(metric)
    return f"{text} ({unit})", factor


def _render(fig: Figure, fmt: str) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, bbox_inches="tight", dpi=120)
    return buffer.getvalue()


def _new_figure() -> Figure:
    fig = Figure(figsize=(8, 5))
    fig.subplots()
    return fig


# Every defect keeps one colour, marker and line style in every figure of a study (sorted labels -> palette), so
# that curves lying on top of each other (or on the baseline) stay visible and recognisable.
_PALETTE = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
            "tab:cyan", "gold", "navy", "darkred", "teal", "magenta", "lime", "sienna")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_LINES = ("-", "--", "-.", ":")
BASELINE_STYLE = {"color": "black", "lw": 3.0, "alpha": 0.35, "ls": "-", "marker": "o", "ms": 9}
SAME_AS_BASELINE = 0.005  # relative: a defect curve this close to the intact one at every point says so in the legend


def defect_styles(session: Session, study: Study) -> dict[str, dict]:
    """Defect label -> matplotlib style (colour, marker, line style), the same in every figure of the study."""
    labels = sorted(session.scalars(select(Case.defect).where(Case.study_id == study.id, Case.is_baseline.is_(False))
                                    .distinct()).all())
    return {label: {"color": _PALETTE[i % len(_PALETTE)], "marker": _MARKERS[i % len(_MARKERS)],
                    "ls": _LINES[i % len(_LINES)], "mfc": "none", "mew": 1.4, "lw": 1.4, "ms": 5 + (i % 3) * 1.5}
            for i, label in enumerate(labels)}


def sleeper_group_style(i: int) -> dict:
    """Line of the i-th location/side group of the sleeper plot: neutral grey (the colours belong to the defects on
    it), told apart by line style."""
    return {"color": "0.45", "ls": _LINES[i % len(_LINES)], "lw": 1.2, "marker": "none"}


def _representative_model(session: Session, study: Study) -> dict:
    return session.scalars(select(Case.model).where(Case.study_id == study.id).order_by(Case.position).limit(1)
                           ).first() or {}


def positions_text(model: dict, metric: str | None = None) -> str:
    """Where the measuring points are, relative to the bridge: 'A at x = 6 m (subgrade, 6 m before the bridge
    12–44 m)'. Only the metric's own point when its name ends in one."""
    points = ((model.get("output") or {}).get("points")) or {}
    if metric is not None:
        own = {name: x for name, x in points.items() if metric.endswith(f"_{name}")}
        points = own or ({} if metric.startswith("bridge") else points)
    bridge = model.get("bridge")
    parts = []
    for name, x in points.items():
        if bridge:
            start = float(bridge.get("start", 0.0))
            end = start + sum(bridge.get("spans") or [])
            if x < start:
                where = f"subgrade, {start - x:g} m before the bridge {start:g}–{end:g} m"
            elif x > end:
                where = f"subgrade, {x - end:g} m after the bridge {start:g}–{end:g} m"
            else:
                where = f"on the bridge {start:g}–{end:g} m"
        else:
            where = "track on subgrade, no bridge"
        parts.append(f"{name} at x = {x:g} m ({where})")
    span = re.search(r"_span(\d+)$", metric or "")
    if span and bridge:
        spans = bridge.get("spans") or []
        i = int(span.group(1))
        if 1 <= i <= len(spans):
            start = float(bridge.get("start", 0.0)) + sum(spans[: i - 1])
            parts.append(f"span {i} mid-span at x = {start + spans[i - 1] / 2:g} m")
    return "; ".join(p for p in parts if p)


def _title(ax, study: Study, metric: str, what: str, model: dict) -> None:
    name, unit, _ = metric_label(metric)
    where = positions_text(model, metric)
    ax.set_title(f"{study.name}: {name} ({unit}), {what}" + (f"\n{where}" if where else ""), fontsize=10)


def _same_as(points: list[tuple[float, float]], reference: dict[float, float]) -> bool:
    return bool(points) and all(x in reference and abs(y - reference[x]) <= SAME_AS_BASELINE * max(abs(reference[x]),
                                                                                                   1e-30)
                                for x, y in points)


def plot_speed(session: Session, study: Study, metric: str) -> Figure:
    rows = _peak_rows(session, study.id, metric)
    label, factor = _y_label(metric)
    styles = defect_styles(session, study)
    lines: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for r in rows:
        lines[(INTACT if r.is_baseline else r.defect, _other_axes(r, SPEED_AXIS, DEFECT_AXIS))].append(
            (r.speed, r.peak * factor))
    fig = _new_figure()
    ax = fig.axes[0]
    # The baseline first, wide and pale: defect curves drawn on it stay visible, and say when they coincide.
    baselines = {other: dict(points) for (defect, other), points in lines.items() if defect == INTACT}
    for (defect, other), points in sorted(lines.items(), key=lambda kv: (kv[0][0] != INTACT, kv[0])):
        x, y = zip(*sorted(points), strict=True)
        suffix = f" [{other}]" if other else ""
        if defect == INTACT:
            ax.plot(x, y, label=f"{INTACT} (baseline){suffix}", zorder=1, **BASELINE_STYLE)
            continue
        same = " (= intact)" if _same_as(points, baselines.get(other, {})) else ""
        ax.plot(x, y, label=f"{defect}{suffix}{same}", zorder=3, **styles.get(defect, {}))
    ax.set_xlabel("Train speed (m/s)")
    ax.set_ylabel(label)
    _title(ax, study, metric, "peak against speed", _representative_model(session, study))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return fig


def _sleeper_group(sleepers: list[dict], spacing: float) -> str:
    positions = [s["x"] if s.get("x") is not None else s.get("index", 0) * spacing for s in sleepers]
    sides = sorted({s.get("side", "both") for s in sleepers})
    return f"from x = {min(positions):g} m, {'/'.join(sides)}"


def plot_sleepers(session: Session, study: Study, metric: str, speed: float | None) -> Figure:
    rows = _peak_rows(session, study.id, metric)
    speeds = sorted({r.speed for r in rows})
    if speed is None:
        speed = speeds[-1]
    chosen = [r for r in rows if abs(r.speed - speed) < 1e-9]
    if not chosen:
        raise PlotError("speed", f"no cases at {speed:g} m/s; the study has {', '.join(f'{s:g}' for s in speeds)}")
    label, factor = _y_label(metric)
    styles = defect_styles(session, study)
    baselines = {_other_axes(r, DEFECT_AXIS, SPEED_AXIS): r.peak * factor for r in chosen if r.is_baseline}
    lines: dict[str, list[tuple[int, float]]] = defaultdict(list)
    points: dict[str, list[tuple[int, float]]] = defaultdict(list)  # defect label -> its (sleepers, peak)
    for r in chosen:
        if r.is_baseline or not r.sleepers:
            continue
        other = _other_axes(r, DEFECT_AXIS, SPEED_AXIS)
        line = lines[_sleeper_group(r.sleepers, r.sleeper_spacing) + (f" [{other}]" if other else "")]
        line.append((len(r.sleepers), r.peak * factor))
        points[r.defect].append((len(r.sleepers), r.peak * factor))
        if other in baselines:  # every line starts at the intact baseline, 0 sleepers
            line.append((0, baselines[other]))
    fig = _new_figure()
    ax = fig.axes[0]
    for other, value in baselines.items():
        ax.axhline(value, label=f"{INTACT} (baseline)" + (f" [{other}]" if other else ""), zorder=1,
                   **{k: v for k, v in BASELINE_STYLE.items() if k not in ("marker", "ms")})
    # A line per location and side (thin, its own line style) through its defects; each defect is drawn on it in
    # the colour and marker it has in every other figure of the study (defect_styles).
    for i, (name, line) in enumerate(sorted(lines.items())):
        x, y = zip(*sorted(set(line)), strict=True)
        ax.plot(x, y, label=name, zorder=2, **sleeper_group_style(i))
    for defect, marks in sorted(points.items()):
        x, y = zip(*sorted(set(marks)), strict=True)
        style = {**styles.get(defect, {}), "ls": "none", "ms": styles.get(defect, {}).get("ms", 5) + 3}
        ax.plot(x, y, label=defect, zorder=3, **style)
    ax.set_xlabel("Number of unsupported sleepers (-)")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel(label)
    _title(ax, study, metric, f"peak at {speed:g} m/s against unsupported sleepers", _representative_model(session, study))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return fig


def plot_heatmap(session: Session, study: Study, metric: str, x_axis: str, y_axis: str) -> Figure:
    rows = amplification(session, study.id, metric)
    if not rows:
        raise PlotError("metric", f"no amplification factors of '{metric}': "
                        + amplification_unavailable(session, study.id, metric))
    axes = set(rows[0]["params"])
    for field, axis in (("x_axis", x_axis), ("y_axis", y_axis)):
        if axis not in axes:
            raise PlotError(field, f"'{axis}' is not an axis of this study; axes: {', '.join(sorted(axes))}")
    xs = list(dict.fromkeys(r["params"][x_axis] for r in rows))
    ys = list(dict.fromkeys(r["params"][y_axis] for r in rows))
    if x_axis == SPEED_AXIS:
        xs.sort(key=float)
    grid = np.full((len(ys), len(xs)), np.nan)
    for r in rows:  # several cases per cell (other axes): the worst one
        if r["amplification"] is None:
            continue
        i, j = ys.index(r["params"][y_axis]), xs.index(r["params"][x_axis])
        grid[i, j] = np.nanmax([grid[i, j], r["amplification"]])
    fig = Figure(figsize=(1.2 * len(xs) + 3, 0.45 * len(ys) + 2))
    ax = fig.subplots()
    finite = grid[np.isfinite(grid)]
    low = min(float(finite.min()) if finite.size else 1.0, 0.9)
    high = max(float(finite.max()) if finite.size else 1.0, 1.1)
    image = ax.imshow(grid, cmap="RdBu_r", norm=TwoSlopeNorm(vcenter=1.0, vmin=low, vmax=high), aspect="auto")
    for i in range(len(ys)):
        for j in range(len(xs)):
            if np.isfinite(grid[i, j]):
                shade = image.norm(grid[i, j])
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8,
                        color="white" if shade > 0.8 or shade < 0.2 else "black")
    ax.set_xticks(range(len(xs)), xs)
    ax.set_yticks(range(len(ys)), ys)
    ax.set_xlabel("Train speed (m/s)" if x_axis == SPEED_AXIS else x_axis)
    ax.set_ylabel("Defect (unsupported sleepers)" if y_axis == DEFECT_AXIS else y_axis)
    fig.colorbar(image, ax=ax, label="Amplification (-), 1 = intact baseline")
    _title(ax, study, metric, "amplification" + (" (worst over other axes)" if len(axes) > 2 else ""),
           _representative_model(session, study))
    return fig


def plot_history(session: Session, study: Study, metric: str, case_id: str | None, channel: str | None) -> Figure:
    if case_id is None:
        rows = [r for r in amplification(session, study.id, metric) if r["amplification"] is not None]
        if not rows:
            raise PlotError("case", "no finished defect case with a baseline to plot; pass case=ID")
        case_id = max(rows, key=lambda r: r["amplification"])["case_id"]
    case = session.get(Case, case_id)
    if case is None or case.study_id != study.id:
        raise PlotError("case", f"no case {case_id} in this study")
    channel = channel or metric
    baseline = session.get(Case, case.baseline_case_id) if case.baseline_case_id else None
    fig = _new_figure()
    ax = fig.axes[0]
    label, factor = _y_label(channel)
    drawn = 0
    colour = defect_styles(session, study).get(case.defect, {}).get("color", "tab:red")
    # The defect below in its colour, the baseline on top as a thin black line: neither hides the other.
    for which, c, style in ((case.defect, case, {"color": colour, "lw": 1.2, "alpha": 0.75, "zorder": 2}),
                            (f"{INTACT} (baseline)", baseline, {"color": "black", "lw": 0.7, "zorder": 3})):
        if c is None:
            continue
        data = series_of(session, c, ["time", channel])
        if channel not in data:
            continue
        ax.plot(data["time"], data[channel] * factor, label=which, **style)
        drawn += 1
    if not drawn:
        raise PlotError("channel", f"no stored time history '{channel}' for case {case_id}; the study's "
                        f"channels are {', '.join(study.definition.get('channels', [])) or 'none'}")
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(label)
    _title(ax, study, channel, f"time history, {case.defect} and intact at {case.speed:g} m/s", case.model or {})
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _en1991_variants(session: Session, study: Study) -> list[dict]:
    try:
        return en1991_summary(session, study)["variants"]
    except En1991Error as error:
        raise PlotError("kind", str(error)) from None


def _variant_axes(n: int) -> tuple[Figure, list]:
    fig = Figure(figsize=(9, 5 * n))
    return fig, list(fig.subplots(n, 1, squeeze=False)[:, 0])


def _variant_title(study: Study, variant: dict, what: str) -> str:
    where = variant_label(variant)
    return f"{study.name}: {what}" + (f" [{where}]" if where else "")


def plot_en1991_envelope(study: Study, variants: list[dict]) -> Figure:
    """Per variant: the largest EN-filtered deck acceleration over the spans against speed, one thin line per
    train, the envelope over all trains wide and dark, the limit of the deck type, the governing point, and the
    resonance speeds v = f0·D/i (i = 1..4) of the governing train that fall inside the swept range; `variants`
    from service.en1991.en1991_summary."""
    fig, axes = _variant_axes(len(variants))
    for ax, variant in zip(axes, variants, strict=True):
        speeds = [p["speed_kmh"] for t in variant["trains"] for p in t["points"]]
        low, high = min(speeds), max(speeds)
        for i, train in enumerate(variant["trains"]):
            x = [p["speed_kmh"] for p in train["points"]]
            y = [p["acceleration"] for p in train["points"]]
            ax.plot(x, y, color=_PALETTE[i % len(_PALETTE)], lw=1.0, marker=".", ms=3,
                    label=f"{train['train']} (max {train['max_acceleration']:.2f} m/s² at {train['speed_kmh']:.0f} km/h)")
        curve = variant["envelope"]
        ax.plot([p["speed_kmh"] for p in curve], [p["acceleration"] for p in curve], color="black", lw=3.0,
                alpha=0.45, label="envelope over all trains", zorder=4)
        limit = variant["limit"]
        ax.axhline(limit, color="red", ls="--", lw=1.5, zorder=5,
                   label=f"limit {limit:g} m/s² ({variant['deck_type']}, EN 1990 A2.4.4.2.1)")
        g = variant["governing"]
        verdict = "pass" if variant["ok"] else "FAIL"
        ax.plot([g["speed_kmh"]], [g["acceleration"]], marker="*", ms=16, color="red" if not variant["ok"] else "gold",
                markeredgecolor="black", ls="none", zorder=6,
                label=f"governing: {g['train']} at {g['speed_kmh']:.0f} km/h, {g['acceleration']:.2f} m/s² "
                      f"= {g['utilisation']:.2f} × limit ({verdict})")
        governing = next(t for t in variant["trains"] if t["train"] == g["train"])
        marked = False
        for span in governing["resonance_speeds"]:
            for order, speed in zip(span["orders"], span["speeds"], strict=True):
                if low <= speed * KMH <= high:
                    ax.axvline(speed * KMH, color="grey", ls=":", lw=1.0, zorder=0,
                               label=None if marked else f"resonance v = f0·D/i of {g['train']} (D = "
                                                         f"{span['spacing']:g} m, f0 = {span['f0']:.2f} Hz)")
                    ax.annotate(f"i={order}", (speed * KMH, 1.0), xycoords=("data", "axes fraction"),
                                fontsize=7, color="grey", ha="center", va="bottom")
                    marked = True
        ax.set_xlabel("Train speed (km/h)")
        ax.set_ylabel("Deck acceleration, EN-filtered (m/s²)")
        ax.set_ylim(bottom=0.0, top=max(limit, max(p["acceleration"] for p in curve)) * 1.15)
        ax.set_title(_variant_title(study, variant, f"EN 1991-2 deck acceleration against speed — {verdict}"),
                     fontsize=10, pad=14)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.16))  # below: curves stay visible
    fig.tight_layout()
    return fig


def plot_en1991_factor(study: Study, variants: list[dict]) -> Figure:
    """Per variant: φ'_dyn (max dynamic / max static over the spans) of the deflection (solid) and of the bending
    moment, i.e. the stress (dashed), against speed, one colour per train; 1 = static."""
    fig, axes = _variant_axes(len(variants))
    for ax, variant in zip(axes, variants, strict=True):
        for i, train in enumerate(variant["trains"]):
            colour = _PALETTE[i % len(_PALETTE)]
            for key, style, what in (("dynamic_factor", "-", "deflection"), ("dynamic_factor_moment", "--", "moment")):
                points = [(p["speed_kmh"], p[key]) for p in train["points"] if p[key] is not None]
                if points:
                    x, y = zip(*points, strict=True)
                    ax.plot(x, y, color=colour, ls=style, lw=1.0, marker=".", ms=3, label=f"{train['train']} {what}")
        ax.axhline(1.0, color="black", lw=1.0, alpha=0.5, label="1 (static)")
        parts = []
        for key, what in (("max_dynamic_factor", "deflection"), ("max_dynamic_factor_moment", "moment/stress")):
            top = variant[key]
            if top is not None:
                parts.append(f"max {what} {top['value']:.3f} ({top['train']} at {top['speed_kmh']:.0f} km/h)")
        ax.set_xlabel("Train speed (km/h)")
        ax.set_ylabel("φ'_dyn = max dynamic / max static (-)")
        ax.set_title(_variant_title(study, variant, "EN 1991-2 φ'_dyn against speed") + "\n" + "; ".join(parts),
                     fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    fig.tight_layout()
    return fig


def check_study_names(session: Session, study: Study, metric: str | None, channel: str | None = None) -> None:
    """PlotError naming `metric` (or `channel`) and listing the valid names when the study's cases cannot yield it."""
    models = session.scalars(select(Case.model).where(Case.study_id == study.id)).all()
    peaks, series = names_of_models(m for m in models if m)
    for field, name, valid in (("metric", metric, peaks), ("channel", channel, series)):
        if name is None:
            continue
        try:
            check_names([name], valid, field)
        except UnknownMetricError as error:
            raise PlotError(field, str(error)) from None


def render_plot(session: Session, study: Study, kind: str, fmt: str = "png", metric: str | None = None,
                speed: float | None = None, x_axis: str = SPEED_AXIS, y_axis: str = DEFECT_AXIS,
                case_id: str | None = None, channel: str | None = None) -> bytes:
    """The figure `kind` of a study as PNG or SVG bytes; PlotError names the parameter if it cannot be drawn."""
    if kind not in KINDS:
        raise PlotError("kind", f"'{kind}' is not a plot kind; choose one of {', '.join(KINDS)}")
    if fmt not in FORMATS:
        raise PlotError("format", f"'{fmt}' is not supported; choose one of {', '.join(FORMATS)}")
    if kind in EN1991_KINDS:
        return render_en1991(study, _en1991_variants(session, study), kind, fmt)
    metric = metric or DEFAULT_METRIC
    check_study_names(session, study, metric, (channel or metric) if kind == "history" else None)
    if kind == "speed":
        fig = plot_speed(session, study, metric)
    elif kind == "sleepers":
        fig = plot_sleepers(session, study, metric, speed)
    elif kind == "heatmap":
        fig = plot_heatmap(session, study, metric, x_axis, y_axis)
    else:
        fig = plot_history(session, study, metric, case_id, channel)
    return _render(fig, fmt)


def render_en1991(study: Study, variants: list[dict], kind: str, fmt: str = "png") -> bytes:
    """An EN 1991-2 figure (EN1991_KINDS) of the variants of a summary already read, as PNG or SVG bytes."""
    draw = plot_en1991_envelope if kind == "en1991_envelope" else plot_en1991_factor
    return _render(draw(study, variants), fmt)


def _en1991_variants_or_none(session: Session, study: Study) -> list[dict] | None:
    try:
        return _en1991_variants(session, study)
    except PlotError:
        return None


STANDARD_FIGURES = [  # (kind, metric): what `ttbi run` writes next to the amplification table
    ("speed", "rail_acceleration_vertical_left_A"),
    ("speed", "rail_acceleration_vertical_left_B"),
    ("speed", "bridge_acceleration_vertical_span1"),
    ("speed", "wheel_rail_force_vertical_left_A"),
    ("sleepers", "rail_acceleration_vertical_left_A"),
    ("sleepers", "wheel_rail_force_vertical_left_A"),
    ("heatmap", "rail_acceleration_vertical_left_A"),
    ("heatmap", "bridge_acceleration_vertical_span1"),
    ("history", "rail_acceleration_vertical_left_A"),
    ("en1991_envelope", None),  # studies with HSLM-A trains only
    ("en1991_factor", None),
]


def write_standard_plots(session: Session, study: Study, directory, fmt: str = "png") -> list:
    """Draw STANDARD_FIGURES of a study into `directory` (a pathlib.Path); skips what the study cannot show.

    An EN 1991-2 study (HSLM-A trains) gets its EN figures only: its deck acceleration against speed is the
    envelope's EN-filtered one, and an unfiltered figure of the same metric beside it would contradict the check."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    figures = STANDARD_FIGURES
    if _en1991_variants_or_none(session, study):
        figures = [(kind, metric) for kind, metric in STANDARD_FIGURES if kind in EN1991_KINDS]
    for kind, metric in figures:
        try:
            data = render_plot(session, study, kind, fmt, metric)
        except PlotError:
            continue
        path = directory / (f"{kind}-{metric}.{fmt}" if metric else f"{kind}.{fmt}")
        path.write_bytes(data)
        written.append(path)
    return written
