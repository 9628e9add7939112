"""Don't embed twice: a caption-embedding cache in front of the model.

A hovering or slow UAV sends the same caption frame after frame, and QA / GAE embed the same
queries and captions again; the model is the slowest step of ingestion. :class:`CachedEmbedder`
answers every text it has seen (normalised, per model) from an in-process LRU, then from the
``embedding_cache`` SQL table (shared by the API, the workers and every host on one database),
and only encodes the rest, each distinct text once. A failing cache table never fails a call:
the text is encoded and the error logged.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import unicodedata
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from datetime import datetime
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Engine, select
from sqlalchemy.exc import SQLAlchemyError

from services.embedding.models import EmbeddingCacheEntry
from services.observability.metrics import count_embedding_cache

log = logging.getLogger(__name__)
LOOKUP_CHUNK = 500  # keys per IN (...): under SQLite's bound-parameter limit


class TextEncoder(Protocol):
    dim: int
    model_name: str

    def encode(self, texts: Sequence[str]) -> np.ndarray: ...


def normalise(text: str, *, lowercase: bool = False) -> str:
    """The cache key's text: NFC, whitespace runs collapsed, trimmed; lowercased only when the
    model's tokenizer lowercases anyway (so the embedding cannot differ)."""
    out = " ".join(unicodedata.normalize("NFC", text).split())
    return out.lower() if lowercase else out


def text_key(normalised: str) -> str:
    return hashlib.sha256(normalised.encode("utf-8")).hexdigest()


def model_id(embedder: TextEncoder) -> str:
    """What a cached vector is valid for: the model's name and its dimension."""
    return f"{embedder.model_name}|{embedder.dim}"[:200]


def tokenizer_lowercases(embedder: Any) -> bool:
    tok = getattr(getattr(embedder, "_model", None), "tokenizer", None)
    return bool(getattr(tok, "do_lower_case", False))


class SqlEmbeddingCache:
    """Vectors by ``(model, sha256 of normalised text)`` in the ``embedding_cache`` table."""

    def __init__(self, engine: Engine, *, model: str, dim: int) -> None:
        self.engine = engine
        self.model = model
        self.dim = dim

    def get_many(self, keys: Sequence[str]) -> dict[str, np.ndarray]:
        t = EmbeddingCacheEntry.__table__
        found: dict[str, np.ndarray] = {}
        with self.engine.connect() as conn:
            for start in range(0, len(keys), LOOKUP_CHUNK):
                chunk = list(keys[start : start + LOOKUP_CHUNK])
                rows = conn.execute(
                    select(t.c.text_sha256, t.c.vector).where(
                        t.c.model == self.model, t.c.dim == self.dim, t.c.text_sha256.in_(chunk)
                    )
                )
                for key, blob in rows:
                    found[key] = np.frombuffer(blob, dtype="<f4").copy()
        return found

    def put_many(self, items: dict[str, np.ndarray]) -> None:
        """Insert what is not there yet; a row another process wrote first is kept."""
        if not items:
            return
        t = EmbeddingCacheEntry.__table__
        rows = [
            {"model": self.model, "text_sha256": k, "dim": self.dim, "vector": _blob(v)}
            for k, v in items.items()
        ]
        if self.engine.dialect.name == "postgresql":
            from sqlalchemy.dialects.postgresql import insert
        else:
            from sqlalchemy.dialects.sqlite import insert
        stmt = insert(t).on_conflict_do_nothing(index_elements=["model", "text_sha256"])
        with self.engine.begin() as conn:
            for start in range(0, len(rows), LOOKUP_CHUNK):
                conn.execute(stmt, rows[start : start + LOOKUP_CHUNK])

    def count(self) -> int:
        from sqlalchemy import func

        t = EmbeddingCacheEntry.__table__
        with self.engine.connect() as conn:
            return int(
                conn.scalar(select(func.count()).select_from(t).where(t.c.model == self.model)) or 0
            )


