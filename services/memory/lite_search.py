"""A vectorised, result-identical search and query path for the embedded Milvus Lite server.

Why this exists: Milvus Lite 3.2 walks **every row in Python** on each vector search and each
scalar query, before any distance is computed — a dict pass that finds each primary key's
newest version across segments, then a per-row tombstone check — and its brute-force index
copies the whole vector matrix even when no row is masked; a scalar query also concatenates
every row's vector and builds Python lists of keys and row references it never needs.
Profiled in the server with py-spy, top-10 over 100k 384-d rows: ≈ 55 % in the max-seq dict
pass, ≈ 7 % in the per-row mask, ≈ 20 % in the matrix copy, ≈ 16 % in the distances. That put
one ``/ask`` at ≈ 300 ms against a 100 ms target (issue #8), whatever the agent did.

The replacements keep the stock functions' contracts and semantics exactly — the same
sources, the same newest-version rule (a row wins iff its sequence number equals the largest
one of its primary key among the sources in scope), the same tombstone rule (a delete with a
larger sequence number hides the row, from the delta index or the memtable), the same filter
masks, per-source top-k and global merge ordered by ``(distance, source, local id)``, the same
row order for queries — but do the per-row work with numpy, and cache the dedup result of an
unchanged set of sealed segments (segments are immutable; a write makes new ones).
``tests/memory/test_lite_search.py`` checks them against the stock functions on the same
snapshots: upserts across segments and the memtable, deletes before and after a flush,
filters, partitions, limits and offsets, several queries, every metric, int and string keys.

:func:`install` swaps them in for the running process; ``python -m services.memory.lite_server``
does that and then runs the stock ``milvus-lite`` command line. It refuses (returns False and
leaves the stock code) on a Milvus Lite release they were not checked against.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: Milvus Lite releases whose executor this one was checked against (same internals).
CHECKED_RELEASES = ("3.2.",)

_DEDUP_CACHE_SIZE = 8
# Per segment, its keys as arrays and a token unique for the process's lifetime, kept in the
# segment's own per-field cache dict (Segment has __slots__ and no __weakref__) under a key no
# field can have, so they die with the segment and nothing here keeps an old generation alive.
_SEGMENT_KEY = "\x00laqa-search-keys"
_dedup_cache: OrderedDict[tuple[int, ...], list[np.ndarray]] = OrderedDict()
_tokens = itertools.count()
_lock = threading.Lock()


def _as_array(values: Sequence[Any]) -> np.ndarray:
    """Primary keys as a sortable numpy array (int64 for INT64 keys, unicode for VARCHAR)."""
    if len(values) and isinstance(values[0], int | np.integer):
        return np.asarray(values, dtype=np.int64)
    return np.asarray(list(values))


def _segment_keys(seg: Any) -> tuple[int, np.ndarray, np.ndarray]:
    """A sealed segment's token, primary keys and sequence numbers, computed once."""
    store = seg._vector_data_by_field
    hit = store.get(_SEGMENT_KEY)
    if hit is None:
        hit = (next(_tokens), _as_array(seg.pks), np.asarray(seg.seqs, dtype=np.int64))
        store[_SEGMENT_KEY] = hit
    return hit


def newest_version_masks(
    keys: Sequence[tuple[np.ndarray, np.ndarray]],
) -> list[np.ndarray]:
    """Per source, which rows hold the newest version of their primary key across sources.

    ``keys`` is one ``(pks, seqs)`` pair per source. A row wins iff its sequence number is the
    largest of its key's, exactly the stock executor's ``global_max_seqs.get(pk) == seq``.
    """
    sizes = [len(p) for p, _ in keys]
    if not sizes or sum(sizes) == 0:
        return [np.zeros(n, dtype=bool) for n in sizes]
    pks = np.concatenate([p for p, _ in keys])
    seqs = np.concatenate([s for _, s in keys])
    order = np.lexsort((seqs, pks))  # by key, then sequence number
    spk, sseq = pks[order], seqs[order]
    new_group = np.empty(spk.size, dtype=bool)
    new_group[0] = True
    np.not_equal(spk[1:], spk[:-1], out=new_group[1:])
    group = np.cumsum(new_group) - 1
    last = np.empty_like(new_group)
    last[:-1] = new_group[1:]
    last[-1] = True
    winner = np.empty(spk.size, dtype=bool)
    winner[order] = sseq == sseq[last][group]
    return np.split(winner, np.cumsum(sizes)[:-1])


