"""The ttbi command line (Typer). Errors are one clear line and a non-zero exit code."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
import yaml
from pydantic import ValidationError
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeRemainingColumn
from rich.table import Table

from . import csvsafe
from .backends import Backend, LocalBackend, NotFound, ServerBackend, ServerError, as_time
from .config import SettingsError, safe_url, settings_problem
from .yamlload import load_yaml


class _Cli(typer.Typer):
    """Typer app whose unreachable-server and unreachable-database errors are one line and exit code 2."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        import httpx
        from sqlalchemy.exc import OperationalError

        from .db.session import set_application_name

        # PostgreSQL connections of this command carry its name (pg_stat_activity): "ttbi token create", ...
        given = args[0] if args else kwargs.get("args")
        words = [a for a in (sys.argv[1:] if given is None else given) if not a.startswith("-")][:2]
        set_application_name(" ".join(["ttbi", *words]))
        try:
            return super().__call__(*args, **kwargs)
        except httpx.TransportError as error:
            try:
                url = str(error.request.url)
            except RuntimeError:  # no request attached
                url = "the server"
            err.print(f"[bold red]error:[/] cannot reach {url} ({type(error).__name__}); is 'ttbi serve' running "
                      "there, or is --server / TTBI_SERVER right?", highlight=False, soft_wrap=True)
            sys.exit(2)
        except OperationalError as error:
            err.print(f"[bold red]error:[/] the database is unreachable ({str(error.orig).strip()[:200]})",
                      highlight=False, soft_wrap=True)
            sys.exit(2)
        except (SettingsError, ValidationError) as error:
            if isinstance(error, ValidationError) and error.title != "Settings":
                raise
            err.print(f"[bold red]error:[/] {settings_problem(error)}", highlight=False, soft_wrap=True)
            sys.exit(2)


app = _Cli(help="ttbi: train-track-bridge interaction parameter studies.", no_args_is_help=True,
           pretty_exceptions_enable=False)
db_app = typer.Typer(help="Database maintenance.")
app.add_typer(db_app, name="db")
# Piped or redirected output is not wrapped at 80 columns (rich's default without a terminal): tables stay whole.
console = Console(width=None if sys.stdout.isatty() else 200)
err = Console(stderr=True, width=None if sys.stderr.isatty() else 200)

SUMMARY_METRICS = [
    "bridge_acceleration_vertical_span1",
    "bridge_displacement_vertical_span1",
    "rail_acceleration_vertical_left_A",
    "rail_displacement_vertical_left_A",
    "rail_acceleration_vertical_left_B",
    "wheel_rail_force_vertical_left_A",
    "wheel_rail_force_vertical_left_B",
]
FINISHED = ("succeeded", "failed", "cancelled")
# Exit codes of the commands that run cases: 1 some case failed, 2 an error (nothing run), 3 the study was cancelled,
# 130 / 143 interrupted (Ctrl-C / SIGTERM).
EXIT_FAILED, EXIT_CANCELLED = 1, 3


def fail(message: str, code: int = 2) -> NoReturn:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


# Numbers with units (solver/registry.py) --------------------------------------------------------------------------


def number(value: float | None, digits: int = 3) -> str:
    """`digits` significant digits without an exponent for everyday magnitudes (72.6, 0.512, 1234)."""
    if value is None:
        return "-"
    if value == 0 or not math.isfinite(value):
        return "0" if value == 0 else str(value)
    magnitude = abs(value)
    if 1e-3 <= magnitude < 1e6:
        decimals = max(0, digits - 1 - math.floor(math.log10(magnitude)))
        return f"{value:.{decimals}f}"
    return f"{value:.{digits - 1}e}"


def metric_label(metric: str) -> tuple[str, str, float]:
    from solver.registry import metric_label as label  # the solver is imported only by commands that need it

    return label(metric)


def with_unit(metric: str, si_value: float | None) -> str:
    """A stored SI value in the metric's display unit: 72.6 kN, 0.74 mm, 19.7 m/s²."""
    _, unit, factor = metric_label(metric)
    if si_value is None:
        return "-"
    text = number(si_value * factor)
    return text if unit == "-" else f"{text} {unit}"


def quantity(metric: str) -> str:
    """Readable name of a metric with its display unit: 'Wheel–rail vertical force, left wheels at A (kN)'."""
    name, unit, _ = metric_label(metric)
    return f"{name} ({unit})"


def si_header(metric: str) -> str:
    """CSV column of a metric: its name and SI unit, e.g. 'rail_acceleration_vertical_left_A [m/s²]'."""
    from solver.registry import UnknownMetricError, describe

    try:
        unit = describe(metric).unit
    except UnknownMetricError:
        unit = "-"
    return f"{metric} [{unit}]"


def duration(seconds: float | None) -> str:
    """'7 s', '3 min 20 s', '2 h 05 min': a rounded time for people."""
    if seconds is None:
        return "-"
    if seconds < 0.5:
        return "< 1 s"
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def moment(value: Any) -> str:
    t = as_time(value)
    return "-" if t is None else t.strftime("%Y-%m-%d %H:%M:%S UTC")


def counts_text(counts: dict[str, int]) -> str:
    return ", ".join(f"{n} {state}" for state, n in counts.items() if n) or "no cases"


# Reading files -----------------------------------------------------------------------------------------------------


def _load_yaml(path: Path | None, what: str = "file") -> dict:
    """A YAML/JSON mapping from `path`; every way a file can be wrong is one line naming it and what to give."""
    if path is None:
        return {}
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        fail(f"{path}: no such file")
    except IsADirectoryError:
        fail(f"{path}: is a directory; give a YAML {what} (e.g. {EXAMPLE[what]})")
    except PermissionError:
        fail(f"{path}: permission denied")
    except OSError as error:
        fail(f"{path}: cannot be read ({error.strerror or error})")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        fail(f"{path}: not a text file (not UTF-8: binary?); give a YAML {what} (e.g. {EXAMPLE[what]})")
    if "\x00" in text:
        fail(f"{path}: not a text file (binary); give a YAML {what} (e.g. {EXAMPLE[what]})")
    try:
        data = load_yaml(text)
    except yaml.YAMLError as error:
        fail(f"{path}: not valid YAML ({' '.join(str(error).split())})")
    if data is None:
        fail(f"{path}: the file is empty; give a YAML {what} (e.g. {EXAMPLE[what]})")
    if not isinstance(data, dict):
        fail(f"{path}: expected a mapping (key: value lines) at the top level, got a {type(data).__name__}")
    return data


EXAMPLE = {"model": "examples/sleepers_2_both_A.yaml", "study": "examples/paper_section4.yaml", "file": "a .yaml file"}
STUDY_ONLY_KEYS = {"name", "axes", "base", "mode", "seeds", "baseline", "channels", "force", "description"}


def _looks_like_study(data: dict) -> bool:
    from solver import Model

    return bool(set(data) & {"axes", "base"}) or ("name" in data and "name" not in Model.model_fields)


def _looks_like_case(data: dict) -> bool:
    from solver import Model

    return bool(data) and set(data) <= set(Model.model_fields)


def _first_error(error: ValidationError) -> str:
    from solver.model import error_message

    e = error.errors()[0]
    where = ".".join(str(p) for p in e["loc"])
    return f"{where}: {error_message(e)}" if where else error_message(e)


def _print_warnings(warnings: Counter, total: int | None = None) -> None:
    for text, n in warnings.items():
        scope = "" if total is None else (f" ({n} of {total} cases)" if n < total else " (every case)")
        err.print(f"[bold yellow]warning{scope}:[/] {text}", highlight=False, soft_wrap=True)


