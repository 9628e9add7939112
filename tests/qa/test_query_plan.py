"""The query plan of ``/ask``: how many text query vectors reach Milvus per answer, by family.

On Milvus Lite every query vector is a brute-force pass over the whole memory (about 47
server CPU-ms over 10⁵ rows; a batch of three costs twice one of one), so the plan, not the
agent's own CPU, sets ``/ask``'s cost at city scale (docs/operations.md). These tests pin the
plan on a real Milvus Lite memory through the retriever ``/ask`` uses: a change that searches
rephrasings nobody reads, or reads the same thing twice in one request, fails here.
"""

from __future__ import annotations

from typing import Any

import pytest

from services.memory.retriever import MemoryRetriever
from services.qa.agent import answer_question
from services.qa.instances import FrameInstances
from services.qa.lexicon import default_lexicon
from services.qa.parser import parse_question
from services.qa.service import _EmptyTolerantRetriever


class CountingStore:
    """The real store, counting the text query vectors and the scalar reads sent to Milvus."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.vectors = 0
        self.scalar_reads = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def search_text(self, collection: str, vec: Any, **kw: Any) -> Any:
        self.vectors += 1
        return self.inner.search_text(collection, vec, **kw)

    def search_text_many(self, collection: str, vecs: Any, **kw: Any) -> Any:
        self.vectors += len(vecs)
        return self.inner.search_text_many(collection, vecs, **kw)

    def search_time_windows(self, *args: Any, **kw: Any) -> Any:
        self.scalar_reads += 1
        return self.inner.search_time_windows(*args, **kw)

    def search_time(self, *args: Any, **kw: Any) -> Any:
        self.scalar_reads += 1
        return self.inner.search_time(*args, **kw)


def ask(memory: Any, question: str) -> tuple[Any, CountingStore, _EmptyTolerantRetriever]:
    """``question`` answered as ``/ask`` answers it without a database (frame fusion)."""
    store = CountingStore(memory.store)
    retriever = _EmptyTolerantRetriever(MemoryRetriever(store, memory.embedder))  # type: ignore[arg-type]
    result = answer_question(
        retriever, question, objects=FrameInstances(retriever, default_lexicon())
    )
    return result, store, retriever


@pytest.mark.parametrize(
    ("question", "vectors"),
    [
        ("Is there a fire truck?", 1),  # found by the question itself: no rephrasing searched
        ("Where is the fire truck?", 1),
        ("Is there a tractor?", 3),  # absent: every planned rephrasing, one search each
        ("Which UAVs saw the fire truck?", 2),  # instances: the target and one synonym
    ],
)
def test_text_query_vectors_per_answer(memory, question, vectors):
    result, store, _ = ask(memory, question)
    assert result.type != "error"
    assert store.vectors == vectors, [s for s in result.trace if s.get("tool")]
    assert store.scalar_reads <= 1  # at most one corroboration query (all windows at once)


def test_a_family_reading_its_target_twice_searches_it_once(memory):
    question = "Which UAVs saw the fire truck in the last 60 seconds?"
    assert parse_question(question).time.last_s == 60  # reads the target, then in the window
    result, store, retriever = ask(memory, question)
    assert result.type != "error"
    assert retriever.reused >= 1  # the second read came from the first
    assert store.vectors == 2  # target + synonym, once


def test_planned_rephrasings_are_embedded_together_and_searched_as_needed(memory, embedder):
    calls: list[int] = []

    class Batches:
        dim = embedder.dim

        def encode(self, texts: list[str]) -> Any:
            calls.append(len(texts))
            return embedder.encode(texts)

        def encode_one(self, text: str) -> Any:
            calls.append(1)
            return embedder.encode_one(text)

    store = CountingStore(memory.store)
    retriever = MemoryRetriever(store, Batches())  # type: ignore[arg-type]
    res = answer_question(retriever, "Is there a tractor?", objects=None)
    assert res.yes_no is False
    assert calls == [3]  # one forward pass for the three rounds
    assert store.vectors == 3