def _cached_newest(keys: Sequence[tuple[int, np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """:func:`newest_version_masks` of a set of sealed segments, reused while it is unchanged."""
    token = tuple(k[0] for k in keys)
    with _lock:
        hit = _dedup_cache.get(token)
        if hit is not None:
            _dedup_cache.move_to_end(token)
            return hit
    masks = newest_version_masks([(p, s) for _, p, s in keys])
    with _lock:
        _dedup_cache[token] = masks
        while len(_dedup_cache) > _DEDUP_CACHE_SIZE:
            _dedup_cache.popitem(last=False)
    return masks


def _tombstones(deletes: dict[Any, int]) -> tuple[np.ndarray, np.ndarray] | None:
    """A delete map ``{pk: seq}`` as key-sorted arrays for :func:`_hidden` (None if empty)."""
    if not deletes:
        return None
    dpk = _as_array(list(deletes.keys()))
    dseq = np.asarray(list(deletes.values()), dtype=np.int64)
    order = np.argsort(dpk, kind="stable")
    return dpk[order], dseq[order]


def _hidden(
    pks: np.ndarray, seqs: np.ndarray, tombs: tuple[np.ndarray, np.ndarray] | None
) -> np.ndarray | None:
    """Rows hidden by a delete whose sequence number is larger than theirs (None: none are)."""
    if tombs is None or pks.size == 0:
        return None
    dpk, dseq = tombs
    if dpk.dtype.kind != pks.dtype.kind:  # int keys vs str keys cannot match
        return None
    pos = np.searchsorted(dpk, pks)
    pos_c = np.minimum(pos, dpk.size - 1)
    found = (pos < dpk.size) & (dpk[pos_c] == pks)
    return found & (dseq[pos_c] > seqs)


def _brute_force(
    vectors: np.ndarray,
    metric: str,
    queries: np.ndarray,
    top_k: int,
    mask: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """``BruteForceIndex.search`` without copying the matrix when every row is valid."""
    from milvus_lite.search.distance import compute_distances

    nq = int(queries.shape[0])
    ids = np.full((nq, top_k), -1, dtype=np.int64)
    dists_out = np.full((nq, top_k), np.inf, dtype=np.float32)
    if mask is None:
        rows, cand = None, vectors
    else:
        rows = np.flatnonzero(mask)
        cand = vectors[rows]
    n = int(cand.shape[0])
    if n == 0 or top_k <= 0:
        return ids, dists_out
    all_d = compute_distances(queries, cand, metric)
    if all_d.ndim == 1:
        all_d = all_d.reshape(1, -1)
    k = min(top_k, n)
    for q in range(nq):
        d = all_d[q]
        if k < n:
            part = np.argpartition(d, k - 1)[:k]
            order = part[np.argsort(d[part])]
        else:
            order = np.argsort(d)
        ids[q, :k] = order if rows is None else rows[order]
        dists_out[q, :k] = d[order]
    return ids, dists_out


def _as_queries(query_vectors: np.ndarray) -> np.ndarray:
    """Queries as the executor expects them: 2-D float32."""
    if query_vectors.ndim == 1:
        query_vectors = query_vectors.reshape(1, -1)
    if query_vectors.dtype != np.float32:
        query_vectors = query_vectors.astype(np.float32, copy=False)
    return query_vectors


def _recall(
    vectors: np.ndarray,
    mask: np.ndarray,
    index: Any,
    query_vectors: np.ndarray,
    top_k: int,
    metric_type: str,
    search_params: dict[str, Any] | None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """One source's top-k (local ids, distances) over its valid rows; None when none is valid."""
    from milvus_lite.index.brute_force import BruteForceIndex

    if mask.size == 0 or not mask.any():
        return None
    valid_mask = None if bool(mask.all()) else mask
    if index is None or isinstance(index, BruteForceIndex):
        metric = metric_type if index is None else index.metric
        vecs = vectors if index is None else index._vectors
        return _brute_force(vecs, metric, query_vectors, top_k, valid_mask)
    return index.search(query_vectors, top_k, valid_mask=valid_mask, params=search_params)


def _filter_masks(
    in_scope: list[Any], compiled_filter: Any, plan: Any, mt_table: Any
) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
    """The filter's mask per segment (by ``id``) and over the memtable (None: no filter)."""
    if compiled_filter is None:
        return {}, None
    from milvus_lite.search.filter import evaluate_mask
    from milvus_lite.search.indexed_filter import evaluate_segment_filter

    masks = {id(s): evaluate_segment_filter(s, compiled_filter, plan) for s in in_scope}
    return masks, None if mt_table is None else evaluate_mask(compiled_filter, mt_table)


def execute_search_with_index(
    query_vectors: np.ndarray,
    segments: Any,
    memtable: Any,
    delta_index: Any,
    top_k: int,
    metric_type: str,
    pk_field: str,
    vector_field: str,
    partition_names: list[str] | None = None,
    compiled_filter: Any = None,
    output_fields: list[str] | None = None,
    indexed_filter_plan: Any = None,
    project_record_fn: Callable[[dict], dict] | None = None,
    search_params: dict[str, Any] | None = None,
) -> list[list[dict]]:
    """Drop-in for ``milvus_lite.search.executor_indexed.execute_search_with_index``."""
    query_vectors = _as_queries(query_vectors)
    nq = int(query_vectors.shape[0])
    if nq == 0 or top_k <= 0:
        return [[] for _ in range(nq)]

    wanted = set(partition_names) if partition_names else None
    in_scope = [s for s in segments if s.num_rows > 0 and (wanted is None or s.partition in wanted)]
    mt_pks, mt_seqs, mt_vecs, mt_row_refs, mt_table = memtable.to_search_snapshot(
        vector_field=vector_field,
        partition_names=partition_names,
        include_table=compiled_filter is not None,
    )
    if not in_scope and not mt_pks:
        return [[] for _ in range(nq)]

    seg_keys = [_segment_keys(s) for s in in_scope]
    if mt_pks:
        mt_key = (_as_array(mt_pks), np.asarray(mt_seqs, dtype=np.int64))
        newest = newest_version_masks([*((p, q) for _, p, q in seg_keys), mt_key])
    else:
        mt_key = None
        newest = _cached_newest(seg_keys)

    tombs = (
        _tombstones(delta_index._map),  # pk -> seq of its latest delete
        _tombstones({pk: e[0] for pk, e in memtable.delete_index_snapshot().items()}),
    )

    def valid(source: int, pks: np.ndarray, seqs: np.ndarray, extra: np.ndarray | None):
        mask = newest[source].copy()
        for t in tombs:
            hidden = _hidden(pks, seqs, t)
            if hidden is not None:
                mask &= ~hidden
        if extra is not None:
            mask &= extra.astype(bool)
        return mask

    filter_masks, mt_filter = _filter_masks(
        in_scope, compiled_filter, indexed_filter_plan, mt_table if mt_pks else None
    )

    candidates: list[list[tuple[float, int, int]]] = [[] for _ in range(nq)]

    def recall(source: int, vectors: np.ndarray, mask: np.ndarray, index: Any) -> None:
        found = _recall(vectors, mask, index, query_vectors, top_k, metric_type, search_params)
        if found is None:
            return
        ids, dists = found
        for q in range(nq):
            for j in range(top_k):
                lid = int(ids[q, j])
                if lid < 0:
                    break
                candidates[q].append((float(dists[q, j]), source, lid))

    for i, seg in enumerate(in_scope):
        vectors, null_mask = seg.vector_data(vector_field)
        extra = filter_masks.get(id(seg))
        if null_mask is not None:
            extra = null_mask if extra is None else extra & null_mask
        _, pks, seqs = seg_keys[i]
        recall(i, vectors, valid(i, pks, seqs, extra), seg.indexes.get(vector_field))
    if mt_key is not None:
        n_seg = len(in_scope)
        recall(n_seg, mt_vecs, valid(n_seg, mt_key[0], mt_key[1], mt_filter), None)

    project = _projector(project_record_fn, output_fields, pk_field, vector_field)
    skip = _unprojected(project_record_fn, output_fields, pk_field, vector_field)
    n_seg = len(in_scope)
    results: list[list[dict]] = []
    for q in range(nq):
        hits = []
        for dist, source, lid in sorted(candidates[q])[:top_k]:
            if source < n_seg:
                record = _row_dict(in_scope[source], lid, skip)
                pk = record.get(pk_field) if pk_field in record else in_scope[source].pks[lid]
            else:
                record = memtable.materialize_row(*mt_row_refs[lid])
                pk = record.get(pk_field) if pk_field in record else mt_pks[lid]
            hits.append({"id": pk, "distance": dist, "entity": project(record)})
        results.append(hits)
    return results


def _unprojected(
    project_record_fn: Callable[[dict], dict] | None,
    output_fields: list[str] | None,
    pk_field: str,
    vector_field: str,
) -> frozenset[str]:
    """Columns a hit's projection drops anyway: the vector, unless it was asked for.

    The stock result builder turns every column of a hit into Python objects, the 384 floats of
    its vector included, then drops them: at top-200 that was most of a search's server time.
    """
    if project_record_fn is not None or not vector_field or vector_field == pk_field:
        return frozenset()
    if output_fields is not None and vector_field in output_fields:
        return frozenset()
    return frozenset({vector_field})


def _row_dict(segment: Any, row: int, skip: frozenset[str]) -> dict:
    """``Segment.row_to_dict`` less the columns in ``skip`` (same keys, same ``$meta`` rule)."""
    if not skip:
        return segment.row_to_dict(row)
    table = segment.table
    result: dict = {}
    meta_raw = None
    for name in table.schema.names:
        if name == "_seq" or name in skip:
            continue
        val = table.column(name)[row].as_py()
        if name == "$meta":
            meta_raw = val
        result[name] = val
    if meta_raw is not None:
        import json

        meta = meta_raw
        if isinstance(meta_raw, str):
            try:
                meta = json.loads(meta_raw)
            except ValueError:  # json.JSONDecodeError is one
                meta = None
        if isinstance(meta, dict):
            result.update(meta)
    return result


def _projector(
    project_record_fn: Callable[[dict], dict] | None,
    output_fields: list[str] | None,
    pk_field: str,
    vector_field: str,
) -> Callable[[dict], dict]:
    """What a hit's ``entity`` keeps of its row (the stock executor's three cases)."""
    if project_record_fn is not None:
        return project_record_fn
    if output_fields is None:
        return lambda record: {k: v for k, v in record.items() if k not in (pk_field, vector_field)}
    keep = set(output_fields) - {pk_field}
    return lambda record: {k: record[k] for k in keep if k in record}


class _Keys(Sequence[Any]):
    """The primary keys of a scalar query's candidates: an array, not a 100k-item list.

    Behaves as the stock list for ``Collection.query`` (``len``, truthiness, indexing gives the
    same Python values); :func:`build_valid_mask` reads the arrays and segment tokens directly.
    """

    def __init__(
        self, array: np.ndarray, segments: list[tuple[int, np.ndarray, np.ndarray]] | None
    ) -> None:
        self.array = array
        self.segments = segments  # the sealed segments' keys, when there is no memtable part

    def __len__(self) -> int:
        return int(self.array.size)

    def __getitem__(self, i: Any) -> Any:
        return self.array[i].item()


class _Sources(Sequence[Any]):
    """``(segment, row)`` / ``(memtable, ref)`` of candidate ``i``, computed when asked for."""

    def __init__(self, owners: list[Any], starts: np.ndarray, refs: list[Any] | None) -> None:
        self.owners, self.starts, self.refs = owners, starts, refs
        self.n_seg = len(owners) - (1 if refs is not None else 0)

    def __len__(self) -> int:
        return int(self.starts[-1])

    def __getitem__(self, i: Any) -> Any:
        i = int(i)
        src = int(np.searchsorted(self.starts, i, side="right")) - 1
        local = i - int(self.starts[src])
        if src < self.n_seg:
            return (self.owners[src], local)
        return (self.owners[src], self.refs[local])  # type: ignore[index]


def assemble_scalar_candidates(
    segments: Any,
    memtable: Any,
    vector_field: str | None,
    partition_names: list[str] | None = None,
    filter_compiled: Any = None,
    indexed_filter_plan: Any = None,
) -> tuple[Any, np.ndarray, np.ndarray, Any, np.ndarray | None]:
    """``assemble_candidates`` for ``Collection.query``, its only caller, without the copies.

    The stock function concatenates every row's vector (unused by a scalar query) and builds
    a Python list of keys and a list of row references per query; this returns the same rows
    in the same order as arrays and lazy sequences, and an empty vector block.
    """
    from milvus_lite.search.filter import evaluate_mask
    from milvus_lite.search.indexed_filter import evaluate_segment_filter

    wanted = set(partition_names) if partition_names else None
    segs = [s for s in segments if (wanted is None or s.partition in wanted) and s.num_rows > 0]
    keys = [_segment_keys(s) for s in segs]
    pk_parts = [k[1] for k in keys]
    seq_parts = [k[2] for k in keys]
    filters = []
    if filter_compiled is not None:
        filters = [evaluate_segment_filter(s, filter_compiled, indexed_filter_plan) for s in segs]
    mt_pks, mt_seqs, _vecs, mt_row_refs, mt_table = memtable.to_search_snapshot(
        vector_field=vector_field,
        partition_names=partition_names,
        include_table=filter_compiled is not None,
    )
    owners: list[Any] = list(segs)
    refs = None
    if mt_pks:
        pk_parts.append(_as_array(mt_pks))
        seq_parts.append(np.asarray(mt_seqs, dtype=np.int64))
        owners.append(memtable)
        refs = list(mt_row_refs)
        if filter_compiled is not None and mt_table is not None:
            filters.append(evaluate_mask(filter_compiled, mt_table))
    if not pk_parts:
        empty = np.zeros(0, dtype=bool) if filter_compiled is not None else None
        return [], np.zeros(0, dtype=np.uint64), np.zeros((0, 0), dtype=np.float32), [], empty
    pks = np.concatenate(pk_parts)
    seqs = np.concatenate(seq_parts).astype(np.uint64)
    starts = np.concatenate([[0], np.cumsum([p.size for p in pk_parts])])
    fmask = None
    if filter_compiled is not None:
        fmask = np.concatenate(filters) if filters else np.zeros(0, dtype=bool)
    return (
        _Keys(pks, keys if refs is None else None),
        seqs,
        np.zeros((pks.size, 0), dtype=np.float32),
        _Sources(owners, starts, refs),
        fmask,
    )


def build_valid_mask(
    all_pks: Sequence[Any],
    all_seqs: np.ndarray,
    delta_index: Any,
    filter_mask: np.ndarray | None = None,
    memtable: Any = None,
) -> np.ndarray:
    """Drop-in for ``milvus_lite.search.bitmap.build_valid_mask``: the same three rules
    (newest version of each key, no later tombstone in the delta index or the memtable, the
    scalar filter), computed with numpy instead of two per-row Python passes."""
    n = len(all_pks)
    if n == 0:
        return np.zeros(0, dtype=bool)
    if all_seqs.shape[0] != n:
        raise ValueError(
            f"all_pks ({n}) and all_seqs ({all_seqs.shape[0]}) must have the same length"
        )
    if filter_mask is not None and filter_mask.shape[0] != n:
        raise ValueError(
            f"filter_mask length ({filter_mask.shape[0]}) does not match all_pks length ({n})"
        )
    seqs = np.asarray(all_seqs, dtype=np.int64)
    if isinstance(all_pks, _Keys):
        pks = all_pks.array
        if all_pks.segments is not None:
            newest = np.concatenate(_cached_newest(all_pks.segments))
        else:
            newest = newest_version_masks([(pks, seqs)])[0]
    else:
        pks = _as_array(list(all_pks))
        newest = newest_version_masks([(pks, seqs)])[0]
    mask = newest.copy()
    mt = memtable.delete_index_snapshot() if memtable is not None else {}
    for tombs in (_tombstones(delta_index._map), _tombstones({k: e[0] for k, e in mt.items()})):
        hidden = _hidden(pks, seqs, tombs)
        if hidden is not None:
            mask &= ~hidden
    if filter_mask is not None:
        mask &= filter_mask.astype(bool)
    return mask


def milvus_lite_release() -> str | None:
    try:
        return version("milvus-lite")
    except PackageNotFoundError:
        return None


def install() -> bool:
    """Use this executor in the current process's Milvus Lite engine; False if not checked."""
    release = milvus_lite_release()
    if release is None or not release.startswith(CHECKED_RELEASES):
        log.warning(
            "milvus-lite %s is not a release this search executor was checked against; "
            "keeping its own",
            release,
        )
        return False
    from milvus_lite.engine import collection
    from milvus_lite.search import bitmap, executor, executor_indexed

    executor_indexed.execute_search_with_index = execute_search_with_index
    collection.execute_search_with_index = execute_search_with_index
    collection.assemble_candidates = assemble_scalar_candidates  # only query() calls it there
    bitmap.build_valid_mask = build_valid_mask  # query() and num_entities import it per call
    executor.build_valid_mask = build_valid_mask
    return True