@app.command()
def case(
    model_file: Annotated[Path | None, typer.Argument(help="Model YAML (partial: overrides of the defaults)")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="dotted.key=value (YAML value), repeatable")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print {peaks, meta} as JSON (SI units)")] = False,
    every: Annotated[bool, typer.Option("--all", help="Print every peak (default: the main ones, non-zero)")] = False,
) -> None:
    """Run one case and print its peaks with units.

    Example: ttbi case examples/sleepers_2_both_A.yaml --set train.speed=60 --json
    """
    from solver import Model, SolverError, simulate

    from .study import set_path

    data = _load_yaml(model_file, "model")
    if model_file is not None and _looks_like_study(data):
        fail(f"{model_file} is a study (it has {', '.join(sorted(set(data) & STUDY_ONLY_KEYS))}), not one case: "
             f"run it with 'ttbi run {model_file}' (or check it with 'ttbi validate {model_file}')")
    for item in set_ or []:
        if "=" not in item:
            fail(f"--set {item!r}: expected dotted.key=value")
        key, value = item.split("=", 1)
        set_path(data, key.strip(), load_yaml(value))
    try:
        model = Model.model_validate(data)
    except ValidationError as error:
        fail(_first_error(error))
    try:
        result = simulate(model)
    except SolverError as error:
        fail(str(error), 1)
    _print_warnings(Counter(w["message"] if isinstance(w, dict) else str(w) for w in result.meta.get("warnings") or []))
    if as_json:
        print(json.dumps(result.to_dict(series=False), indent=2, default=float))
        return
    table = Table("metric", "quantity", "peak", title=f"ttbi case: {result.meta['steps']} steps of "
                  f"{number(result.meta['time_step'] * 1e6)} µs, {result.meta['wall_time']:.2f} s", title_justify="left")
    shown = [n for n in result.peaks if every or (n in SUMMARY_METRICS or _is_main(n)) and result.peaks[n] != 0]
    for name in shown:
        table.add_row(name, metric_label(name)[0], with_unit(name, result.peaks[name]))
    console.print(table)
    if not every:
        console.print(f"{len(result.peaks) - len(shown)} more peaks (lateral, right rail, zero): --all or --json")


def _is_main(metric: str) -> bool:
    return ("vertical_left" in metric or metric.startswith(("bridge_deck", "wheel_unloading", "derailment",
                                                             "contact_force", "sprung_mass"))
            or "_vertical_span" in metric or metric == "car_body_acceleration_vertical")


def _embedded_settings(database: str | None, workers: int | None = None):
    from .config import Settings

    overrides: dict[str, Any] = {"executor": "local"}
    if database:
        overrides["database_url"] = database if "://" in database else f"sqlite:///{database}"
    if workers:
        overrides["workers"] = workers
    return Settings(**overrides)


def _expand_file(study_file: Path, database: str | None, workers: int | None):
    """(settings, definition, cases) of a study file, or one error line naming the file."""
    from .study import StudyError, expand

    settings = _embedded_settings(database, workers)
    definition = _load_study(study_file)
    try:
        return settings, definition, expand(definition, settings.max_cases_per_study, settings.max_steps_per_case)
    except StudyError as error:
        fail(f"{study_file}: {error}")


def _load_study(path: Path):
    from .study import StudyDefinition

    data = _load_yaml(path, "study")
    if "name" not in data and _looks_like_case(data):
        fail(f"{path} is a single case (a model file), not a study: run it with 'ttbi case {path}', or make it a "
             "study with name, base and axes (docs/study.md)")
    try:
        return StudyDefinition.model_validate(data)
    except ValidationError as error:
        fail(f"{path}: {_first_error(error)}")


# Where the CLI reads: the local store or a server ------------------------------------------------------------------

ServerOpt = Annotated[str | None, typer.Option("--server", help="API base URL (default: TTBI_SERVER if set, else the "
                                                                "local store)")]
DatabaseOpt = Annotated[str | None, typer.Option("--database", help="Local store: SQLite file or SQLAlchemy URL "
                                                                    "(default: TTBI_DATABASE_URL, else ./ttbi.db)")]
TokenOpt = Annotated[str | None, typer.Option(envvar="TTBI_TOKEN", help="API token (with --server)")]
CsvOpt = Annotated[bool, typer.Option("--csv", help="CSV (SI units in the header) instead of a table")]
JsonOpt = Annotated[bool, typer.Option("--json", help="JSON (SI units) instead of a table")]
OutOpt = Annotated[Path | None, typer.Option("--out", "-o", help="Write to this file instead of the terminal")]


@contextlib.contextmanager
def backend(server: str | None, database: str | None, token: str | None) -> Iterator[Backend]:
    """The server if --server is given (or TTBI_SERVER is set and no --database), else the local store."""
    if server and database:
        fail("--server and --database: give one (the server reads its own database)")
    server = server or (None if database else os.environ.get("TTBI_SERVER") or None)
    try:
        if server:
            remote = ServerBackend(server, token)
            try:
                yield remote
            finally:
                remote.close()
            return
        settings = _embedded_settings(database)
        url = settings.database_url
        if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).exists():
            fail(f"no local store at {url.removeprefix('sqlite:///')}: run a study first ('ttbi run STUDY.yaml' "
                 "writes ./ttbi.db), or give --database FILE or --server URL")
        require_schema(url)
        yield LocalBackend(settings)
    except NotFound as error:
        fail(str(error))
    except ServerError as error:
        fail(str(error))


def require_schema(url: str, create_new_sqlite: bool = False) -> None:
    """Refuse (one line, exit 2) a store whose schema is not this version's: only `ttbi db upgrade` migrates, so that
    a command run during an upgrade never changes the schema under the workers still running. With
    `create_new_sqlite` (ttbi run, ttbi serve: the embedded store) a SQLite store that does not exist yet, or has no
    tables, is created at the current revision: no other process can be using it."""
    import migrations

    sqlite_file = Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None
    if sqlite_file is not None and not sqlite_file.exists() and not create_new_sqlite:
        fail(f"no store at {sqlite_file}: run a study first ('ttbi run STUDY.yaml' makes one), give --database FILE, "
             "or create an empty one with 'ttbi db upgrade'")
    if create_new_sqlite and sqlite_file is not None and (
            not sqlite_file.exists() or migrations.current_revision(url) is None):
        migrations.upgrade(url)
        return
    try:
        migrations.check_current(url)
    except migrations.SchemaNotCurrent as error:
        fail(str(error))


def _output_file(out: Path | None, option: str = "--out") -> None:
    """An output file that cannot be written is refused before any work (service/paths.py); '-' is the terminal."""
    from .paths import OutputPathError, check_output_file

    if out is not None and str(out) != "-":
        try:
            check_output_file(out)
        except OutputPathError as error:
            fail(f"{option}: {error}")


def _output_dir(directory: Path, option: str = "--plots") -> None:
    """A directory for figures that cannot be made or written is refused before any work."""
    from .paths import OutputPathError, check_output_dir

    try:
        check_output_dir(directory)
    except OutputPathError as error:
        fail(f"{option}: {error}")


def _write(path: Path, data: bytes | str) -> None:
    """Write an output file; a failure all the same (disk full) is one line naming the path."""
    from .paths import write_error

    try:
        if isinstance(data, str):
            path.write_text(data, encoding="utf-8", newline="")
        else:
            path.write_bytes(data)
    except OSError as error:
        fail(str(write_error(path, error)))


def _emit(text: str, out: Path | None) -> None:
    if out is None:
        sys.stdout.write(text)
        return
    _write(out, text)
    err.print(f"wrote {out}", highlight=False)


def _csv(header: list[str], rows: list[list[Any]]) -> str:
    buffer = io.StringIO()
    writer = csvsafe.writer(buffer, lineterminator="\n")  # no cell a spreadsheet runs as a formula
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def _axes_of(rows: list[dict]) -> list[str]:
    return sorted({k for r in rows for k in r["params"]})


def _axis_title(axis: str) -> str:
    return {"train.speed": "speed (m/s)", "unsupported_sleepers": "defect"}.get(axis, axis)


