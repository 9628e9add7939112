"""Alembic environment: one metadata for every domain, SQLite (batch mode) and PostgreSQL.

The URL comes, first match wins, from ``-x url=...``, from ``sqlalchemy.url`` set on the config
by code (:func:`services.db.migrate.upgrade`), or from LAQA settings. Domain model modules are
imported so autogenerate sees their tables; a domain not built yet is skipped.
"""

from __future__ import annotations

import importlib
import pkgutil

from alembic import context
from sqlalchemy import Connection

import services
from services.db.base import Base

MODEL_MODULES = (
    "services.db.models",
    "services.qa.models",
    "services.gae.models",
    "services.orchestrator.models",
)

_found = tuple(
    f"services.{m.name}.models" for m in pkgutil.iter_modules(services.__path__) if m.ispkg
)
for _name in dict.fromkeys(MODEL_MODULES + _found):
    try:
        importlib.import_module(_name)
    except ModuleNotFoundError as exc:  # that domain has no models yet
        if exc.name not in (_name, _name.rsplit(".", 1)[0]):
            raise

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option(
        "sqlalchemy.url"
    )
    if url:
        return url
    from services.config import Settings

    return Settings().database_url


def _configure(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )


def run_migrations_offline() -> None:
    url = _url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=url.startswith("sqlite"),
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:  # a caller lent us its connection (tests, services.db.migrate)
        _configure(connection)
        with context.begin_transaction():
            context.run_migrations()
        return
    from services.db.session import make_engine

    engine = make_engine(_url())
    try:
        with engine.connect() as conn:
            _configure(conn)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
