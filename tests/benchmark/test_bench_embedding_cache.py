"""Benchmark runs keep caption vectors across runs in the product's SQL cache (issue 18)."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import create_engine, inspect

from benchmarks.e2e import _embedder_settings, bench_embedding_cache


def test_the_cache_path_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LAQA_BENCH_EMBEDDING_CACHE", "off")
    assert bench_embedding_cache() is None
    monkeypatch.setenv("LAQA_BENCH_EMBEDDING_CACHE", "/tmp/x/vectors.sqlite")
    assert bench_embedding_cache() == Path("/tmp/x/vectors.sqlite")
    monkeypatch.delenv("LAQA_BENCH_EMBEDDING_CACHE")
    assert bench_embedding_cache() == Path.home() / ".cache/laqa/bench-embeddings.sqlite"


def test_the_embedder_reads_the_product_cache_table(tmp_path: Path) -> None:
    assert _embedder_settings(None).embedding_cache == "off"
    path = tmp_path / "c" / "vectors.sqlite"
    s = _embedder_settings(path)
    assert s.embedding_cache == "sql" and s.database_url == f"sqlite:///{path}"
    assert "embedding_cache" in inspect(create_engine(s.database_url)).get_table_names()