class WarningMarks:
    """Numbers the distinct warnings of a table (⚠1, ⚠2, ...) for its rows; `print` lists them below it."""

    def __init__(self) -> None:
        self.numbers: dict[str, int] = {}

    def __call__(self, warnings: list[dict] | None) -> str:
        marks = []
        for warning in warnings or []:
            message = warning.get("message", "")
            marks.append(f"⚠{self.numbers.setdefault(message, len(self.numbers) + 1)}")
        return " ".join(marks)

    def print(self) -> None:
        for message, n in self.numbers.items():
            console.print(f"[bold yellow]⚠{n}[/] {message}", highlight=False, soft_wrap=True)


def print_amplification(rows: list[dict], metric: str, title: str | None = None, reason: str | None = None) -> None:
    if not rows:
        console.print(f"no amplification factors of {metric}: "
                      + (reason or "no defect case and its intact baseline have both finished"), highlight=False,
                      soft_wrap=True)
        return
    axes = _axes_of(rows)
    marks = WarningMarks()
    table = Table(*(_axis_title(a) for a in axes), "peak", "intact peak", "amplification (-)", "warnings",
                  title=title or f"Amplification of {quantity(metric)} [{metric}]", title_justify="left")
    for r in rows:
        amp = r["amplification"]
        table.add_row(*(_short(r["params"].get(a, "")) for a in axes), with_unit(metric, r["peak"]),
                      with_unit(metric, r["baseline_peak"]),
                      "- (intact peak 0)" if amp is None else f"{amp:.3f}", marks(r.get("warnings")))
    console.print(table)
    marks.print()


def amplification_csv(rows: list[dict], metric: str) -> str:
    axes = _axes_of(rows)
    unit = si_header(metric).rsplit(" ", 1)[1]
    return _csv(["case_id", "baseline_case_id", *axes, "metric", f"peak {unit}", f"baseline_peak {unit}",
                 "amplification [-]", "warnings"],
                [[r["case_id"], r["baseline_case_id"], *(r["params"].get(a, "") for a in axes), metric, r["peak"],
                  r["baseline_peak"], r["amplification"], "; ".join(w.get("message", "") for w in r.get("warnings")
                                                                    or [])] for r in rows])


def _short(label: str) -> str:
    return label if len(label) <= 28 else label[:25] + "..."


def worst_amplifications(store: Backend, study_id: str, metrics: list[str]) -> list[tuple[str, dict | None]]:
    out = []
    for metric in metrics:
        rows = [r for r in store.amplification(study_id, metric) if r["amplification"] is not None]
        out.append((metric, max(rows, key=lambda r: r["amplification"]) if rows else None))
    return out


def _case_text(row: dict) -> str:
    """'pier at 90.0 m/s (seed=2)': the defect, the speed and the other axes of an amplification row."""
    other = ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in sorted(row["params"].items())
                      if k not in ("train.speed", "unsupported_sleepers"))
    return f"{row['defect']} at {number(row['speed'])} m/s" + (f" ({other})" if other else "")


def _no_factor_reason(store: Backend, study_id: str, metric: str) -> str:
    """Why a metric has no amplification factor: every intact peak is 0, or the store's reason for no pairs."""
    if store.amplification(study_id, metric):
        return "every defect case's intact baseline peak is 0"
    return store.amplification_reason(study_id, metric)


def print_summary(store: Backend, study_id: str, metrics: list[str] | None, tables: bool) -> None:
    """Per quantity the worst amplification over every span, point, side and void (service/db/queries.py:
    amplification_summary), the governing one and the factors' warnings; with `metrics`, the worst of each of
    those metrics instead; every table if asked."""
    summary = store.amplification_summary(study_id) if metrics is None else None
    if tables:
        for metric in metrics or [r["metric"] for r in summary["quantities"]]:
            rows = store.amplification(study_id, metric)
            print_amplification(rows, metric, reason=None if rows else store.amplification_reason(study_id, metric))
        return
    marks = WarningMarks()
    if summary is None:
        table = Table("quantity", "worst amplification", "case", "peak", "intact peak", "warnings",
                      title="Worst amplification (defect peak / intact baseline peak) per metric", title_justify="left")
        for metric, row in worst_amplifications(store, study_id, metrics or []):
            if row is None:
                table.add_row(quantity(metric), "-", _no_factor_reason(store, study_id, metric), "", "", "")
                continue
            table.add_row(quantity(metric), f"{row['amplification']:.3f}", _case_text(row),
                          with_unit(metric, row["peak"]), with_unit(metric, row["baseline_peak"]),
                          marks(row.get("warnings")))
        console.print(table)
        marks.print()
        return
    if not summary["quantities"]:
        console.print("no amplification factors yet (defect cases and their intact baselines must have succeeded "
                      "with a non-zero intact peak)")
    else:
        table = Table("quantity", "worst amplification", "where (metric)", "case", "peak", "intact peak", "warnings",
                      title="Worst amplification (defect peak / intact baseline peak) per quantity, over every span, "
                            "point, side and void", title_justify="left")
        for row in summary["quantities"]:
            metric = row["metric"]
            unit = metric_label(metric)[1]
            where = f"{row['location']} ({metric})" if row["location"] else metric
            table.add_row(f"{row['quantity']} ({unit})", f"{row['amplification']:.3f}", where, _case_text(row),
                          with_unit(metric, row["peak"]), with_unit(metric, row["baseline_peak"]),
                          marks(row.get("warnings")))
        console.print(table)
        g = summary["governing"]
        console.print(f"governing: {g['quantity'][:1].lower() + g['quantity'][1:]}"
                      + (f", {g['location']}" if g["location"] else "")
                      + f" ({g['metric']}), {g['amplification']:.3f} × the intact peak in {_case_text(g)}",
                      highlight=False, soft_wrap=True)
        marks.print()
    if summary["without_factor"]:
        console.print(f"no factor (intact peaks 0 or not recorded): {', '.join(summary['without_factor'])}",
                      highlight=False, soft_wrap=True)


def _follow(settings, study_id: str, label: str, tick=None) -> dict:
    """Progress bar until the study is finished; returns its summary. `tick()` is called every
    TTBI_HEARTBEAT_SECONDS meanwhile (the local run's lease)."""
    from .db.models import Study
    from .db.queries import study_summary
    from .db.session import session_scope

    next_tick = time.monotonic()
    with Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                  TextColumn("{task.fields[counts]}"), TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task(label, total=1.0, counts="")
        while True:
            if tick is not None and time.monotonic() >= next_tick:
                tick()
                next_tick = time.monotonic() + settings.heartbeat_seconds
            with session_scope(settings.database_url) as session:
                s = study_summary(session, session.get(Study, study_id))
            bar.update(task, completed=s["progress"], counts=counts_text(s["counts"]))
            if s["state"] in FINISHED:
                return s
            time.sleep(0.5)


class Terminated(Exception):
    """SIGTERM or SIGHUP while `ttbi run` computes: stop the pool like Ctrl-C does."""


def _raise_terminated(signum: int, _frame: Any) -> None:
    raise Terminated(signal.Signals(signum).name)


def _run_pool(settings, study_id: str, start, local_run: str) -> dict:
    """Run `start(executor)` and follow the study to its end in a local process pool that runs only the cases of
    studies owned by `local_run` (this process); its lease on the study is renewed meanwhile and released at the end.
    Ctrl-C, SIGTERM and SIGHUP stop the pool's processes (finished cases stay stored, the next run resumes); a study
    another process runs is refused with one line."""
    from .executor import LocalExecutor
    from .studies import LocalLease, StudyBusy

    previous = {s: signal.signal(s, _raise_terminated) for s in (signal.SIGTERM, signal.SIGHUP)}
    executor = None
    lease = LocalLease(settings, study_id, local_run)
    try:
        executor = LocalExecutor(settings, local_run)
        start(executor)
        summary = _follow(settings, study_id, "cases", tick=lambda: lease.renew(executor))
        # The study ended in the store: its cases' processes are returning their results (a signal meanwhile
        # stops them at once, below).
        executor.close(grace_seconds=10.0)
        executor = None
        return summary
    except (KeyboardInterrupt, Terminated) as stop:
        if executor is not None:
            executor.close()
            executor = None
        err.print(f"{'interrupted' if isinstance(stop, KeyboardInterrupt) else 'terminated (' + str(stop) + ')'}: "
                  "finished cases are stored; run the same command again to resume")
        raise typer.Exit(130 if isinstance(stop, KeyboardInterrupt) else 143) from None
    except StudyBusy as busy:
        if executor is not None:
            executor.close()
            executor = None
        fail(str(busy))
    finally:
        if executor is not None:  # an error: stop the pool's processes
            executor.close()
        with contextlib.suppress(Exception):  # the store unreachable: the lease lapses with this process instead
            lease.release()
        for s, handler in previous.items():
            signal.signal(s, handler)


