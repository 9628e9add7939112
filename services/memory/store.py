"""The global and candidate memories as two Milvus collections.

One class over a ``pymilvus.MilvusClient`` so the same code runs against the loopback Milvus Lite
server of the embedded stack and a Milvus standalone / distributed deployment. Every call
translates connection failures into ``BackendUnavailable`` (503) after a short retry, so a
restart of the Milvus server shows up as a brief wait, not a crash; collections released by a
restart are re-loaded transparently.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, TypeVar

import numpy as np
from pymilvus import DataType, MilvusClient, MilvusException

from services.errors import BackendUnavailable, Conflict, InvalidInput
from services.memory.partitions import (  # noqa: F401 - re-exported for callers and tests
    PARTITION_PREFIX,
    RoundPartitions,
    partition_name,
    partition_round,
    put_rows,
)
from services.memory.retrying import ConnectionLost, milvus_retrying, translate_error
from services.memory.rows import Layout, gap, hit, output_fields, record, to_row, vector
from services.memory.schemas import (
    MAX_CAPTION_BYTES,
    MAX_UAV_ID_CHARS,
    SCALAR_FIELDS,
    Collection,
    MemoryFilter,
    MemoryHit,
    MemoryRecord,
    finite_value,
    round_number,
)

log = logging.getLogger(__name__)
T = TypeVar("T")

COLLECTIONS: tuple[Collection, ...] = ("global", "candidate")
MAX_K = 16384  # Milvus' limit on topk and on offset + limit of a query
UPSERT_BATCH = 256  # the best of the measured insert-batch curve (docs/operations.md)
_NOT_LOADED_CODE = 101
ALL = "id >= -9223372036854775807"  # Milvus wants a filter or a limit on a query
#: Scalar fields with an INVERTED index in collections made since issue #23 (the only scalar
#: index type Milvus Lite 3.2 implements; standalone Milvus builds the same).
INDEXED_SCALARS = ("uav_id", "round", "time", "time_end")


class MemoryStore:
    """CRUD and retrieval over ``<prefix>_global`` and ``<prefix>_candidate``.

    Parameters
    ----------
    client : a connected ``MilvusClient`` (see ``services.memory.client.connect``).
    dim : dimension of the caption embeddings (``Embedder.dim``).
    prefix : collection name prefix (``settings.milvus_collection_prefix``).
    retry_s : how long a call keeps retrying a lost connection before ``BackendUnavailable``.
    timeout_s : per-RPC timeout.
    """

    def __init__(
        self,
        client: MilvusClient,
        *,
        dim: int,
        prefix: str,
        retry_s: float = 5.0,
        timeout_s: float = 30.0,
    ) -> None:
        if dim < 2:
            raise InvalidInput(f"embedding dim must be >= 2, got {dim}", details={"field": "dim"})
        self.client = client
        self.dim = int(dim)
        self.prefix = prefix
        self.retry_s = retry_s
        self.timeout_s = timeout_s
        self._layouts: dict[str, Layout] = {}  # collection name -> its fields / partitions
        self._parts = RoundPartitions(client, self._call, batch=UPSERT_BATCH, timeout_s=timeout_s)

    # --- names and schema ------------------------------------------------------------------
    def name(self, collection: Collection) -> str:
        if collection not in COLLECTIONS:
            raise InvalidInput(
                f"collection must be one of {list(COLLECTIONS)}, got {collection!r}",
                details={"field": "collection"},
            )
        return f"{self.prefix}_{collection}"

    def _schema(self) -> Any:
        schema = MilvusClient.create_schema(auto_id=False, enable_dynamic_field=False)
        schema.add_field("id", DataType.INT64, is_primary=True)
        schema.add_field("uav_id", DataType.VARCHAR, max_length=MAX_UAV_ID_CHARS)
        schema.add_field("round", DataType.INT64)
        schema.add_field("frame_index", DataType.INT64)
        schema.add_field("time", DataType.DOUBLE)
        schema.add_field("time_end", DataType.DOUBLE)  # = time unless frames were folded in
        for name in ("x", "y", "z", "roll", "pitch", "yaw"):
            schema.add_field(name, DataType.DOUBLE)
        schema.add_field("caption", DataType.VARCHAR, max_length=MAX_CAPTION_BYTES)
        schema.add_field("embedding", DataType.FLOAT_VECTOR, dim=self.dim)
        schema.add_field("position", DataType.FLOAT_VECTOR, dim=3)
        schema.add_field("detections", DataType.JSON)  # ground-projected detector output
        return schema

    def _index_params(self) -> Any:
        params = self.client.prepare_index_params()
        # FLAT is exact; Milvus Lite ignores HNSW/IVF build parameters anyway. Inner product
        # over unit vectors (both sides normalised by `_vector(..., unit=True)`) is cosine
        # similarity without the per-search normalisation of the whole matrix Milvus Lite's
        # COSINE does (measured: 2-3x per search over 100k rows). COSINE collections keep it.
        params.add_index("embedding", index_type="FLAT", metric_type="IP")
        params.add_index("position", index_type="FLAT", metric_type="L2")
        for name in INDEXED_SCALARS:  # filters on them read the index, not every row
            params.add_index(name, index_type="INVERTED")
        return params

    def ensure_collections(self) -> None:
        """Create both collections if missing, check their dimension, and load them."""
        for collection in COLLECTIONS:
            name = self.name(collection)
            if not self._call(self.client.has_collection, name):
                self._call(
                    self.client.create_collection,
                    name,
                    schema=self._schema(),
                    consistency_level="Strong",
                )
                # without waiting for each build: pymilvus polls every index's state at 0.5 s
                # steps (6 indexes: 3 s per empty collection); the load below needs them
                # declared, not built
                self._call(self.client.create_index, name, self._index_params(), sync=False)
            else:
                self._check_dim(name)
            self._call(self.client.load_collection, name)

    def layout(self, collection: Collection) -> Layout:
        """The collection's :class:`Layout` (read once from Milvus, then cached)."""
        return self._layout(self.name(collection))

    def _layout(self, name: str) -> Layout:
        """Milvus Lite cannot add a field to an existing collection, so an old memory keeps
        working without detections (answers fall back to observer poses) or per-round
        partitions (searches read every row) instead of failing."""
        known = self._layouts.get(name)
        if known is None:
            desc = self._call(self.client.describe_collection, name)
            names = {f.get("name") for f in desc.get("fields", [])}
            known = Layout(detections="detections" in names, rounds="time_end" in names)
            self._layouts[name] = known
        return known

    def _has_detections(self, name: str) -> bool:
        return self._layout(name).detections

    def _output_fields(self, name: str, *, with_id: bool = True) -> list[str]:
        return output_fields(self._layout(name), with_id=with_id)

    def _expr(self, name: str, filters: MemoryFilter | None) -> str:
        """``filters`` as an expression for this collection (intervals where it has them)."""
        if filters is None:
            return ""
        return filters.to_expr(intervals=self._layout(name).rounds)

    def _check_dim(self, name: str) -> None:
        self._layouts.pop(name, None)
        self._layout(name)
        desc = self._call(self.client.describe_collection, name)
        for f in desc.get("fields", []):
            if f.get("name") == "embedding":
                dim = int(f.get("params", {}).get("dim", 0))
                if dim != self.dim:
                    raise Conflict(
                        f"collection {name} holds {dim}-d embeddings but the embedder gives "
                        f"{self.dim}-d: use another milvus_collection_prefix or the same model",
                        details={"collection": name, "dim": dim, "expected": self.dim},
                    )

    def drop_collections(self) -> None:
        """Drop both collections (tests, benchmarks, `laqa` resets)."""
        for collection in COLLECTIONS:
            name = self.name(collection)
            if self._call(self.client.has_collection, name):
                self._call(self.client.drop_collection, name)
            self._layouts.pop(name, None)
            self._parts.forget(name)

    # --- writes ----------------------------------------------------------------------------
    def upsert(
        self,
        collection: Collection,
        records: Iterable[MemoryRecord],
        *,
        flush: bool = True,
        new: bool = False,
    ) -> int:
        """Insert or overwrite rows by id; returns how many distinct ids were written.

        Every record is validated before the first row is sent, so bad input stores nothing.
        Within one call the last record of a repeated id wins. ``flush=False`` leaves sealing
        to the caller's :meth:`flush` (a pipelined writer seals once per upload, not per chunk).
        ``new=True``: the caller knows no id has a row yet (SQL ids issued by this request),
        so rows are inserted, without an upsert's delete and the per-round lookup
        (:func:`~services.memory.partitions.put_rows` says why that cannot double a row).
        """
        name = self.name(collection)
        rows: dict[int, dict[str, Any]] = {}
        layout = self._layout(name)
        for i, rec in enumerate(records):
            row = to_row(rec, i, self.dim, layout)
            rows[row["id"]] = row
        batch = list(rows.values())
        if layout.rounds:
            self._parts.write(name, batch, new=new)
        else:
            for start in range(0, len(batch), UPSERT_BATCH):
                rows = batch[start : start + UPSERT_BATCH]
                put_rows(self.client, self._call, name, rows, new=new, timeout_s=self.timeout_s)
        if batch and flush:
            # Seal what was written: Milvus searches a growing segment by brute force
            # (measured: 540 ms for a top-5 over 10k rows) but a sealed one through its index
            # (41 ms); a flush costs ≈ 40 ms per batch.
            self._call(self.client.flush, name)
        return len(batch)

    def rounds(self, collection: Collection) -> list[int]:
        """The rounds that have a partition in ``collection`` (empty for an old layout)."""
        name = self.name(collection)
        if not self._layout(name).rounds:
            return []
        return self._parts.rounds(name)

    def drop_rounds(self, collection: Collection, rounds: Sequence[int]) -> int:
        """Remove every row of ``rounds``: their partitions are dropped (no per-row tombstones,
        which every later search would pay for); an old layout deletes by filter. Returns how
        many rounds were removed."""
        name = self.name(collection)
        rounds = sorted({round_number(r, "rounds") for r in rounds})
        if not rounds:
            return 0
        if not self._layout(name).rounds:
            self._call(self.client.delete, name, filter=MemoryFilter(rounds=rounds).to_expr())
            return len(rounds)
        return self._parts.drop(name, rounds)

    def _partitions_for(self, name: str, filters: MemoryFilter | None) -> list[str] | None:
        """The partitions a filtered read must touch (None: all of them; []: none can match).

        Asked of Milvus on each round-filtered read: another process may have made a round's
        partition since, and a cached list would silently miss its rows.
        """
        if not self._layout(name).rounds:
            return None
        return self._parts.for_filter(name, filters)

    def flush(self, collection: Collection) -> None:
        """Seal the rows written with ``upsert(..., flush=False)``."""
        self._call(self.client.flush, self.name(collection))

    def delete(self, collection: Collection, ids: Sequence[int]) -> None:
        ids = [int(i) for i in ids]
        if ids:
            self._call(self.client.delete, self.name(collection), ids=ids)

    def delete_where(self, collection: Collection, filters: MemoryFilter) -> None:
        """Delete every row matching ``filters`` (refuses an unrestricted filter)."""
        name = self.name(collection)
        expr = self._expr(name, filters)
        if not expr:
            raise InvalidInput(
                "delete_where needs a non-empty filter", details={"field": "filters"}
            )
        self._call(self.client.delete, name, filter=expr)

    # --- reads -----------------------------------------------------------------------------
    def get(self, collection: Collection, ids: Sequence[int]) -> list[MemoryRecord]:
        """Records by id (with embeddings), in the order of ``ids``; unknown ids are skipped."""
        ids = [int(i) for i in ids]
        if not ids:
            return []
        rows = self._call(
            self.client.get,
            self.name(collection),
            ids=ids,
            output_fields=[*self._output_fields(self.name(collection)), "embedding"],
        )
        by_id = {int(r["id"]): record(r) for r in rows}
        return [by_id[i] for i in ids if i in by_id]

    def has_collection(self, collection: Collection) -> bool:
        """Whether the collection exists (a check must not create it as a side effect)."""
        return bool(self._call(self.client.has_collection, self.name(collection)))

    def scan(
        self,
        collection: Collection,
        *,
        output_fields: Sequence[str] = SCALAR_FIELDS,
        batch_size: int = 4096,
    ) -> Iterator[list[dict[str, Any]]]:
        """Every row of ``collection`` (no embeddings), one page of ``batch_size`` at a time.

        For whole-memory passes (``laqa doctor``) past the 16384-row cap of :meth:`query`;
        each page is fetched through the same retry / error translation as every other call.
        """
        name = self.name(collection)
        fields = list(dict.fromkeys(["id", *output_fields]))
        it = self._call(
            self.client.query_iterator, name, batch_size=batch_size, filter="", output_fields=fields
        )
        try:
            while page := self._call(lambda: it.next()):
                yield page
        finally:
            it.close()

    def existing_ids(self, collection: Collection, ids: Sequence[int]) -> set[int]:
        """Which of ``ids`` have a row in ``collection`` (chunked primary-key lookups)."""
        out: set[int] = set()
        ids = [int(i) for i in ids]
        for start in range(0, len(ids), UPSERT_BATCH):
            rows = self._call(
                self.client.get,
                self.name(collection),
                ids=ids[start : start + UPSERT_BATCH],
                output_fields=["id"],
            )
            out.update(int(r["id"]) for r in rows)
        return out

    def count(self, collection: Collection, filters: MemoryFilter | None = None) -> int:
        name = self.name(collection)
        parts = self._partitions_for(name, filters)
        if parts == []:
            return 0
        rows = self._call(
            self.client.query,
            name,
            filter=self._expr(name, filters),
            output_fields=["count(*)"],
            partition_names=parts,
        )
        return int(rows[0]["count(*)"]) if rows else 0

    def query(
        self,
        collection: Collection,
        filters: MemoryFilter | None = None,
        limit: int = 100,
        *,
        offset: int = 0,
        with_embeddings: bool = False,
    ) -> list[MemoryRecord]:
        """List rows matching ``filters``: a page of ``limit`` from ``offset``, ordered by id.

        Embeddings are left out (``embedding=()``) unless asked for: listings rarely need them.
        """
        limit = _check_k(limit, "limit")
        if isinstance(offset, bool) or not isinstance(offset, int) or offset < 0:
            raise InvalidInput("offset must be a non-negative integer", details={"field": "offset"})
        if offset + limit > MAX_K:
            raise InvalidInput(
                f"offset + limit must be at most {MAX_K}", details={"field": "offset"}
            )
        name = self.name(collection)
        parts = self._partitions_for(name, filters)
        if parts == []:
            return []
        fields = self._output_fields(name)
        if with_embeddings:
            fields.append("embedding")
        rows = self._call(
            self.client.query,
            name,
            filter=self._expr(name, filters) or ALL,
            output_fields=fields,
            limit=limit,
            offset=offset,
            partition_names=parts,
        )
        return sorted((record(r) for r in rows), key=lambda r: r.id)

    def search_text(
        self,
        collection: Collection,
        query_vec: Sequence[float] | np.ndarray,
        *,
        k: int,
        filters: MemoryFilter | None = None,
    ) -> list[MemoryHit]:
        """Top-``k`` by cosine similarity of caption embeddings (score = similarity).

        Stored and query embeddings are unit vectors, so the index's inner product is the
        cosine similarity.
        """
        k = _check_k(k, "k")
        vec = vector(query_vec, self.dim, "query_vec", unit=True)
        rows = self._search(collection, "embedding", vec, k, filters)
        return [hit(r["entity"] | {"id": r["id"]}, float(r["distance"]), "text") for r in rows]

    def search_text_many(
        self,
        collection: Collection,
        query_vecs: Sequence[Sequence[float]] | np.ndarray,
        *,
        k: int,
        filters: MemoryFilter | None = None,
    ) -> list[list[MemoryHit]]:
        """:meth:`search_text` for several query vectors in one Milvus call, one list each.

        One round trip instead of one per vector. The server's work is barely shared: Milvus
        Lite's brute force reads every row for each query vector. Measured over 10⁵ rows
        (``benchmarks/lite_batch_cost.py``, top-5): 47 server CPU-ms for one vector, 104 for
        two, 101 for three; top-200: 89, 186, 208 (the rows returned cost too).
        """
        k = _check_k(k, "k")
        vecs = [
            vector(v, self.dim, f"query_vecs[{i}]", unit=True) for i, v in enumerate(query_vecs)
        ]
        if not vecs:
            return []
        res = self._search_many(collection, "embedding", vecs, k, filters)
        return [
            [hit(r["entity"] | {"id": r["id"]}, float(r["distance"]), "text") for r in rows]
            for rows in res
        ]

    def search_position(
        self,
        collection: Collection,
        xyz: Sequence[float] | np.ndarray,
        *,
        k: int,
        filters: MemoryFilter | None = None,
        radius_m: float | None = None,
    ) -> list[MemoryHit]:
        """The ``k`` frames taken nearest to ``xyz`` (metres), optionally within ``radius_m``.

        Score is minus the Euclidean distance in metres. The radius is applied to the exact
        nearest-``k`` list, which equals the nearest ``k`` within the radius.
        """
        k = _check_k(k, "k")
        vec = vector(xyz, 3, "xyz")
        if radius_m is not None and (finite_value(radius_m, "radius_m") < 0):
            raise InvalidInput("radius_m must be >= 0", details={"field": "radius_m"})
        rows = self._search(collection, "position", vec, k, filters)
        hits = []
        for r in rows:
            dist_m = math.sqrt(max(float(r["distance"]), 0.0))  # Milvus L2 is squared
            if radius_m is not None and dist_m > radius_m:
                continue
            hits.append(hit(r["entity"] | {"id": r["id"]}, -dist_m, "position"))
        return hits

    def search_time(
        self,
        collection: Collection,
        t0: float,
        t1: float,
        *,
        k: int,
        filters: MemoryFilter | None = None,
    ) -> list[MemoryHit]:
        """Up to ``k`` frames with ``t0 <= time <= t1``, returned in time order.

        When more than ``k`` frames fall in the window, the ``k`` nearest its centre are kept
        (a question about "around 10:30" wants the frames closest to 10:30).
        Score is ``1 / (1 + |time - centre|)``. A keyframe's distance is that of the nearest
        instant of its interval (0 when the centre falls inside it).
        """
        k = _check_k(k, "k")
        window = MemoryFilter(time_window=(t0, t1))
        f = window.merge(filters)
        centre = 0.5 * (window.time_window[0] + window.time_window[1])  # type: ignore[index]
        name = self.name(collection)
        expr = self._expr(name, f)
        parts = self._partitions_for(name, f)
        if parts == []:
            return []
        # One query serves the usual short window; only a window holding more rows than one
        # query may return is scanned (each Milvus Lite scalar call costs a full pass).
        rows = self._call(
            self.client.query,
            name,
            filter=expr,
            output_fields=self._output_fields(name),
            limit=MAX_K,
            partition_names=parts,
        )
        if len(rows) >= MAX_K:
            keys = ["id", "time", "time_end"] if self._layout(name).rounds else ["id", "time"]
            rows = self._scan(name, expr, keys, parts)
        rows.sort(key=lambda r: (gap(r, centre), int(r["id"])))
        rows = rows[:k]
        if rows and "caption" not in rows[0]:
            chosen = [int(r["id"]) for r in rows]
            rows = self._call(
                self.client.get, name, ids=chosen, output_fields=self._output_fields(name)
            )
        hits = [hit(r, 1.0 / (1.0 + gap(r, centre)), "time") for r in rows]
        hits.sort(key=lambda h: (h.time, h.id))
        return hits

    def search_time_windows(
        self,
        collection: Collection,
        windows: Sequence[tuple[str, float, float]],
        *,
        limit: int = MAX_K,
        filters: MemoryFilter | None = None,
        near: Sequence[tuple[float, float, float]] | None = None,
    ) -> list[MemoryHit]:
        """Frames of ``(uav_id, t0, t1)`` windows (any of them), in one query, time-ordered.

        The QA agent checks several sightings' neighbourhoods at once; one query with an OR of
        windows costs one pass over the collection instead of one per window. Score is 1.
        ``near``, one ``(x, y, r)`` per window, also keeps only frames taken within the square
        of half-side ``r`` metres around ``(x, y)``: the agent asks for the frames that saw the
        same ground, and a fast filter on the pose fields returns (and ships) only those.
        """
        limit = _check_k(limit, "limit")
        if near is not None and len(near) != len(windows):
            raise InvalidInput(
                f"near has {len(near)} entries for {len(windows)} windows",
                details={"field": "near"},
            )
        name = self.name(collection)
        parts = []
        for i, (uav, t0, t1) in enumerate(windows):
            w = MemoryFilter(uav_ids=[uav], time_window=(t0, t1))
            expr = self._expr(name, w)
            if near is not None:
                x, y, r = (finite_value(v, f"near[{i}]") for v in near[i])
                if r < 0:
                    raise InvalidInput(f"near[{i}] radius must be >= 0", details={"field": "near"})
                expr += (
                    f" and x >= {x - r:.6f} and x <= {x + r:.6f}"
                    f" and y >= {y - r:.6f} and y <= {y + r:.6f}"
                )
            parts.append(f"({expr})")
        if not parts:
            return []
        expr = " or ".join(parts)
        base = self._expr(name, filters)
        if base:
            expr = f"({base}) and ({expr})"
        partitions = self._partitions_for(name, filters)
        if partitions == []:
            return []
        rows = self._call(
            self.client.query,
            name,
            filter=expr,
            output_fields=self._output_fields(name),
            limit=limit,
            partition_names=partitions,
        )
        hits = [hit(r, 1.0, "time") for r in rows]
        hits.sort(key=lambda h: (h.time, h.id))
        return hits

    # --- plumbing --------------------------------------------------------------------------
    def _search(
        self,
        collection: Collection,
        field: str,
        vec: list[float],
        k: int,
        filters: MemoryFilter | None,
    ) -> list[dict[str, Any]]:
        return self._search_many(collection, field, [vec], k, filters)[0]

    def _search_many(
        self,
        collection: Collection,
        field: str,
        vecs: list[list[float]],
        k: int,
        filters: MemoryFilter | None,
    ) -> list[list[dict[str, Any]]]:
        name = self.name(collection)
        parts = self._partitions_for(name, filters)
        if parts == []:
            return [[] for _ in vecs]
        res = self._call(
            self.client.search,
            name,
            data=vecs,
            anns_field=field,
            filter=self._expr(name, filters),
            limit=k,
            output_fields=self._output_fields(name, with_id=False),
            partition_names=parts,
        )
        out = [list(r) for r in res] if res else []
        return out + [[] for _ in range(len(vecs) - len(out))]

    def _scan(
        self,
        name: str,
        expr: str,
        output_fields: list[str],
        partitions: list[str] | None = None,
    ) -> list[dict[str, Any]]:
        """Every row matching ``expr`` (only ``output_fields``), past the 16384-row query cap."""

        def run() -> list[dict[str, Any]]:
            it = self.client.query_iterator(
                name,
                batch_size=4096,
                filter=expr,
                output_fields=output_fields,
                partition_names=partitions,
            )
            out: list[dict[str, Any]] = []
            try:
                while batch := it.next():
                    out.extend(batch)
            finally:
                it.close()
            return out

        return self._call(run)

    def _call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run one pymilvus call with a connection retry, a reload after restarts, clean errors."""
        if _takes_timeout(fn):
            kwargs.setdefault("timeout", self.timeout_s)
        reloaded = False

        def once() -> T:
            nonlocal reloaded
            try:
                return fn(*args, **kwargs)
            except MilvusException as exc:
                code = getattr(exc, "code", None)
                msg = str(getattr(exc, "message", exc))
                not_loaded = code == _NOT_LOADED_CODE or "call load()" in msg
                if not (not_loaded and not reloaded and args and isinstance(args[0], str)):
                    raise translate_error(exc) from exc
            reloaded = True  # released by a restart: load it once and call again at once
            self._reload(args[0])
            try:
                return fn(*args, **kwargs)
            except MilvusException as exc:
                raise translate_error(exc) from exc

        try:
            return milvus_retrying(self.retry_s, ConnectionLost)(once)
        except ConnectionLost as exc:
            raise BackendUnavailable(
                f"Milvus at {_uri(self.client)} is unreachable: {exc}",
                details={"backend": "milvus"},
            ) from exc.__cause__

    def _reload(self, name: str) -> None:
        try:
            self.client.load_collection(name, timeout=self.timeout_s)
        except MilvusException as exc:  # the retry loop reports the real failure
            log.warning("reloading %s failed: %s", name, exc)


def _takes_timeout(fn: Callable[..., Any]) -> bool:
    return getattr(fn, "__self__", None) is not None and fn.__name__ != "query_iterator"


def _uri(client: MilvusClient) -> str:
    return str(getattr(client, "_laqa_uri", "the configured URI"))


def _check_k(k: Any, name: str) -> int:
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= MAX_K:
        raise InvalidInput(f"{name} must be an integer in 1..{MAX_K}", details={"field": name})
    return int(k)
