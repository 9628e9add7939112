"""``laqa doctor``: check that this machine can run LAQA with the current settings."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("doctor")(doctor)


def _check_database(url: str) -> str:
    import sqlalchemy as sa

    from services.db.session import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            tables = set(sa.inspect(conn).get_table_names())
            if "alembic_version" not in tables:
                return "reachable, not migrated (laqa up migrates it)"
            rev = conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()
        return f"reachable, at revision {rev}"
    finally:
        engine.dispose()


def _check_milvus(settings: object) -> str:
    from services.memory.client import connect

    client = connect(settings, retry_s=1.0, timeout_s=3.0)  # type: ignore[arg-type]
    return f"reachable, {len(client.list_collections())} collections"


def _check_embedding(model: str) -> str:
    from services.embedding import resolve_model_path

    return f"{model} → {resolve_model_path(model)}"


def doctor(
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table")] = False,
) -> None:
    """Check packages, database, Milvus and the embedding model; exit 1 if something fails."""
    import json

    from rich.console import Console
    from rich.table import Table

    from services.config import get_settings

    settings = get_settings()
    checks: list[tuple[str, Callable[[], str]]] = []
    for pkg in ("fastapi", "sqlalchemy", "alembic", "pymilvus", "milvus_lite", "celery", "torch"):
        checks.append((f"package {pkg}", lambda p=pkg: _package(p)))
    checks.append(("database", lambda: _check_database(settings.database_url)))
    milvus_note = " (embedded: started by laqa up)" if settings.embedded_milvus else ""
    checks.append((f"milvus {settings.milvus_uri}{milvus_note}", lambda: _check_milvus(settings)))
    checks.append(("embedding model", lambda: _check_embedding(settings.embedding_model)))
    results = []
    for name, fn in checks:
        try:
            results.append((name, True, fn()))
        except Exception as exc:  # noqa: BLE001 - doctor reports, never crashes
            results.append((name, False, f"{type(exc).__name__}: {getattr(exc, 'message', exc)}"))
    if json_out:
        typer.echo(json.dumps([{"check": n, "ok": ok, "detail": d} for n, ok, d in results]))
    else:
        table = Table(title=f"laqa doctor (data dir {settings.data_dir})")
        for col in ("check", "ok", "detail"):
            table.add_column(col)
        for name, ok, detail in results:
            table.add_row(name, "[green]yes[/green]" if ok else "[red]no[/red]", detail)
        Console().print(table)
    if not all(ok for _, ok, _ in results):
        raise typer.Exit(code=1)


def _package(name: str) -> str:
    spec = importlib.util.find_spec(name)
    if spec is None:
        raise ModuleNotFoundError(f"{name} is not installed")
    from importlib.metadata import PackageNotFoundError, version

    dist = {"milvus_lite": "milvus-lite"}.get(name, name)
    try:
        return version(dist)
    except PackageNotFoundError:
        return "installed"