@app.command()
def run(
    study_file: Annotated[Path, typer.Argument(help="Study YAML")],
    database: DatabaseOpt = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: the cores of this machine)")] = None,
    metric: Annotated[list[str] | None, typer.Option(help="Metrics of the summary (default: the main ones)")] = None,
    plots: Annotated[Path | None, typer.Option(help="Write the standard figures here (PNG); '' for none")] = Path("plots"),
    tables: Annotated[bool, typer.Option("--tables", help="Print the full amplification table of every metric")] = False,
    new: Annotated[bool, typer.Option("--new", help="A new study even if this file already ran (identical cases "
                                                    "are reused, not recomputed)")] = False,
    resume: Annotated[bool, typer.Option("--resume", help="Carry on this file's study with its cancelled cases (an "
                                                          "interrupted study resumes without it)")] = False,
) -> None:
    """Run a study on this machine (SQLite + local processes), then print the worst amplification per metric.

    Interrupt with Ctrl-C and run again: the same study resumes, finished cases are not recomputed. Running a
    finished study file again shows that study (add --new for a new one); a cancelled one resumes with --resume.
    The study's cases belong to this run: a server on the same store does not run them, and a second 'ttbi run'
    of the file while this one lives is refused. Exit code 1 if a case failed, 3 if the study was cancelled.
    Example: ttbi run examples/paper_section4.yaml
    """
    from .db.queries import same_study
    from .db.session import session_scope
    from .runner import claimant
    from .studies import requeue_and_hand_over, resume_study, submit_study
    from .study import StudyError, names_of_models

    if new and resume:
        fail("--new and --resume: give one (--new starts another study, --resume carries on this file's study)")
    settings, definition, specs = _expand_file(study_file, database, workers)
    figures = plots is not None and str(plots) not in ("", ".")
    from .paths import name_slug, study_dir_name

    if figures:  # checked before the run, not after it (a name without a usable slug: a folder named by the id)
        _output_dir(plots / (name_slug(definition.name) or "study"))
    valid, _ = names_of_models(s.model for s in specs)
    if metric:  # before any case runs: an unknown name is an error listing the valid ones, not an empty table
        from solver.registry import UnknownMetricError, check_names

        try:
            check_names(metric, valid, "metric")
        except UnknownMetricError as error:
            fail(f"--metric: {error}")
    metrics = metric or None  # None: every quantity of the study (amplification_summary)
    require_schema(settings.database_url, create_new_sqlite=True)
    with session_scope(settings.database_url) as session:
        previous = None if new else same_study(session, definition)
        previous = previous and (previous.id, previous.state, previous.finished_at)
    me = claimant()  # this process: the owner of the study's cases while it runs
    resumed_cancelled = bool(resume and previous and previous[1] == "cancelled")
    if previous and previous[1] in FINISHED and not resumed_cancelled:
        study_id = previous[0]
        console.print(f"study [bold]{definition.name}[/] ({study_id}) already ran: {previous[1]} "
                      f"{moment(previous[2])}; showing it (--new runs it again as a new study"
                      f"{', --resume runs its cancelled cases' if previous[1] == 'cancelled' else ''})", highlight=False)
        store = LocalBackend(settings)
        s = store.study(study_id)
    else:
        if previous:  # an interrupted (or, with --resume, cancelled) run of the same study: carry on
            study_id = previous[0]

            def start(executor) -> None:
                left = len(requeue_and_hand_over(settings, executor, resume_study, study_id, me,
                                                 cancelled=resumed_cancelled))
                console.print(f"resuming study [bold]{definition.name}[/] ({study_id}): {left} case(s) left",
                              highlight=False)
        else:
            try:
                study_id = submit_study(settings, definition, None, local_run=me)
            except StudyError as error:
                fail(f"{study_file}: {error}")

            def start(executor) -> None:
                from .db.queries import queued_cases

                with session_scope(settings.database_url) as session:
                    queued = queued_cases(session, study_id)
                executor.submit(queued)
        console.print(f"study [bold]{definition.name}[/] ({study_id}): {len(specs)} cases on {settings.workers} "
                      "worker process(es)", highlight=False)
        s = _run_pool(settings, study_id, start, me)
        store = LocalBackend(settings)
    hslm = all(((spec.model.get("train") or {}).get("vehicle") or {}).get("kind") == "hslm_a" for spec in specs)
    if hslm:  # an EN 1991-2 check: its summary, not amplification factors (it has no defect cases)
        _print_en1991_verdict(settings.database_url, study_id)
    else:
        print_summary(store, study_id, metrics, tables)
    _print_warnings(store.warnings(study_id), s["total"])
    if figures:
        from .db.models import Study
        from .paths import write_error
        from .plots import write_standard_plots

        # Never a path from the name: one safe component under plots/ (service/paths.py), or the id.
        figure_dir = plots / study_dir_name(definition.name, study_id)
        with session_scope(settings.database_url) as session:
            try:
                written = write_standard_plots(session, session.get(Study, study_id), figure_dir)
            except OSError as error:  # checked before the run; a disk filled since is still one line
                fail(str(write_error(figure_dir, error)))
        if written:
            console.print(f"figures: {len(written)} PNG files in {figure_dir}/ "
                          f"({', '.join(sorted({p.name.split('-')[0] for p in written}))}; any other: "
                          f"ttbi plot {study_id[:8]} speed|sleepers|heatmap|history --metric M)", highlight=False)
    console.print(f"study {definition.name} ({study_id}): {s['state']}; {s['total']} cases: {counts_text(s['counts'])}; "
                  f"store {safe_url(settings.database_url)}", highlight=False, soft_wrap=True)
    if hslm:
        console.print(f"more: ttbi en1991 {study_id} --envelope · ttbi results {study_id[:8]} · ttbi export "
                      f"{study_id[:8]} -o peaks.csv", highlight=False)
    else:
        console.print(f"more: ttbi results {study_id[:8]} · ttbi amplification {study_id[:8]} --metric M · ttbi "
                      f"export {study_id[:8]} -o peaks.csv{'' if tables else ' · ttbi run ... --tables'}",
                      highlight=False)
    if s["counts"]["failed"]:
        err.print(f"{s['counts']['failed']} case(s) failed: 'ttbi cases {study_id[:8]} --state failed' shows why, "
                  f"'ttbi retry {study_id[:8]}' runs them again")
    if s["state"] == "cancelled":
        again = f"ttbi run {study_file} --resume" + (f" --database {database}" if database else "")
        err.print(f"study cancelled: {s['counts']['cancelled']} case(s) not run; '{again}' runs them (or 'ttbi retry "
                  f"{study_id[:8]}', which also runs the failed ones)", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_CANCELLED)
    if s["counts"]["failed"]:
        raise typer.Exit(EXIT_FAILED)


def _print_en1991_verdict(url: str, study_id: str) -> None:
    """One line per variant of an HSLM-A study: the governing train and speed against the limit (ttbi en1991)."""
    from .db.models import Study
    from .db.session import session_scope
    from .en1991 import En1991Error, en1991_summary, variant_label

    with session_scope(url) as session:
        try:
            summary = en1991_summary(session, session.get(Study, study_id))
        except En1991Error as error:
            err.print(f"[yellow]EN 1991-2 summary:[/] {error}", highlight=False)
            return
    for variant in summary["variants"]:
        where = variant_label(variant)
        console.print(f"EN 1991-2{f' [{where}]' if where else ''}: governing {_governing_text(variant)} "
                      f"(limit {variant['limit']:g} m/s², {variant['deck_type']})", highlight=False)


