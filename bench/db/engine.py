"""Which results database, and a connection to it at this version's schema.

The database is, in order: ``--db URL``; the environment variable
``BENCH_DB_URL``; ``url:`` in the config file (``BENCH_CONFIG``, else
``~/.config/bench/database.yaml``); else the embedded default, a SQLite file
``bench.sqlite`` in the runs folder. ``none`` in any of them turns the
database off. A URL is SQLAlchemy's: ``sqlite:///PATH`` or
``postgresql+psycopg://USER@HOST:PORT/DBNAME`` (a password belongs in
libpq's password file, ``~/.pgpass``, not in the URL, which is printed).

:func:`open_database` upgrades an older schema in place (Alembic, one
migration after another, under a lock so that stations starting at once
take turns) and refuses a newer one: a database that a later version of
bench has migrated is not written by an earlier one.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

logging.getLogger("alembic").setLevel(logging.WARNING)  # its INFO lines (at import, too) are for developers, not a bench user

from alembic import command  # noqa: E402
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, InterfaceError, OperationalError, SQLAlchemyError
from sqlalchemy.pool import NullPool

from common.errors import BenchError

DEFAULT_NAME = "bench.sqlite"
ENV_URL, ENV_CONFIG = "BENCH_DB_URL", "BENCH_CONFIG"
OFF = "none"
CONNECT_TIMEOUT_S = 5  # a server that does not answer within this is down for this attempt
_LOCK_KEY = 0x62656E6368  # PostgreSQL advisory lock held while migrating ("bench")


class DatabaseError(BenchError):
    """The results database cannot be reached, read or written (the message
    says which and why). ``transient``: it may work if tried again (the
    server down or busy, a lock held too long), not a refusal of the data."""

    def __init__(self, message: str, transient: bool = False):
        super().__init__(message)
        self.transient = transient


def database_error(target, exc, doing: str = "") -> DatabaseError:
    """A :class:`DatabaseError` naming ``target`` for SQLAlchemy's ``exc``."""
    return DatabaseError(f"results database {target.shown}: {doing}{_reason(exc)}",
                         transient=isinstance(exc, (OperationalError, InterfaceError)))


@dataclass(frozen=True)
class Target:
    """The database to use: ``url`` (None: off) and where that choice came from."""

    url: str | None
    source: str

    @property
    def shown(self) -> str:
        """The URL without a password, for messages."""
        if not self.url:
            return OFF
        try:
            return make_url(self.url).render_as_string(hide_password=True)
        except (ArgumentError, ValueError):  # SQLAlchemy cannot read it: the password hidden by hand
            password = _password(self.url)
            return self.url.replace(password, "***") if password else self.url


def _password(url: str) -> str:
    """The password of ``scheme://user:password@host...`` as written ('' if none), found without parsing the rest."""
    _, _, rest = url.partition("://")
    credentials, at, _ = rest.rpartition("@")
    user, colon, password = credentials.partition(":")
    return password if at and colon else ""


def _config_file() -> Path:
    given = os.environ.get(ENV_CONFIG)
    return Path(given) if given else Path.home() / ".config" / "bench" / "database.yaml"


def resolve(option: str | None, runs_folder: str | Path) -> Target:
    """The database ``bench`` uses for runs in ``runs_folder`` (see the module docstring)."""
    if option:
        return Target(None if option == OFF else option, "--db")
    if os.environ.get(ENV_URL):
        url = os.environ[ENV_URL]
        return Target(None if url == OFF else url, ENV_URL)
    path = _config_file()
    if path.is_file():
        from common.yamlfile import load_file

        node = load_file(path)[0].mapping(("url",), ("url",))["url"]
        url = node.value
        if not isinstance(url, str) or not url.strip():
            raise node.error("expected a database URL (sqlite:///PATH, postgresql+psycopg://USER@HOST/DB) or none")
        return Target(None if url == OFF else url, str(path))
    return Target(f"sqlite:///{(Path(runs_folder) / DEFAULT_NAME).resolve()}", "default")


def _engine(url: str):
    try:
        if url.startswith("sqlite"):
            # BEGIN IMMEDIATE: a writer takes the lock when it starts, so two writers queue
            # (busy timeout) instead of one failing when it upgrades a read lock
            engine = create_engine(url, poolclass=NullPool, connect_args={"timeout": 30})

            @event.listens_for(engine, "connect")
            def _connect(dbapi_connection, _record):
                dbapi_connection.isolation_level = None
                dbapi_connection.execute("PRAGMA foreign_keys = ON")

            @event.listens_for(engine, "begin")
            def _begin(connection):
                # a reader (reading()) takes no write lock: it neither waits for a writer nor holds one up
                read_only = connection.get_execution_options().get(READ_ONLY)
                connection.exec_driver_sql("BEGIN" if read_only else "BEGIN IMMEDIATE")

            return engine
        return create_engine(url, poolclass=NullPool, connect_args={"connect_timeout": CONNECT_TIMEOUT_S})
    except (ArgumentError, ImportError, ValueError) as exc:
        shown = Target(url, "").shown
        # the driver's text may quote the URL, password and all: put the masked one in its place
        detail = str(exc).replace(url, shown)
        password = _password(url)
        if password:
            detail = detail.replace(password, "***")
        raise DatabaseError(f"database URL {shown!r}: {detail}") from None


READ_ONLY = "bench_read_only"


def reading(engine):
    """A connection of ``engine`` for reading only (context manager): on SQLite
    its transaction begins deferred, not with the write lock every other takes."""
    return engine.connect().execution_options(**{READ_ONLY: True})


def alembic_config(connection):
    config = Config()
    config.set_main_option("script_location", "bench.db:migrations")
    config.attributes["connection"] = connection
    return config


def known_revisions() -> list[str]:
    """This version's migrations, oldest first."""
    script = ScriptDirectory.from_config(alembic_config(None))
    return [s.revision for s in reversed(list(script.walk_revisions()))]


def stored_revision(connection) -> str | None:
    return MigrationContext.configure(connection).get_current_revision()


def open_database(target: Target):
    """An Engine on ``target`` at this version's schema (created or upgraded
    here). Raises :class:`DatabaseError` naming the database when it cannot
    be reached or its schema is newer than this version knows."""
    if target.url is None:
        raise DatabaseError("the results database is off (none)")
    if target.url.startswith("sqlite:///"):
        folder = Path(target.url[len("sqlite:///"):]).parent
        if not folder.is_dir():
            raise DatabaseError(f"results database {target.shown}: the folder {folder} does not exist")
    engine = _engine(target.url)
    known = known_revisions()

    def check(current: str | None) -> None:
        if current is not None and current not in known:
            raise DatabaseError(
                f"results database {target.shown}: its schema is at revision {current}, newer than this version "
                f"of bench knows (up to {known[-1]}); use a newer bench with it, or another database (--db)")

    try:
        with reading(engine) as connection:  # the usual case, at this version's schema: no write lock taken
            current = stored_revision(connection)
        check(current)
        if current != known[-1]:
            with engine.begin() as connection:
                if engine.dialect.name == "postgresql":
                    connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_LOCK_KEY})")
                current = stored_revision(connection)  # again, under the lock: another station may have migrated it
                check(current)
                if current != known[-1]:
                    command.upgrade(alembic_config(connection), "head")
    except SQLAlchemyError as exc:
        engine.dispose()
        raise database_error(target, exc) from None
    return engine


def _reason(exc) -> str:
    """The driver's own first line, without SQLAlchemy's boilerplate."""
    original = getattr(exc, "orig", None) or exc
    text = str(original).strip().splitlines()
    return text[0] if text else type(original).__name__