def prune(
    engine: Engine,
    *,
    older_than: datetime | None = None,
    keep_newest: int | None = None,
    model: str | None = None,
) -> int:
    """Delete cache rows written before ``older_than`` and/or all but the ``keep_newest`` newest
    (per model when ``model`` is None); returns how many went.

    Safe at any time: a pruned caption is embedded again on its next use (a miss, not an error).
    """
    t = EmbeddingCacheEntry.__table__
    removed = 0
    with engine.begin() as conn:
        models = [model] if model is not None else list(conn.scalars(select(t.c.model).distinct()))
        for m in models:
            if older_than is not None:
                res = conn.execute(t.delete().where(t.c.model == m, t.c.created_at < older_than))
                removed += int(res.rowcount or 0)
            if keep_newest is not None:
                keep = (
                    select(t.c.text_sha256)
                    .where(t.c.model == m)
                    .order_by(t.c.created_at.desc(), t.c.text_sha256)
                    .limit(max(0, keep_newest))
                )
                res = conn.execute(t.delete().where(t.c.model == m, t.c.text_sha256.not_in(keep)))
                removed += int(res.rowcount or 0)
    return removed


def _blob(vec: np.ndarray) -> bytes:
    return np.asarray(vec, dtype="<f4").tobytes()


class CachedEmbedder:
    """An :class:`~services.embedding.Embedder` that never encodes a text it has seen.

    Same interface (``dim``, ``model_name``, ``batch_size``, ``encode``, ``encode_one``), so
    ingestion, GAE and QA take it unchanged. Thread-safe.
    """

    def __init__(
        self,
        embedder: TextEncoder,
        *,
        sql: SqlEmbeddingCache | None = None,
        memory_items: int = 20_000,
    ) -> None:
        self.embedder = embedder
        self.sql = sql
        self.memory_items = memory_items
        self.dim = embedder.dim
        self.model_name = embedder.model_name
        self.batch_size = getattr(embedder, "batch_size", 64)
        self._lowercase = tokenizer_lowercases(embedder)
        self._lru: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self._sql_failed = False

    @property
    def model(self) -> Any:
        """The wrapped model (callers that need the tokenizer)."""
        return getattr(self.embedder, "_model", None)

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        """Embed ``texts``: float32 ``(len(texts), dim)``, unit rows; cached ones not re-encoded."""
        if len(texts) == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        norms = [normalise(t, lowercase=self._lowercase) for t in texts]
        keys = [text_key(n) for n in norms]
        norm_of = dict(zip(keys, norms, strict=True))
        found = self._from_memory(norm_of)
        missing = [k for k in norm_of if k not in found]
        if missing and self.sql is not None:
            got = self._sql_call(lambda: self.sql.get_many(missing), default={})  # type: ignore[union-attr]
            found.update(got)
            self._remember(got.items())
            missing = [k for k in missing if k not in got]
        if missing:
            vecs = self.embedder.encode([norm_of[k] for k in missing])
            new = dict(zip(missing, np.asarray(vecs, dtype=np.float32), strict=True))
            found.update(new)
            self._remember(new.items())
            if self.sql is not None:
                self._sql_call(lambda: self.sql.put_many(new), default=None)  # type: ignore[union-attr]
        count_embedding_cache(
            hits=len(texts) - len(missing), misses=len(missing), encoded=len(missing)
        )
        return np.stack([found[k] for k in keys]).astype(np.float32, copy=False)

    def encode_one(self, text: str) -> np.ndarray:
        return self.encode([text])[0]

    def _from_memory(self, keys: Iterable[str]) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        with self._lock:
            for k in keys:
                vec = self._lru.get(k)
                if vec is not None:
                    self._lru.move_to_end(k)
                    out[k] = vec
        return out

    def _remember(self, items: Iterable[tuple[str, np.ndarray]]) -> None:
        if self.memory_items <= 0:
            return
        with self._lock:
            for k, v in items:
                self._lru[k] = v
                self._lru.move_to_end(k)
            while len(self._lru) > self.memory_items:
                self._lru.popitem(last=False)

    def _sql_call(self, fn: Any, *, default: Any) -> Any:
        """Run a cache-table call; on a database error log it (once) and carry on without."""
        try:
            out = fn()
        except SQLAlchemyError as exc:
            level = logging.DEBUG if self._sql_failed else logging.WARNING
            log.log(level, "embedding cache table unavailable, encoding instead: %s", exc)
            self._sql_failed = True
            return default
        self._sql_failed = False
        return out
