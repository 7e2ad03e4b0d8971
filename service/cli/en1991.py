"""ttbi en1991: the EN 1991-2 check of a study with HSLM-A trains, and its one-line verdict after ttbi run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from ..config import safe_url
from .backend import embedded_settings, require_schema
from .files import check_out_dir, write_out
from .format import console, err, fail


def en1991_cmd(
    study_id: Annotated[str, typer.Argument(help="Study id (printed by ttbi run)")],
    database: Annotated[str, typer.Option(help="Local store (SQLite file or URL)")] = "ttbi.db",
    envelope: Annotated[bool, typer.Option(help="Also print the envelope over all trains, speed by speed")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the whole summary as JSON (SI units)")] = False,
    plots: Annotated[Path | None, typer.Option(help="Also write the envelope and φ'_dyn figures (PNG) here")] = None,
) -> None:
    """EN 1991-2 check of a study with HSLM-A trains: maximum deck acceleration per train against the limit of
    bridge.deck_type, the governing train and speed, and φ'_dyn of the deflection and of the bending moment (stress).

    Example: ttbi run examples/en1991_hslm.yaml && ttbi en1991 STUDY_ID --envelope
    """
    from ..db.models import Study
    from ..db.session import session_scope
    from ..en1991 import En1991Error, en1991_summary, variant_label
    from ..ids import AmbiguousId, study_id_of
    from ..plot_kinds import EN1991_KINDS
    from ..plots import render_en1991

    if plots is not None:
        check_out_dir(plots)
    url = embedded_settings(database, None).database_url
    require_schema(url)
    written = []
    with session_scope(url) as session:
        try:
            found = study_id_of(session, study_id)
        except AmbiguousId as error:
            fail(str(error))
        study = session.get(Study, found) if found is not None else None
        if study is None:
            fail(f"no study {study_id} in {safe_url(url)}")
        try:
            summary = en1991_summary(session, study)
        except En1991Error as error:
            fail(str(error))
        if plots is not None:
            plots.mkdir(parents=True, exist_ok=True)
            for kind in EN1991_KINDS:
                path = plots / f"{kind}.png"
                write_out(path, render_en1991(study, summary["variants"], kind))
                written.append(path)
    if as_json:
        print(json.dumps(summary, indent=2, default=str))
        return
    for warning in summary["warnings"]:
        err.print(f"[yellow]warning:[/] {warning}", highlight=False)
    for variant in summary["variants"]:
        where = variant_label(variant)
        table = Table("train", "max deck acc. (m/s²)", "at speed (km/h)", "utilisation (-)",
                      "max φ'_dyn deflection (-)", "at speed (km/h)", "max φ'_dyn moment/stress (-)",
                      "at speed (km/h)", "check", title=f"EN 1991-2 deck acceleration, {summary['name']}"
                      + (f" [{where}]" if where else "") + f": limit {variant['limit']:g} m/s² ({variant['deck_type']})")
        for t in variant["trains"]:
            factors = []
            for key in ("max_dynamic_factor", "max_dynamic_factor_moment"):
                factor = t[key]
                factors += ["-", "-"] if factor is None else [f"{factor:.3f}", f"{t[key + '_speed'] * 3.6:.0f}"]
            table.add_row(t["train"], f"{t['max_acceleration']:.3f}", f"{t['speed_kmh']:.0f}", f"{t['utilisation']:.2f}",
                          *factors, "pass" if t["ok"] else "[bold red]FAIL[/]")
        console.print(table)
        console.print(f"governing: {governing_text(variant)}")
        for key, what in (("max_dynamic_factor", "deflection"), ("max_dynamic_factor_moment", "moment/stress")):
            if variant[key] is not None:
                m = variant[key]
                console.print(f"max φ'_dyn ({what}): {m['value']:.3f} (-) ({m['train']} at {m['speed_kmh']:.0f} km/h)")
        if envelope:
            curve = Table("speed (km/h)", "speed (m/s)", "max deck acc. (m/s²)", "train", "φ'_dyn deflection (-)",
                          "φ'_dyn moment/stress (-)", title="envelope over all trains")
            for p in variant["envelope"]:
                curve.add_row(f"{p['speed_kmh']:.1f}", f"{p['speed']:.3f}", f"{p['acceleration']:.3f}", p["train"],
                              *("-" if p[k] is None else f"{p[k]:.3f}"
                                for k in ("dynamic_factor", "dynamic_factor_moment")))
            console.print(curve)
    if written:
        console.print("figures: " + ", ".join(str(p) for p in written))


def print_en1991_verdict(url: str, study_id: str) -> None:
    """One line per variant of an HSLM-A study: the governing train and speed against the limit (ttbi en1991)."""
    from ..db.models import Study
    from ..db.session import session_scope
    from ..en1991 import En1991Error, en1991_summary, variant_label

    with session_scope(url) as session:
        try:
            summary = en1991_summary(session, session.get(Study, study_id))
        except En1991Error as error:
            err.print(f"[yellow]EN 1991-2 summary:[/] {error}", highlight=False)
            return
    for variant in summary["variants"]:
        where = variant_label(variant)
        console.print(f"EN 1991-2{f' [{where}]' if where else ''}: governing {governing_text(variant)} "
                      f"(limit {variant['limit']:g} m/s², {variant['deck_type']})", highlight=False)


def governing_text(variant: dict) -> str:
    """The governing train and speed of an EN 1991-2 variant against its limit, with the verdict."""
    g = variant["governing"]
    return (f"{g['train']} at {g['speed_kmh']:.0f} km/h ({g['speed']:.2f} m/s): {g['acceleration']:.3f} m/s² = "
            f"{g['utilisation']:.2f} × the limit -> " + ("[bold green]pass[/]" if variant["ok"] else "[bold red]FAIL[/]"))
