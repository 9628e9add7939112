"""``laqa memory compact``: remove old rounds from both memories, prune the embedding cache.

Rounds ``< --before-round`` leave SQL (memberships, then frames left without one) and Milvus
(their per-round partitions are dropped); see ``services.ingestion.compaction``. The
caption-embedding cache can be pruned in the same call (``--cache-older-than-days``,
``--cache-keep``): a pruned caption is embedded again on its next use.
"""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Annotated, Any

import typer

from services.errors import AppError

memory_app = typer.Typer(help="The global / candidate memories: compaction and cache pruning.")


def _settings(data_dir: Path | None) -> Any:
    if data_dir is not None:
        from cli.ask import data_dir_settings

        return data_dir_settings(data_dir)
    from services.config import get_settings

    return get_settings()


def _compact(
    data_dir: Path | None,
    before_round: int | None,
    dry_run: bool,
    cache_days: float | None,
    cache_keep: int | None,
) -> dict[str, Any]:
    from cli.ask import attached_milvus
    from services.db.migrate import upgrade
    from services.db.session import make_engine, session_scope
    from services.embedding import get_embedder
    from services.embedding.cache import prune
    from services.ingestion.compaction import compact_rounds
    from services.memory.client import connect
    from services.memory.store import MemoryStore

    settings = _settings(data_dir)
    start = time.perf_counter()
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    out: dict[str, Any] = {"dry_run": dry_run}
    if before_round is not None:
        with attached_milvus(settings) as uri:
            embedder = get_embedder(settings)
            store = MemoryStore(
                connect(settings, uri=uri),
                dim=embedder.dim,
                prefix=settings.milvus_collection_prefix,
            )
            with session_scope(engine) as session:
                rep = compact_rounds(session, store, before_round=before_round, dry_run=dry_run)
            out["rounds"] = rep.to_dict()
    if (cache_days is not None or cache_keep is not None) and not dry_run:
        older = None if cache_days is None else datetime.now(UTC) - timedelta(days=cache_days)
        out["cache_pruned"] = prune(engine, older_than=older, keep_newest=cache_keep)
    engine.dispose()
    out["seconds"] = round(time.perf_counter() - start, 2)
    return out


@memory_app.command("compact")
def compact(
    before_round: Annotated[
        int | None,
        typer.Option("--before-round", min=0, help="Remove every round lower than this."),
    ] = None,
    cache_older_than_days: Annotated[
        float | None,
        typer.Option("--cache-older-than-days", min=0, help="Prune cache rows older than this."),
    ] = None,
    cache_keep: Annotated[
        int | None,
        typer.Option("--cache-keep", min=0, help="Keep only this many newest cache rows."),
    ] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Count, remove nothing.")] = False,
    data_dir: Annotated[
        Path | None,
        typer.Option("--data-dir", help="The data directory of a stack (default: settings)."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Remove old rounds (SQL rows and Milvus partitions) and prune the embedding cache."""
    if before_round is None and cache_older_than_days is None and cache_keep is None:
        typer.echo("nothing to do: give --before-round and/or a --cache-* option", err=True)
        raise typer.Exit(2)
    try:
        out = _compact(data_dir, before_round, dry_run, cache_older_than_days, cache_keep)
    except AppError as exc:
        typer.echo(f"error ({exc.code}): {exc.message}", err=True)
        raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps(out))
        return
    if "rounds" in out:
        r = out["rounds"]
        verb = "would remove" if dry_run else "removed"
        typer.echo(
            f"{verb} rounds < {r['before_round']}: {r['frames']} frames, "
            f"{r['memberships']} memberships, global rounds {r['global_rounds']}, "
            f"candidate rounds {r['candidate_rounds']}"
        )
    if "cache_pruned" in out:
        typer.echo(f"embedding cache: {out['cache_pruned']} rows pruned")
    typer.echo(f"({out['seconds']} s)")


def register(app: typer.Typer) -> None:
    app.add_typer(memory_app, name="memory")
