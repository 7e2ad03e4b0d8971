"""Engine and session factory: PostgreSQL in production, SQLite (WAL, busy timeout) embedded."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker


def normalise_url(url: str) -> str:
    """Use psycopg 3 for plain postgresql:// URLs."""
    if url.startswith("postgresql://"):
        return "postgresql+psycopg://" + url[len("postgresql://") :]
    if url.startswith("postgres://"):
        return "postgresql+psycopg://" + url[len("postgres://") :]
    return url


_application_name = "ttbi"


def set_application_name(name: str) -> None:
    """Name this process's PostgreSQL connections (pg_stat_activity.application_name, the server's logs with %a),
    e.g. "ttbi-api host" or "ttbi-worker w1@host"; engines made afterwards use it."""
    global _application_name
    _application_name = name[:63]  # PostgreSQL keeps at most NAMEDATALEN - 1 bytes


def connect_args(url: str) -> dict:
    """The DBAPI connect arguments every engine of ttbi passes (PostgreSQL: the application name)."""
    return {"application_name": _application_name} if normalise_url(url).startswith("postgresql") else {}


SQLITE_MMAP_BYTES = 1 << 30  # the part of a SQLite store read through a memory map, bytes


def make_engine(url: str) -> Engine:
    url = normalise_url(url)
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_connection, _record) -> None:
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA busy_timeout=30000")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA synchronous=NORMAL")
            # Reads through a memory map instead of a read() per page: a study's rows are scattered over the file
            # (each case row carries its model), and the statistics of a 10 000-case study read most of them; the
            # join behind its factors takes 36-50 ms mapped against 54-245 ms (2026-12-25, 2-core AMD EPYC VM).
            # Address space only, up to the file's size; writes are unchanged.
            cursor.execute(f"PRAGMA mmap_size={SQLITE_MMAP_BYTES}")
            cursor.close()

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20, connect_args=connect_args(url))


@lru_cache(maxsize=8)
def session_factory(url: str) -> sessionmaker[Session]:
    return sessionmaker(make_engine(url), expire_on_commit=False)


@lru_cache(maxsize=8)
def guarded_session_factory(url: str, idle_in_transaction_seconds: float, lock_timeout_seconds: float
                            ) -> sessionmaker[Session]:
    """Sessions for work that must never stall others, nor be stalled: on PostgreSQL the server ends a transaction of
    theirs left idle this long (its process frozen or cut off: the row locks it holds are released), and a lock
    waited for this long fails the statement instead of waiting. SQLite: the plain factory (one host)."""
    url = normalise_url(url)
    if url.startswith("sqlite"):
        return session_factory(url)
    options = (f"-c idle_in_transaction_session_timeout={int(idle_in_transaction_seconds * 1000)} "
               f"-c lock_timeout={int(lock_timeout_seconds * 1000)}")
    engine = create_engine(url, pool_pre_ping=True, pool_size=2, max_overflow=2, connect_args={"options": options})
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def session_scope(url: str, factory: sessionmaker[Session] | None = None) -> Iterator[Session]:
    """One short transaction: commit on success, roll back on error (sessions of `factory` if given)."""
    session = (factory or session_factory(url))()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
