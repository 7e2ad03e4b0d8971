"""The ttbi command line (Typer). Errors are one clear line and a non-zero exit code.

One module per job: format (output, numbers with units), backend (the local store or a server), files (the user's
YAML files, output files), summary (amplification tables), local (case, run, validate: computed here), store (the
commands on stored studies), stats (statistics and sensitivity of sampled studies), tokens, server (serve, worker,
worker-health, warm-up), db (migrations), en1991 and schema (model fields and metrics).
"""

from __future__ import annotations

import sys
from typing import Any

import typer
from pydantic import ValidationError

from ..config import SettingsError, settings_problem
from . import en1991, local, schema, server, stats, store
from .db import db_app
from .format import err
from .tokens import token_app


class _Cli(typer.Typer):
    """Typer app whose unreachable-server and unreachable-database errors are one line and exit code 2."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        import httpx
        from sqlalchemy.exc import OperationalError

        from ..db.session import set_application_name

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
app.add_typer(db_app, name="db")
app.command()(local.case)
app.command()(local.run)
app.command()(local.validate)
app.command()(store.submit)
app.command()(store.studies)
app.command()(store.status)
app.command()(store.cases)
app.command()(store.results)
app.command()(store.export)
app.command("amplification")(store.amplification_cmd)
app.command("stats")(stats.stats_cmd)
app.command("sensitivity")(stats.sensitivity_cmd)
app.command()(store.cancel)
app.command()(store.retry)
app.command()(store.extend)
app.command()(store.plot)
app.command()(store.delete)
app.add_typer(token_app, name="token")
app.command()(server.serve)
app.command()(server.worker)
app.command("worker-health")(server.worker_health)
app.command("warm-up")(server.warm_up_cmd)
app.command("en1991")(en1991.en1991_cmd)
app.command("schema")(schema.schema_cmd)
app.command("metrics")(schema.metrics_cmd)


def main() -> None:  # pragma: no cover
    sys.exit(app())
