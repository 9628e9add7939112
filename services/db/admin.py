"""Create and drop whole PostgreSQL databases (a scratch database per test, benchmark or fuzz run).

Both need an admin connection outside a transaction (``AUTOCOMMIT``): PostgreSQL refuses
``CREATE DATABASE`` inside one. Dropping uses ``WITH (FORCE)`` (PostgreSQL 13+), which ends the
sessions still connected, so a crashed stack cannot keep its database alive.
"""

from __future__ import annotations

import uuid

import sqlalchemy as sa


def database_url(admin_url: str, name: str) -> str:
    """The URL of database ``name`` on the server of ``admin_url``."""
    return admin_url.rsplit("/", 1)[0] + f"/{name}"


def create_database(admin_url: str, *, prefix: str = "laqa_") -> str:
    """A new, empty database named ``prefix`` + a random suffix; returns its URL."""
    name = prefix + uuid.uuid4().hex[:10]
    _outside_a_transaction(admin_url, f'CREATE DATABASE "{name}"')
    return database_url(admin_url, name)


def drop_database(admin_url: str, db_url: str) -> None:
    """Drop the database of ``db_url`` (a no-op if it is gone), its sessions ended first."""
    name = sa.make_url(db_url).database
    _outside_a_transaction(admin_url, f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _outside_a_transaction(admin_url: str, sql: str) -> None:
    admin = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(sa.text(sql))
    finally:
        admin.dispose()
