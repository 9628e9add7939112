"""Migrations round-trip on SQLite and PostgreSQL, and the ORM matches the migrated schema."""

from __future__ import annotations

import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory

from services.db import models
from services.db.base import Base
from services.db.migrate import alembic_config, downgrade, upgrade
from services.db.session import make_engine

CORE_TABLES = {"uavs", "frames", "pilots", "memories", "rounds"}


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(sa.inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_single_head_and_core_is_the_root() -> None:
    script = ScriptDirectory.from_config(alembic_config("sqlite://"))
    assert len(script.get_heads()) == 1, script.get_heads()
    assert list(script.get_bases()) == ["0001_core"]


def test_upgrade_downgrade_upgrade(db_url: str) -> None:
    upgrade(db_url)
    assert _tables(db_url) >= CORE_TABLES
    downgrade(db_url, "base")
    assert _tables(db_url) - {"alembic_version"} == set()
    upgrade(db_url)
    assert _tables(db_url) >= CORE_TABLES


def _item_table(diff: object) -> str | None:
    """The table a compare_metadata entry is about (entries are tuples or lists of tuples)."""
    entry = diff[0] if isinstance(diff, list) else diff
    for part in entry[1:]:  # type: ignore[index]
        if isinstance(part, sa.Table):
            return part.name
        table = getattr(part, "table", None)
        if isinstance(table, sa.Table):
            return table.name
        if isinstance(part, str) and part in CORE_TABLES:
            return part
    return None


def test_orm_matches_migrated_schema(db_url: str) -> None:
    assert models.Frame.__table__.metadata is Base.metadata
    upgrade(db_url)  # the core tables at head: later revisions add columns to them too
    engine = make_engine(db_url)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True})
            diffs = compare_metadata(ctx, Base.metadata)
    finally:
        engine.dispose()
    ours = [d for d in diffs if _item_table(d) in CORE_TABLES]
    assert ours == [], ours


def test_unique_uav_index_is_enforced(db_url: str) -> None:
    upgrade(db_url)
    engine = make_engine(db_url)
    try:
        with engine.begin() as conn:
            conn.execute(
                sa.insert(models.Uav).values(id="u1", platform="multirotor", camera_profile={})
            )
        row = dict(
            uav_id="u1",
            index=3,
            time=0.0,
            x=0,
            y=0,
            z=0,
            roll=0,
            pitch=0,
            yaw=0,
            status="pending",
            attempts=0,
        )
        with engine.begin() as conn:
            conn.execute(sa.insert(models.Frame).values(**row))
        try:
            with engine.begin() as conn:
                conn.execute(sa.insert(models.Frame).values(**row))
        except sa.exc.IntegrityError:
            pass
        else:
            raise AssertionError("duplicate (uav_id, index) accepted")
        with engine.connect() as conn:
            assert conn.execute(sa.select(sa.func.count()).select_from(models.Frame)).scalar() == 1
    finally:
        engine.dispose()
