"""ttbi db upgrade / downgrade: the store's migrations."""

from __future__ import annotations

from typing import Annotated

import typer

from ..config import safe_url
from .format import console, fail

db_app = typer.Typer(help="Database maintenance.")
WaitOpt = Annotated[float | None, typer.Option(help="Wait this long for the database to answer, s (default "
                                                   "TTBI_DATABASE_WAIT_SECONDS)")]


def _migrate(action: str, revision: str, wait: float | None) -> None:
    from alembic.util import CommandError

    import migrations

    from ..config import get_settings
    from ..db.wait import DatabaseUnavailable, wait_for_database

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
