"""The vectorised Milvus Lite search executor gives exactly the stock executor's results.

Differential: the same in-process Milvus Lite collection is searched through the stock
``execute_search_with_index`` and through ``services.memory.lite_search``'s, on snapshots that
exercise every rule the executor implements — newest version across segments and the
memtable (upserts), tombstones in the delta index and in the memtable (deletes before and
after a flush), scalar filters, partitions, several queries per call, all three metrics, int
and string primary keys — and the hits (ids, distances, entities, order) must be identical.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from milvus_lite.db import MilvusLite
from milvus_lite.engine import collection as lite_collection
from milvus_lite.schema.types import CollectionSchema, DataType, FieldSchema
from milvus_lite.search import assembler, bitmap, executor_indexed

from services.memory import lite_search

REPO = Path(__file__).resolve().parents[2]

DIM = 8
STOCK = executor_indexed.execute_search_with_index
STOCK_ASSEMBLE = assembler.assemble_candidates
STOCK_MASK = bitmap.build_valid_mask


def _schema(pk: DataType) -> CollectionSchema:
    return CollectionSchema(
        fields=[
            FieldSchema(
                name="id",
                dtype=pk,
                is_primary=True,
                max_length=32 if pk == DataType.VARCHAR else None,
            ),
            FieldSchema(name="uav", dtype=DataType.VARCHAR, max_length=16),
            FieldSchema(name="t", dtype=DataType.DOUBLE),
            FieldSchema(name="vec", dtype=DataType.FLOAT_VECTOR, dim=DIM),
        ]
    )


def _rows(rng: np.random.Generator, ids: list[int], key: type, tag: str) -> list[dict]:
    vecs = rng.standard_normal((len(ids), DIM)).astype(np.float32)
    vecs[:: max(len(ids) // 4, 1)] = vecs[0]  # exact ties between sources
    return [
        {
            "id": key(i) if key is int else f"k{i:05d}",
            "uav": f"u{i % 4}",
            "t": float(i) + (0.5 if tag == "new" else 0.0),
            "vec": v.tolist(),
        }
        for i, v in zip(ids, vecs, strict=True)
    ]


def _build(tmp: Path, pk: DataType, metric: str, seed: int):
    rng = np.random.default_rng(seed)
    key = int if pk == DataType.INT64 else str
    db = MilvusLite(str(tmp))
    col = db.create_collection("c", _schema(pk))
    col.create_partition("p1")

    def pkv(i: int):
        return i if key is int else f"k{i:05d}"

    col.insert(_rows(rng, list(range(0, 300)), key, "old"))
    col.flush()  # segment 1
    col.insert(_rows(rng, list(range(300, 500)), key, "old"), partition_name="p1")
    col.flush()  # segment 2 (partition p1)
    col.upsert(_rows(rng, list(range(100, 180)), key, "new"))  # newer versions in segment 3
    col.delete([pkv(i) for i in range(20, 40)])  # tombstones folded at the next flush
    col.flush()
    col.delete([pkv(i) for i in range(150, 160)])  # deletes of rows in segments, not flushed
    col.upsert(_rows(rng, list(range(170, 175)), key, "new"))  # memtable versions
    col.insert(_rows(rng, list(range(500, 540)), key, "old"))  # memtable-only rows
    col.create_index("vec", {"index_type": "FLAT", "metric_type": metric})
    col.load()
    return db, col, rng


def _search(col, monkeypatch: pytest.MonkeyPatch, fn, **kw) -> list[list[dict]]:
    with monkeypatch.context() as m:
        m.setattr(lite_collection, "execute_search_with_index", fn)
        return col.search(**kw)


@pytest.mark.parametrize(
    ("pk", "metric"),
    [
        (DataType.INT64, "COSINE"),
        (DataType.INT64, "IP"),
        (DataType.INT64, "L2"),
        (DataType.VARCHAR, "IP"),
    ],
)
def test_same_hits_as_stock_executor(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, pk: DataType, metric: str
) -> None:
    db, col, rng = _build(tmp_path, pk, metric, seed=7)
    try:
        assert len(col._segments_snapshot()) >= 3, "the snapshot should span several segments"
        cases = [
            {},
            {"expr": 'uav in ["u1", "u2"]'},
            {"expr": "t > 120 and t < 400"},
            {"partition_names": ["p1"]},
            {"expr": 'uav == "u3"', "partition_names": ["_default"]},
        ]
        # the fields asked for: some scalars, every field (None), the vector among them
        fields = (["uav", "t"], None, ["uav", "vec"])
        for case in cases:
            for i, top_k in enumerate((1, 7, 60, 1000)):
                queries = rng.standard_normal((3, DIM)).astype(np.float32).tolist()
                kw = dict(
                    query_vectors=queries,
                    top_k=top_k,
                    output_fields=fields[i % len(fields)],
                    anns_field="vec",
                    **case,
                )
                stock = _search(col, monkeypatch, STOCK, **kw)
                ours = _search(col, monkeypatch, lite_search.execute_search_with_index, **kw)
                assert ours == stock, (case, top_k)
                # ...and twice more: the second call is served from the dedup cache
                assert (
                    _search(col, monkeypatch, lite_search.execute_search_with_index, **kw) == stock
                )
        # the rules themselves, not only agreement: deleted ids never come back, the newest
        # version of an upserted id is the one returned
        every = _search(
            col,
            monkeypatch,
            lite_search.execute_search_with_index,
            query_vectors=[[1.0] * DIM],
            top_k=2000,
            output_fields=["t"],
            anns_field="vec",
        )[0]
        got = {h["id"]: h["entity"]["t"] for h in every}
        name = (lambda i: i) if pk == DataType.INT64 else (lambda i: f"k{i:05d}")
        assert not {name(i) for i in [*range(20, 40), *range(150, 160)]} & set(got)
        assert got[name(120)] == 120.5 and got[name(172)] == 172.5
        assert len(got) == len(every) == 540 - 30, "each live id exactly once"
    finally:
        db.close()


def _scalar(col, monkeypatch: pytest.MonkeyPatch, ours: bool, call):
    with monkeypatch.context() as m:
        if ours:
            m.setattr(
                lite_collection, "assemble_candidates", lite_search.assemble_scalar_candidates
            )
            m.setattr(bitmap, "build_valid_mask", lite_search.build_valid_mask)
        else:
            m.setattr(lite_collection, "assemble_candidates", STOCK_ASSEMBLE)
            m.setattr(bitmap, "build_valid_mask", STOCK_MASK)
        return call(col)


@pytest.mark.parametrize("pk", [DataType.INT64, DataType.VARCHAR])
def test_same_query_rows_and_counts_as_stock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, pk: DataType
) -> None:
    db, col, _ = _build(tmp_path, pk, "IP", seed=11)
    try:
        calls = [
            lambda c: c.query(expr="", output_fields=["uav", "t"]),
            lambda c: c.query(expr='uav in ["u0", "u2"] and t >= 100', output_fields=["t"]),
            lambda c: c.query(expr="t < 200", output_fields=["uav"], limit=25, offset=10),
            lambda c: c.query(expr="", output_fields=["t"], limit=40, order_by_pk=True),
            lambda c: c.query(expr='uav == "u1"', partition_names=["p1"], output_fields=["t"]),
            lambda c: c.query(expr="t > 100000", output_fields=["t"]),  # nothing matches
            lambda c: c.num_entities,
        ]
        for i, call in enumerate(calls):
            stock = _scalar(col, monkeypatch, False, call)
            ours = _scalar(col, monkeypatch, True, call)
            assert ours == stock, i
            assert _scalar(col, monkeypatch, True, call) == stock, i  # served from the cache
        assert _scalar(col, monkeypatch, True, lambda c: c.num_entities) == 540 - 30
    finally:
        db.close()


def test_build_valid_mask_matches_stock_on_plain_lists() -> None:
    """The num_entities path passes lists; every rule still holds (dedup, both tombstones)."""

    class Delta:
        _map = {3: 10, 5: 1, 6: 8}

        def is_deleted(self, pk, seq):
            return self._map.get(pk, -1) > seq

    class Memtable:
        def delete_index_snapshot(self):
            return {4: (9, "_default")}

    pks = [1, 2, 3, 2, 4, 5, 3, 6]
    seqs = np.array([1, 2, 3, 7, 4, 5, 11, 8], dtype=np.uint64)
    flt = np.array([1, 1, 1, 1, 1, 1, 0, 1], dtype=bool)
    for f in (None, flt):
        stock = STOCK_MASK(pks, seqs, Delta(), filter_mask=f, memtable=Memtable())
        ours = lite_search.build_valid_mask(pks, seqs, Delta(), filter_mask=f, memtable=Memtable())
        assert ours.tolist() == stock.tolist()
    assert ours.tolist() == [True, False, False, True, False, True, False, True]


def test_newest_version_masks_rule() -> None:
    pks = [np.array([1, 2, 3], dtype=np.int64), np.array([2, 3, 4], dtype=np.int64)]
    seqs = [np.array([5, 9, 1], dtype=np.int64), np.array([7, 2, 3], dtype=np.int64)]
    a, b = lite_search.newest_version_masks(list(zip(pks, seqs, strict=True)))
    assert a.tolist() == [True, True, False] and b.tolist() == [False, True, True]


def test_install_refuses_an_unchecked_release(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(lite_search, "milvus_lite_release", lambda: "9.0.0")
    assert lite_search.install() is False
    assert lite_collection.execute_search_with_index is STOCK
    assert lite_collection.assemble_candidates is STOCK_ASSEMBLE


def test_embedded_server_runs_with_the_vectorised_executor(milvus_server: object) -> None:
    """The session's server (started like `laqa up` starts it) logs that the executor is on."""
    log = Path(milvus_server.data_dir).parent / "milvus.log"  # type: ignore[attr-defined]
    assert "with the vectorised search executor" in log.read_text()


