"""ttbi token create / revoke / list: the API's bearer tokens (stored hashed; a secret is shown once)."""

from __future__ import annotations

from typing import Annotated

import typer

from .backend import DatabaseOpt, require_schema
from .format import console, err, fail

token_app = typer.Typer(help="API tokens: create, revoke, list (stored hashed; a secret is shown once).",
                         no_args_is_help=True)


def _store_url(database: str | None) -> str:
    from ..config import Settings

    url = Settings().database_url if database is None else (database if "://" in database else f"sqlite:///{database}")
    require_schema(url)
    return url


@token_app.command("create")
def token_create(name: Annotated[str, typer.Option(help="Token name; it is the owner of the studies it creates")],
                 admin: Annotated[bool, typer.Option(help="May see every owner's studies")] = False,
                 database: DatabaseOpt = None) -> None:
    """Create a token and print its secret (once). Example: ttbi token create --name alice"""
    from ..auth import TokenError, create_token
    from ..db.session import session_scope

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
    from ..auth import TokenError, revoke_token
    from ..db.session import session_scope

    try:
        with session_scope(_store_url(database)) as session:
            revoke_token(session, name)
    except TokenError as error:
        fail(str(error))
    console.print(f"token '{name}' revoked")


@token_app.command("list")
def token_list(database: DatabaseOpt = None) -> None:
    """List tokens (names, prefixes, admin, revoked; never secrets). Example: ttbi token list"""
    from ..auth import list_tokens
    from ..db.session import session_scope

    with session_scope(_store_url(database)) as session:
        for t in list_tokens(session):
            state = f"revoked {t['revoked_at']:%Y-%m-%d %H:%M}" if t["revoked_at"] else "active"
            console.print(f"{t['name']:20} {t['prefix']}…  {'admin' if t['admin'] else 'user ':5}  {state}")
