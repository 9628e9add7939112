"""Pipelined vector writes and the process's frame budget (backpressure).

One upload's frames are embedded and written in chunks: while Milvus takes chunk *i* (gRPC,
another process) this thread embeds chunk *i + 1*; at most ``depth`` chunks are in flight, so
the memory one upload holds for vectors is bounded by ``chunk × depth`` whatever the batch
size. Sealing (a Milvus flush: the memtable written out as a segment) is left to a
:class:`Sealer`: an upload seals a collection only once ``seal_rows`` rows are unsealed, and
an idle timer seals the rest. A flush per upload of 1000 frames was a third of Milvus Lite's
CPU, and each made a small segment for its compaction to merge again; unsealed rows are as
durable (Milvus Lite's WAL) and as visible (strong consistency) as sealed ones. The SQL rows
were committed ``pending`` before any of this, so a process that dies here leaves them for
``retry_pending``; a chunk that fails marks only its own frames ``failed``.

:class:`FrameBudget` caps the frames a process writes at once: a fast uploader waits, then is
told 503 + ``Retry-After`` instead of piling request bodies up in memory.
"""

from __future__ import annotations

import logging
import threading
import weakref
from collections import deque
from collections.abc import Callable, Collection, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

import numpy as np

from services.errors import AppError, BackendUnavailable

log = logging.getLogger(__name__)

Records = dict[str, list[Any]]  # target collection -> MemoryRecords


def error_text(exc: BaseException) -> str:
    msg = exc.message if isinstance(exc, AppError) else str(exc)
    return f"vector store: {type(exc).__name__}: {msg}"


def write_vectors(
    store: Any,
    embedder: Any,
    frames: Sequence[Any],
    *,
    records_for: Callable[[Sequence[Any], np.ndarray], Records],
    chunk: int = 256,
    depth: int = 2,
    new_ids: Collection[int] = frozenset(),
    sealer: Sealer | None = None,
) -> dict[int, str]:
    """Embed and upsert ``frames`` (SQL ``Frame`` rows with captions) in overlapped chunks.

    ``records_for(frames, vectors)`` builds each collection's records for one chunk. The
    records of ``new_ids`` (frames whose SQL row this request made, so no vector of theirs
    can exist) are inserted, not upserted: no delete and no lookup per row. Returns
    ``{frame id: error}`` for the frames whose vectors did not land (empty: all written).
    ``sealer`` decides when the written collections are sealed (None: at the end of this call).
    """
    errors: dict[int, str] = {}
    written: dict[str, int] = {}
    inflight: deque[tuple[Sequence[Any], Future[None]]] = deque()

    def settle(keep: int) -> None:
        while len(inflight) > keep:
            part, fut = inflight.popleft()
            try:
                fut.result()
            except Exception as exc:  # noqa: BLE001 - recorded per frame, retried later
                log.warning("vector write of %d frames failed: %s", len(part), exc)
                errors.update({f.id: error_text(exc) for f in part})

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vector-writer") as pool:
        for start in range(0, len(frames), max(1, chunk)):
            part = frames[start : start + max(1, chunk)]
            try:
                by_target = records_for(part, embedder.encode([f.caption or "" for f in part]))
            except Exception as exc:  # noqa: BLE001 - the embedder failed: same as a write
                errors.update({f.id: error_text(exc) for f in part})
                continue
            settle(max(0, depth - 1))  # backpressure: never more than `depth` chunks held
            for t, recs in by_target.items():
                if recs:
                    written[t] = written.get(t, 0) + len(recs)
            inflight.append((part, pool.submit(_upsert_all, store, by_target, new_ids)))
        settle(0)
    try:
        if sealer is None:
            for target in sorted(written):
                store.flush(target)
        else:
            sealer.wrote(written)
    except Exception as exc:  # noqa: BLE001 - unsealed rows: write them again on retry
        log.warning("sealing %s failed: %s", sorted(written), exc)
        errors.update({f.id: error_text(exc) for f in frames if f.id not in errors})
    return errors