def test_a_truncated_index_sidecar_is_rebuilt_on_load(tmp_path: Path) -> None:
    """A server killed while saving a segment's index left a cut-short ``.idx``; the stock
    engine then refuses to load the collection, the installed wrapper rebuilds the file."""
    from milvus_lite.storage.segment import Segment

    from services.memory import lite_sidecars

    stock_build = Segment.build_or_load_index
    db, col, rng = _build(tmp_path, DataType.INT64, "IP", seed=3)
    query = rng.standard_normal((1, DIM)).astype(np.float32).tolist()
    before = col.search(query_vectors=query, top_k=5, anns_field="vec", output_fields=["t"])
    db.close()
    sidecars = sorted(tmp_path.rglob("*.idx"))
    assert sidecars, "the FLAT index should have been saved next to the segments"
    sidecars[0].write_bytes(sidecars[0].read_bytes()[:90])  # header only, data cut short

    with pytest.MonkeyPatch.context() as m:
        m.setattr(Segment, "build_or_load_index", stock_build)  # restored (with the next)
        m.setattr(Segment, "build_or_load_scalar_index", Segment.build_or_load_scalar_index)
        db2 = MilvusLite(str(tmp_path))
        with pytest.raises(Exception, match="not fully written|read"):
            db2.get_collection("c").load()
        db2.close()
        assert lite_sidecars.install()
        assert lite_sidecars.install()  # idempotent: wraps once
        db3 = MilvusLite(str(tmp_path))
        try:
            col3 = db3.get_collection("c")
            col3.load()
            after = col3.search(query_vectors=query, top_k=5, anns_field="vec", output_fields=["t"])
            assert after == before
            assert len(sidecars[0].read_bytes()) > 90  # saved again, whole
        finally:
            db3.close()


@pytest.mark.parametrize("flag", [["--blas-threads", "1"], ["--blas-threads", "2"], []])
def test_server_process_limits_blas_threads(flag: list[str]) -> None:
    """The server's BLAS runs on the threads asked for, seen from inside it; none: untouched."""
    code = (
        "import sys, json; from services.memory.lite_server import limit_blas; "
        "args, n = limit_blas(sys.argv[1:]); from threadpoolctl import threadpool_info; "
        "print(json.dumps([args, n, sorted({i['num_threads'] for i in threadpool_info() "
        "if i['user_api'] == 'blas'})]))"
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "4", "OMP_NUM_THREADS": "4"}
    out = subprocess.run(
        [sys.executable, "-c", code, *flag, "server", "--port", "1"],
        capture_output=True, text=True, check=True, env=env, cwd=REPO,
    )  # fmt: skip
    args, n, threads = json.loads(out.stdout.strip().splitlines()[-1])
    want = int(flag[1]) if flag else 0
    assert args == ["server", "--port", "1"] and n == want
    if want:
        assert threads == [want], threads
    else:  # the environment's 4 stands (capped at the cores by some BLAS builds)
        assert max(threads) > 1 or (os.cpu_count() or 1) == 1, threads
