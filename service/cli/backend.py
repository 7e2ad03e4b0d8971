"""Where a command reads: the local store (a SQLite file or a SQLAlchemy URL) or a server; the options that
choose it."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from ..backends import Backend, LocalBackend, NotFound, ServerBackend, ServerError
from .format import fail

ServerOpt = Annotated[str | None, typer.Option("--server", help="API base URL (default: TTBI_SERVER if set, else the "
                                                                "local store)")]
DatabaseOpt = Annotated[str | None, typer.Option("--database", help="Local store: SQLite file or SQLAlchemy URL "
                                                                    "(default: TTBI_DATABASE_URL, else ./ttbi.db)")]
TokenOpt = Annotated[str | None, typer.Option(envvar="TTBI_TOKEN", help="API token (with --server)")]
CsvOpt = Annotated[bool, typer.Option("--csv", help="CSV (SI units in the header) instead of a table")]
JsonOpt = Annotated[bool, typer.Option("--json", help="JSON (SI units) instead of a table")]
OutOpt = Annotated[Path | None, typer.Option("--out", "-o", help="Write to this file instead of the terminal")]


def embedded_settings(database: str | None, workers: int | None = None):
    from ..config import Settings

    overrides: dict[str, Any] = {"executor": "local"}
    if database:
        overrides["database_url"] = database if "://" in database else f"sqlite:///{database}"
    if workers:
        overrides["workers"] = workers
    return Settings(**overrides)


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
        settings = embedded_settings(database)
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