class Sealer:
    """When one store's collections are sealed: at ``seal_rows`` unsealed rows, or idle.

    :meth:`wrote` counts an upload's rows per collection and flushes, in the caller's thread,
    every collection that reached ``seal_rows`` (0: every collection written, each upload, as
    before); a flush that fails raises, so the upload reports its frames failed as it always
    did. The rest are sealed by a timer ``idle_s`` after the last upload, so a stream that
    stops leaves no unsealed rows for its searches to scan apart from the sealed segments.
    Thread-safe: uploads of one process share their store's sealer (:func:`sealer_for`).
    """

    def __init__(self, store: Any, *, seal_rows: int, idle_s: float) -> None:
        self.store = weakref.proxy(store)  # the registry's value must not keep its key alive
        self.seal_rows = seal_rows
        self.idle_s = idle_s
        self.unsealed: dict[str, int] = {}
        self.flushes = 0
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None

    def wrote(self, rows: dict[str, int]) -> None:
        with self._lock:
            for target, n in rows.items():
                self.unsealed[target] = self.unsealed.get(target, 0) + n
            due = sorted(t for t, n in self.unsealed.items() if n >= max(1, self.seal_rows))
        try:
            for target in due:
                self._seal(target)
        finally:
            with self._lock:
                self._arm()

    def seal_all(self) -> None:
        """Seal every collection with unsealed rows now (the idle timer; shutdown)."""
        with self._lock:
            targets = sorted(self.unsealed)
        for target in targets:
            try:
                self._seal(target)
            except Exception as exc:  # noqa: BLE001 - the rows are in the WAL; next upload seals
                log.warning("idle seal of %s failed: %s", target, exc)

    def _seal(self, target: str) -> None:
        with self._lock:
            pending = self.unsealed.pop(target, 0)
        try:
            self.store.flush(target)
        except BaseException:
            with self._lock:  # still unsealed: counted again
                self.unsealed[target] = self.unsealed.get(target, 0) + pending
            raise
        with self._lock:
            self.flushes += 1

    def _arm(self) -> None:
        """(Re)start the idle timer; called with the lock held."""
        if self._timer is not None:
            self._timer.cancel()
        self._timer = None
        if self.unsealed:
            self._timer = threading.Timer(self.idle_s, self.seal_all)
            self._timer.daemon = True
            self._timer.start()


_sealers: weakref.WeakKeyDictionary[Any, Sealer] = weakref.WeakKeyDictionary()
_sealers_lock = threading.Lock()


def sealer_for(store: Any, *, seal_rows: int, idle_s: float) -> Sealer:
    """The process's sealer of ``store`` (one per store object, made on first use)."""
    with _sealers_lock:
        s = _sealers.get(store)
        if s is None:
            s = _sealers[store] = Sealer(store, seal_rows=seal_rows, idle_s=idle_s)
        s.seal_rows, s.idle_s = seal_rows, idle_s
        return s


def _upsert_all(store: Any, by_target: Records, new_ids: Collection[int]) -> None:
    for target, records in by_target.items():
        new = [r for r in records if r.id in new_ids]
        old = [r for r in records if r.id not in new_ids]
        if new:
            store.upsert(target, new, flush=False, new=True)
        if old:
            store.upsert(target, old, flush=False)


class IngestionBusy(BackendUnavailable):
    """This process is writing as many frames as it may hold (503 + ``Retry-After``)."""

    code = "ingestion_busy"

    def __init__(self, message: str, *, details: Any = None, retry_after_s: int = 1) -> None:
        super().__init__(message, details=details)
        self.headers = {"Retry-After": str(retry_after_s)}


class FrameBudget:
    """Frames being written by this process at once (thread-safe).

    A batch larger than the whole budget still runs, alone, so no valid batch is refused
    forever.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.used = 0
        self._cond = threading.Condition()

    @contextmanager
    def hold(self, n: int, *, wait_s: float) -> Iterator[None]:
        need = min(n, self.limit)
        with self._cond:
            if not self._cond.wait_for(lambda: self.used + need <= self.limit, timeout=wait_s):
                raise IngestionBusy(
                    f"ingestion is writing {self.used} frames (limit {self.limit}): send again",
                    details={"field": "frames", "in_flight": self.used, "limit": self.limit},
                )
            self.used += need
        try:
            yield
        finally:
            with self._cond:
                self.used -= need
                self._cond.notify_all()


_budgets: dict[int, FrameBudget] = {}
_budgets_lock = threading.Lock()


def budget_for(limit: int) -> FrameBudget:
    """The process-wide budget of this size (one per configured limit)."""
    with _budgets_lock:
        if limit not in _budgets:
            _budgets[limit] = FrameBudget(limit)
        return _budgets[limit]