def _governing_text(variant: dict) -> str:
    """The governing train and speed of an EN 1991-2 variant against its limit, with the verdict."""
    g = variant["governing"]
    return (f"{g['train']} at {g['speed_kmh']:.0f} km/h ({g['speed']:.2f} m/s): {g['acceleration']:.3f} m/s² = "
            f"{g['utilisation']:.2f} × the limit -> " + ("[bold green]pass[/]" if variant["ok"] else "[bold red]FAIL[/]"))


@app.command()
def validate(
    study_file: Annotated[Path, typer.Argument(help="Study YAML")],
    database: DatabaseOpt = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes the estimate assumes (default: cores)")] = None,
) -> None:
    """Check a study without running it: its cases, time steps and an estimate of its run time.

    Example: ttbi validate examples/paper_section4.yaml
    """
    from solver import Model

    settings, definition, specs = _expand_file(study_file, database, workers)
    models = [Model.model_validate(s.model) for s in specs]
    steps = [m.step_count() for m in models]
    step_sizes = sorted({m.time_step for m in models})
    coarse = {w["message"] for m in models for w in m.discretization_warnings()}
    added = sum(s.added_baseline for s in specs)
    baselines = sum(s.is_baseline for s in specs)
    console.print(f"{study_file}: study '{definition.name}' is valid", highlight=False)
    console.print(f"cases: {len(specs)} ({baselines} intact baselines, {added} of them added; "
                  f"{len(specs) - baselines} defect cases)", highlight=False)
    console.print(f"time steps: {sum(steps):,} in all, {min(steps):,} to {max(steps):,} per case, step "
                  + " / ".join(f"{number(dt * 1e6)} µs" for dt in step_sizes), highlight=False)
    _print_estimate(settings, definition, specs, steps)
    _print_warnings(Counter(coarse))
    _print_layouts(definition, models)


MAX_LAYOUTS_SHOWN = 3  # distinct layouts `validate` prints (axes that move the bridge or points make more)


def _given_paths(definition) -> set[str]:
    """Dotted model fields the study sets (in its base or as an axis, with the fields of a mapping's values)."""
    found: set[str] = set()

    def walk(data: object, prefix: str) -> None:
        if isinstance(data, dict):
            for key, value in data.items():
                path = f"{prefix}{key}"
                found.add(path)
                walk(value, path + ".")

    walk(definition.base, "")
    for path, values in definition.axes.items():
        found.add(path)
        for value in values.values() if isinstance(values, dict) else values:
            walk(value, path + ".")
    return found


def _print_layouts(definition, models: list) -> None:
    """Where the section of interest, the spans and the output points are, per distinct layout of the cases."""
    from solver.layout import layout_lines

    given = _given_paths(definition)
    layouts = list(dict.fromkeys(tuple(layout_lines(m, given)) for m in models))
    for k, lines in enumerate(layouts[:MAX_LAYOUTS_SHOWN], start=1):
        console.print("layout" + (f" {k} of {len(layouts)}" if len(layouts) > 1 else "") + ":", highlight=False)
        for line in lines:
            console.print(f"  {line}", highlight=False, soft_wrap=True)
    if len(layouts) > MAX_LAYOUTS_SHOWN:
        console.print(f"  … and {len(layouts) - MAX_LAYOUTS_SHOWN} more layouts", highlight=False)


def _print_estimate(settings, definition, specs: list, steps: list[int]) -> None:
    """The run time from stored cases of the same vehicle kind and DOF count (service/estimate.py)."""
    from sqlalchemy.exc import SQLAlchemyError

    from .estimate import estimate

    url = settings.database_url
    found = None
    if not url.startswith("sqlite:///") or Path(url.removeprefix("sqlite:///")).exists():
        from .db.session import session_scope

        try:
            with session_scope(url) as session:
                found = estimate(specs, steps, session, definition.force)
        except SQLAlchemyError:  # an empty or foreign database: no stored cases, the default rate
            found = None
    store = found is not None
    found = found or estimate(specs, steps, None, definition.force)
    reused = (f"{found.reused} case(s) identical to stored ones are reused and take no time" if found.reused else
              "no case is identical to a stored one")
    if definition.force:
        reused = "force: true, every case is computed"
    if not found.computed:
        console.print(f"estimated time: none: all {found.reused} cases are identical to stored ones and are reused",
                      highlight=False, soft_wrap=True)
        return
    console.print(f"estimated time: {duration(found.wall_seconds(settings.workers))} on {settings.workers} worker "
                  f"process(es) ({duration(found.seconds)} of computing for {found.computed} case(s); {reused})",
                  highlight=False, soft_wrap=True)
    for kind, rate in found.rates.items():
        source = (f"the median of {rate.measured_cases} stored case(s) of this kind in {safe_url(url)}"
                  if rate.measured_cases else "the default case's rate on this machine (benchmarks/solver_bench.py); "
                  f"no stored case of this kind{'' if store else ' (no store)'}")
        console.print(f"  {kind}: {found.cases_of[kind]} case(s) at {number(rate.seconds_per_step * 1e3)} ms per step, "
                      f"{source}", highlight=False, soft_wrap=True)


@app.command()
def submit(study_file: Annotated[Path, typer.Argument(help="Study YAML")],
           server: ServerOpt = None, token: TokenOpt = None) -> None:
    """Submit a study to a running server. Example: ttbi submit study.yaml --server http://host:8000"""
    definition = _load_study(study_file)
    with backend(server or os.environ.get("TTBI_SERVER") or "http://127.0.0.1:8000", None, token) as store:
        response = store.client.post("/api/v1/studies", json=definition.model_dump(mode="json"))
        body = store._check(response, "/api/v1/studies")
    console.print(body["id"])


@app.command()
def studies(name: Annotated[str | None, typer.Option(help="Only studies whose name contains this")] = None,
            limit: Annotated[int, typer.Option(help="At most this many, newest first")] = 50,
            as_json: JsonOpt = False, server: ServerOpt = None, database: DatabaseOpt = None,
            token: TokenOpt = None) -> None:
    """List studies, newest first (id, name, state, progress, created). Example: ttbi studies --name paper"""
    with backend(server, database, token) as store:
        items = store.studies(name, limit)
    if as_json:
        print(json.dumps(items, indent=2, default=str))
        return
    if not items:
        console.print(f"no studies in {store.where}")
        return
    table = Table("id", "name", "state", "progress", "cases", "created", "finished", title=f"studies in {store.where}",
                  title_justify="left")
    for s in items:
        table.add_row(s["id"], s["name"], s["state"], f"{s['progress']:.0%}", str(s["total"]), moment(s["created_at"]),
                      moment(s["finished_at"]))
    console.print(table)


def _status_line(s: dict) -> str:
    eta = s.get("eta_seconds")
    return (f"{s['name']} ({s['id'][:8]}): {s['state']} {s['progress']:.1%}; {s['total']} cases: "
            f"{counts_text(s['counts'])}" + (f"; eta {duration(eta)}" if eta is not None else ""))


@app.command()
def status(study_id: Annotated[str | None, typer.Argument(help="Study id or its start (default: list studies)")] = None,
           watch: Annotated[bool, typer.Option(help="Print a line every 2 s until the study is finished")] = False,
           as_json: JsonOpt = False, server: ServerOpt = None, database: DatabaseOpt = None,
           token: TokenOpt = None) -> None:
    """Show one study: state, progress, counts, ETA. Example: ttbi status 3f2a --watch"""
    if study_id is None:
        studies(None, 50, as_json, server, database, token)
        return
    with backend(server, database, token) as store:
        while True:
            s = store.study(study_id)
            if as_json:
                print(json.dumps(s, indent=2, default=str))
                return
            console.print(_status_line(s), highlight=False, soft_wrap=True)
            if not watch or s["state"] in FINISHED:
                return
            time.sleep(2)


@app.command()
def cases(study_id: Annotated[str, typer.Argument(help="Study id or its start")],
          state: Annotated[str | None, typer.Option(help="Only these states (comma-separated), e.g. failed")] = None,
          as_csv: CsvOpt = False, as_json: JsonOpt = False, out: OutOpt = None,
          server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """The cases of a study with their states, parameters and times. Example: ttbi cases ID --state failed"""
    from .db.models import CASE_STATES
    from .filters import FilterError, check_states

    try:  # a typo is an error listing the states, not "0 cases"
        check_states("--state", state, CASE_STATES)
    except FilterError as error:
        fail(str(error))
    _output_file(out)
    with backend(server, database, token) as store:
        items = store.cases(study_id, state)
    axes = _axes_of(items)
    if as_json:
        _emit(json.dumps(items, indent=2, default=str) + "\n", out)
        return
    if as_csv:
        _emit(_csv(["case_id", "state", *axes, "speed [m/s]", "defect", "is_baseline", "baseline_case_id",
                    "wall_time [s]", "error"],
                   [[c["id"], c["state"], *(c["params"].get(a, "") for a in axes), c["speed"], c["defect"],
                     c["is_baseline"], c["baseline_case_id"], c["wall_time"], c["error"]] for c in items]), out)
        return
    table = Table("case", "state", *(_axis_title(a) for a in axes), "wall time", "error",
                  title=f"{len(items)} cases" + (f" ({state})" if state else ""), title_justify="left")
    for c in items:
        table.add_row(c["id"][:8], c["state"], *(_short(c["params"].get(a, "")) for a in axes),
                      "-" if c["wall_time"] is None else f"{c['wall_time']:.2f} s", (c["error"] or "")[:80])
    console.print(table)


def _metrics_of(store: Backend, study_id: str, wanted: list[str] | None, default: list[str] | None) -> list[str]:
    """The study's peak names (from its definition, solver/registry.py); `wanted` checked against them."""
    from solver.registry import UnknownMetricError, check_names

    from .study import StudyDefinition, StudyError, expand, names_of_models

    try:
        definition = StudyDefinition.model_validate(store.study(study_id)["definition"])
        valid, _ = names_of_models(s.model for s in expand(definition, 10**9, 10**12))
    except (ValidationError, StudyError):
        # A study stored before types were strict (e.g. "100" for a speed): the names of its stored peaks.
        valid = sorted({name for peaks in store.peaks(study_id, None).values() for name in peaks})
    if wanted:
        try:
            check_names(wanted, valid, "metric")
        except UnknownMetricError as error:
            fail(f"--metric: {error}")
        return wanted
    return valid if default is None else [m for m in default if m in valid]


@app.command()
def results(study_id: Annotated[str, typer.Argument(help="Study id or its start")],
            metric: Annotated[list[str] | None, typer.Option(help="Metrics (repeatable; default: the metric of each "
                                                                  "quantity's worst factor, as the run summary, else "
                                                                  "the main ones)")] = None,
            as_csv: CsvOpt = False, as_json: JsonOpt = False, out: OutOpt = None,
            server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """Peaks of every case of a study, with units. Example: ttbi results ID --metric wheel_rail_force_vertical_left_A"""
    _output_file(out)
    with backend(server, database, token) as store:
        worst = [] if metric else [r["metric"] for r in store.amplification_summary(study_id)["quantities"]]
        metrics = _metrics_of(store, study_id, metric, worst or SUMMARY_METRICS)
        items = store.cases(study_id)
        peaks = store.peaks(study_id, metrics)
        warnings = store.warnings(study_id)
    _print_warnings(warnings, len(items))
    _peak_table(items, peaks, metrics, as_csv, as_json, out)


def _peak_table(items: list[dict], peaks: dict, metrics: list[str], as_csv: bool, as_json: bool,
                out: Path | None) -> None:
    axes = _axes_of(items)
    if as_json:
        units = {}
        for m in metrics:
            units[m] = si_header(m).rsplit(" ", 1)[1].strip("[]")
        body = {"units": units, "items": [{"case_id": c["id"], "state": c["state"], "params": c["params"],
                                           "speed": c["speed"], "defect": c["defect"],
                                           "peaks": {m: peaks.get(c["id"], {}).get(m) for m in metrics}}
                                          for c in items]}
        _emit(json.dumps(body, indent=2) + "\n", out)
        return
    if as_csv:
        _emit(_csv(["case_id", "state", *axes, "speed [m/s]", "defect", "baseline_case_id", "wall_time [s]",
                    *(si_header(m) for m in metrics)],
                   [[c["id"], c["state"], *(c["params"].get(a, "") for a in axes), c["speed"], c["defect"],
                     c["baseline_case_id"], c["wall_time"], *(peaks.get(c["id"], {}).get(m) for m in metrics)]
                    for c in items]), out)
        return
    table = Table("case", "state", *(_axis_title(a) for a in axes), *(quantity(m) for m in metrics),
                  title="Peaks (maximum |value| of each metric, docs/metrics.md)", title_justify="left")
    for c in items:
        table.add_row(c["id"][:8], c["state"], *(_short(c["params"].get(a, "")) for a in axes),
                      *(with_unit(m, peaks.get(c["id"], {}).get(m)) for m in metrics))
    console.print(table)


@app.command()
def export(study_id: Annotated[str, typer.Argument(help="Study id or its start")],
           out: Annotated[Path | None, typer.Option("--out", "-o", help="CSV file (default: NAME-ID.csv; - for the "
                                                                        "terminal)")] = None,
           server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """Every case of a study with its parameters and every peak, as CSV (SI units in the header).

    Example: ttbi export ID -o peaks.csv
    """
    _output_file(out)
    with backend(server, database, token) as store:
        study = store.study(study_id)
        if out is None:  # NAME-ID.csv here, checked before the peaks are read
            from .paths import name_slug

            out = Path(f"{name_slug(study['name']) or 'study'}-{study['id'][:8]}.csv")  # never a path from the name
            _output_file(out)
        metrics = _metrics_of(store, study_id, None, None)
        items = store.cases(study_id)
        peaks = store.peaks(study_id, None)
    _peak_table(items, peaks, metrics, True, False, None if str(out) == "-" else out)


@app.command("amplification")
def amplification_cmd(study_id: Annotated[str, typer.Argument(help="Study id or its start")],
                      metric: Annotated[str | None, typer.Option(help="Metric name (docs/metrics.md; default: the "
                                                                      "study's governing metric)")] = None,
                      as_csv: CsvOpt = False, as_json: JsonOpt = False, out: OutOpt = None,
                      server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """Amplification factors (defect peak / intact peak) of a study.

    Example: ttbi amplification ID --metric rail_acceleration_vertical_left_A
    """
    _output_file(out)
    with backend(server, database, token) as store:
        metric = metric or store.amplification_summary(study_id)["metric"]
        if metric is None:
            fail(f"study {study_id} has no peaks yet: give --metric (docs/metrics.md) once cases have succeeded")
        _metrics_of(store, study_id, [metric], None)
        rows = store.amplification(study_id, metric)
        reason = None if rows else store.amplification_reason(study_id, metric)
    if as_json:
        _emit(json.dumps({"metric": metric, "unit": si_header(metric).rsplit(" ", 1)[1].strip("[]"), "items": rows,
                          **({"reason": reason} if reason else {})}, indent=2) + "\n", out)
    elif as_csv:
        _emit(amplification_csv(rows, metric), out)
    else:
        print_amplification(rows, metric, reason=reason)


@app.command()
def cancel(study_id: Annotated[str, typer.Argument(help="Study id or its start")],
           server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """Cancel a study: queued cases at once, running ones at their next progress check. Example: ttbi cancel ID"""
    with backend(server, database, token) as store:
        store.cancel(study_id)
        console.print(_status_line(store.study(study_id)), highlight=False, soft_wrap=True)


@app.command()
def retry(study_id: Annotated[str, typer.Argument(help="Study id or its start")],
          workers: Annotated[int | None, typer.Option(help="Local: worker processes (default: cores)")] = None,
          server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """Run the failed and cancelled cases of a study again: on the server, or here in local processes (which then
    own the study: the unfinished cases of a stopped run come along). Refused while another process runs the study.
    Exit code 1 if a case failed again, 3 if the study was cancelled meanwhile. Example: ttbi retry ID"""
    with backend(server, database, token) as store:
        if isinstance(store, ServerBackend):
            console.print(f"{store.retry(study_id)} failed or cancelled case(s) queued again on {store.where}")
            return
        settings = _embedded_settings(database, workers)
        study_id = store.resolve(study_id)
        todo = Counter(c["state"] for c in store.cases(study_id, "failed,cancelled,queued,running"))
    if not todo:
        console.print("no failed or cancelled cases to retry")
        return
    from .runner import claimant

    me = claimant()

    def start(executor) -> None:
        from .studies import requeue_and_hand_over, retry_study

        n = len(requeue_and_hand_over(settings, executor, retry_study, study_id, me))
        kinds = {"failed": todo["failed"], "cancelled": todo["cancelled"]}
        kinds["unfinished"] = n - sum(kinds.values())  # a stopped run's queued and lost cases, taken over
        console.print(f"retrying {n} case(s): " + ", ".join(f"{v} {k}" for k, v in kinds.items() if v > 0))

    s = _run_pool(settings, study_id, start, me)
    console.print(_status_line(s), highlight=False, soft_wrap=True)
    if s["state"] == "cancelled":
        raise typer.Exit(EXIT_CANCELLED)
    if s["counts"]["failed"]:
        raise typer.Exit(EXIT_FAILED)


@app.command()
def plot(
    study_id: Annotated[str, typer.Argument(help="Study id or its start (printed by ttbi run / ttbi submit)")],
    kind: Annotated[str, typer.Argument(help="speed | sleepers | heatmap | history | en1991_envelope | "
                                             "en1991_factor")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file, .png or .svg")] = None,
    metric: Annotated[str | None, typer.Option(help="Metric (docs/metrics.md; default: the study's governing "
                                                    "metric)")] = None,
    speed: Annotated[float | None, typer.Option(help="sleepers: speed of the cases, m/s (default: highest)")] = None,
    x_axis: Annotated[str, typer.Option(help="heatmap: axis along x")] = "train.speed",
    y_axis: Annotated[str, typer.Option(help="heatmap: axis along y")] = "unsupported_sleepers",
    case_id: Annotated[str | None, typer.Option("--case", help="history: defect case id (default: the worst)")] = None,
    channel: Annotated[str | None, typer.Option(help="history: stored channel (default: the metric if stored, else "
                                                     "a stored channel of its quantity, else the first)")] = None,
    server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None,
) -> None:
    """Draw a figure of a study as PNG or SVG.

    Examples: ttbi plot ID speed --metric rail_acceleration_vertical_left_A -o speed.png;
    ttbi plot ID heatmap --metric bridge_acceleration_vertical_span1 -o heat.svg; ttbi plot ID history;
    ttbi plot ID en1991_envelope (HSLM-A studies: deck acceleration against speed with the limit)
    """
    from .plots import EN1991_KINDS

    metric_name = metric  # None: the study's default metric (the governing one, docs/study.md)
    out = out or Path(f"{kind}.png" if kind in EN1991_KINDS or not metric_name else f"{kind}-{metric_name}.png")
    fmt = out.suffix.lstrip(".").lower()
    if fmt not in ("png", "svg"):
        fail(f"--out: '{out}' must end in .png or .svg")
    _output_file(out)
    params = {"metric": metric_name, "format": fmt, "speed": speed, "x_axis": x_axis, "y_axis": y_axis,
              "case": case_id, "channel": channel}
    with backend(server, database, token) as store:
        if isinstance(store, ServerBackend):
            response = store.client.get(f"/api/v1/studies/{study_id}/plots/{kind}",
                                        params={k: v for k, v in params.items() if v is not None})
            if response.status_code >= 400:
                store._check(response, f"/studies/{study_id}")
            data = response.content
        else:
            from .db.models import Study
            from .db.session import session_scope
            from .ids import AmbiguousId, case_id_of
            from .plots import PlotError, render_plot

            with session_scope(store.url) as session:
                study = session.get(Study, store.resolve(study_id))
                try:
                    if case_id is not None:  # its id or the start of it; an unknown one is named by the plot
                        case_id = case_id_of(session, case_id, study_id=study.id, field="case") or case_id
                    data = render_plot(session, study, kind, fmt, metric_name, speed, x_axis, y_axis, case_id,
                                       channel)
                except (PlotError, AmbiguousId) as error:
                    fail(f"--case: {error}" if isinstance(error, AmbiguousId) else str(error))
    _write(out, data)
    console.print(f"wrote {out}")


@app.command()
def delete(study_id: Annotated[str, typer.Argument(help="Study id (the whole id: deleting cannot be undone)")],
           yes: Annotated[bool, typer.Option("--yes", help="Confirm: deleting cannot be undone")] = False,
           server: ServerOpt = None, database: DatabaseOpt = None, token: TokenOpt = None) -> None:
    """Delete a study, its cases, peaks and series (results reused by other studies are kept).

    Example: ttbi delete 3f2a... --yes
    """
    if not yes:
        fail("deleting a study cannot be undone: add --yes to confirm")
    with backend(server, database, token) as store:
        if isinstance(store, ServerBackend):
            body = store._check(store.client.delete(f"/api/v1/studies/{study_id}", params={"confirm": "true"}),
                                f"/studies/{study_id}")
        else:
            if store.resolve(study_id) != study_id:
                fail(f"give the whole id to delete ({store.resolve(study_id)}?)")
            body = store.delete(study_id)
    console.print(f"deleted {study_id}: {body['cases']} cases; {body['results_kept_for_other_studies']} results "
                  "kept for other studies")


token_app = typer.Typer(help="API tokens: create, revoke, list (stored hashed; a secret is shown once).",
                         no_args_is_help=True)
app.add_typer(token_app, name="token")


def _store_url(database: str | None) -> str:
    from .config import Settings

    url = Settings().database_url if database is None else (database if "://" in database else f"sqlite:///{database}")
    require_schema(url)
    return url


@token_app.command("create")
def token_create(name: Annotated[str, typer.Option(help="Token name; it is the owner of the studies it creates")],
                 admin: Annotated[bool, typer.Option(help="May see every owner's studies")] = False,
                 database: DatabaseOpt = None) -> None:
    """Create a token and print its secret (once). Example: ttbi token create --name alice"""
    from .auth import TokenError, create_token
    from .db.session import session_scope

    try:
        with session_scope(_store_url(database)) as session:
            secret = create_token(session, name, admin)
    except TokenError as error:
        fail(str(error))
    print(secret)
    err.print(f"token '{name}'{' (admin)' if admin else ''} created; it is shown only now. Use it as "
              "'Authorization: Bearer <token>' or TTBI_TOKEN=<token>.")


@token_app.command("revoke")
def token_revoke(name: Annotated[str, typer.Argument(help="Token name")], database: DatabaseOpt = None) -> None:
    """Revoke a token at once. Example: ttbi token revoke alice"""
    from .auth import TokenError, revoke_token
    from .db.session import session_scope

    try:
        with session_scope(_store_url(database)) as session:
            revoke_token(session, name)
    except TokenError as error:
        fail(str(error))
    console.print(f"token '{name}' revoked")


@token_app.command("list")
def token_list(database: DatabaseOpt = None) -> None:
    """List tokens (names, prefixes, admin, revoked; never secrets). Example: ttbi token list"""
    from .auth import list_tokens
    from .db.session import session_scope

    with session_scope(_store_url(database)) as session:
        for t in list_tokens(session):
            state = f"revoked {t['revoked_at']:%Y-%m-%d %H:%M}" if t["revoked_at"] else "active"
            console.print(f"{t['name']:20} {t['prefix']}…  {'admin' if t['admin'] else 'user ':5}  {state}")


@app.command()
def serve(host: str = "127.0.0.1", port: int = 8000, workers: int = 1,
          auth: Annotated[bool, typer.Option(help="Require API tokens (always on for non-loopback addresses)")] = False
          ) -> None:
    """Start the API (embedded default: SQLite + local executor). Example: ttbi serve --port 8000

    Bound to a non-loopback address (e.g. --host 0.0.0.0) every /api/v1 route requires a bearer token
    (ttbi token create --name NAME); on loopback the API runs open unless --auth or TTBI_AUTH_REQUIRED=true.
    """
    import os

    import uvicorn

    from .config import get_settings

    settings = get_settings()
    require_schema(settings.database_url, create_new_sqlite=True)
    required = auth or settings.auth_required or host not in ("127.0.0.1", "localhost", "::1")
    os.environ["TTBI_AUTH_REQUIRED"] = "true" if required else "false"  # read by the app factory in each worker
    get_settings.cache_clear()
    if required:
        err.print("authentication: on (bearer tokens required; create one with 'ttbi token create --name NAME')")
    else:
        err.print("note: the API is open (no authentication) on loopback; use --auth to require tokens")
    uvicorn.run("service.api.app:app_from_env", factory=True, host=host, port=port, workers=workers)


@app.command()
def worker(concurrency: Annotated[int | None, typer.Option(help="Processes (default: cores)")] = None,
           name: Annotated[str, typer.Option("--name", "-n", help="Node name, unique per worker; %h is the host "
                                                                  "name")] = "worker@%h",
           loglevel: str = "INFO") -> None:
    """Start a Celery worker (needs TTBI_BROKER_URL and TTBI_DATABASE_URL). Example: ttbi worker -n w1@%h"""
    from worker.celery_app import app as celery_app

    args = ["worker", f"--loglevel={loglevel}", "-Q", "ttbi", "-n", name]
    if concurrency:
        args.append(f"--concurrency={concurrency}")
    celery_app.worker_main(args)


@app.command("worker-health")
def worker_health(name: Annotated[str, typer.Option("--name", "-n", help="The worker's node name (%h: this host's "
                                                                        "name)")] = "worker@%h",
                  timeout: Annotated[float, typer.Option(help="How long to wait for its answer, s")] = 10.0) -> None:
    """Health check of a worker on this host: exit 0 if it answers a ping through the broker, or if it is draining
    (a warm shutdown finishing its running cases, when it takes no message); exit 1 otherwise.

    Example: ttbi worker-health -n worker@%h
    """
    from celery.utils.nodenames import host_format

    from worker.health import check_worker

    healthy, text = check_worker(host_format(name), timeout)
    print(text)
    raise typer.Exit(0 if healthy else 1)


@app.command("warm-up")
def warm_up_cmd() -> None:
    """Compile the solver kernel into numba's cache (NUMBA_CACHE_DIR), once per release and host, so that workers
    start ready instead of compiling (docker-compose's migrate job runs it; run no two at once on one cache).

    Example: NUMBA_CACHE_DIR=/var/cache/ttbi/numba ttbi warm-up
    """
    from solver.warmup import warm_up

    seconds = warm_up()
    cache = os.environ.get("NUMBA_CACHE_DIR") or "numba's default cache (next to the package)"
    console.print(f"solver kernel ready in {seconds:.1f} s (cache: {cache})", highlight=False, soft_wrap=True)


WaitOpt = Annotated[float | None, typer.Option(help="Wait this long for the database to answer, s (default "
                                                   "TTBI_DATABASE_WAIT_SECONDS)")]


def _migrate(action: str, revision: str, wait: float | None) -> None:
    from alembic.util import CommandError

    import migrations

    from .config import get_settings
    from .db.wait import DatabaseUnavailable, wait_for_database

    settings = get_settings()
    try:
        wait_for_database(settings.database_url, settings.database_wait_seconds if wait is None else wait)
    except DatabaseUnavailable as error:
        fail(str(error))
    from sqlalchemy.exc import ProgrammingError

    try:
        getattr(migrations, action)(settings.database_url, revision)
    except CommandError as error:  # an unknown revision, or more steps back than there are
        fail(f"{action} to {revision}: {' '.join(str(error).split())}")
    except ProgrammingError as error:  # e.g. the application role, which may not change the schema
        reason = str(error.orig).strip().splitlines()[0]
        fail(f"{action} to {revision} on {safe_url(settings.database_url)}: {reason} (migrations run as the owner "
             "of the database, e.g. the migrate job's role)")
    current = migrations.current_revision(settings.database_url)
    console.print(f"database at {safe_url(settings.database_url)} is at revision {current or 'base (empty)'}",
                  highlight=False, soft_wrap=True)


@db_app.command("upgrade")
def db_upgrade(revision: Annotated[str, typer.Argument(help="Target revision")] = "head", wait: WaitOpt = None) -> None:
    """Run the migrations on TTBI_DATABASE_URL (SQLite or PostgreSQL), waiting for it to answer first. The only
    command that changes the schema: every other one refuses a database that is not at this version's revision.

    Example: ttbi db upgrade
    """
    _migrate("upgrade", revision, wait)


# ignore_unknown_options: "-1" is a step count, not an option (Click would otherwise reject it as one).
@db_app.command("downgrade", context_settings={"ignore_unknown_options": True})
def db_downgrade(revision: Annotated[str, typer.Argument(
                     help="Target: a revision (0002), base (no tables), or -N (N steps back)", metavar="REVISION")],
                 wait: WaitOpt = None) -> None:
    """Undo migrations down to REVISION (stop the API and the workers first; docs/operations.md, "Upgrades").

    Example: ttbi db downgrade -1
    """
    import re

    if revision.startswith("-") and not re.fullmatch(r"-[1-9][0-9]*", revision):
        fail(f"no such option: {revision} (REVISION is a revision such as 0002, base, or -N for N steps back)")
    _migrate("downgrade", revision, wait)


@app.command("en1991")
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
    from .db.models import Study
    from .db.session import session_scope
    from .en1991 import En1991Error, en1991_summary, variant_label
    from .ids import AmbiguousId, study_id_of
    from .plots import EN1991_KINDS, render_en1991

    if plots is not None:
        _output_dir(plots)
    url = _embedded_settings(database, None).database_url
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
                _write(path, render_en1991(study, summary["variants"], kind))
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
        console.print(f"governing: {_governing_text(variant)}")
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


@app.command("schema")
def schema_cmd(field: Annotated[str | None, typer.Argument(help="A field (track.length) or section (bridge, "
                                                                  "train.vehicle); default: every field")] = None
               ) -> None:
    """Model fields with type, unit, default, range and meaning (as docs/model-reference.md).

    Example: ttbi schema output.points
    """
    from solver.model_doc import UnknownFieldError, field_reference

    try:
        text = field_reference(field)
    except UnknownFieldError as error:
        fail(str(error))
    sys.stdout.write(text if text.endswith("\n") else text + "\n")


@app.command("metrics")
def metrics_cmd(pattern: Annotated[str | None, typer.Argument(help="A name (rail_seat_force_left_void1), a glob "
                                                                    "(rail_*) or part of a name; default: all")] = None
                ) -> None:
    """Metrics with unit, meaning, filter, window and standard (as docs/metrics.md).

    Example: ttbi metrics 'bridge_deck_*'
    """
    from solver.registry import UnknownMetricError, metric_reference

    try:
        text = metric_reference(pattern)
    except UnknownMetricError as error:
        fail(str(error))
    sys.stdout.write(text)


def main() -> None:  # pragma: no cover
    sys.exit(app())


if __name__ == "__main__":  # pragma: no cover
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
