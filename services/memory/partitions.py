"""Partition routing of the issue #23 layout: one Milvus partition per round.

A round-filtered read touches only its rounds' partitions; dropping a round drops a partition
(no per-row tombstones every later search would pay for). The store hands its retrying call
wrapper in, so every call here gets the same retry and error translation as the store's own.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

from pymilvus import MilvusClient

from services.errors import AppError
from services.memory.schemas import MemoryFilter

log = logging.getLogger(__name__)

PARTITION_PREFIX = "r"  # one partition per round: "r0", "r1", ...


def partition_name(round_no: int) -> str:
    return f"{PARTITION_PREFIX}{int(round_no)}"


def partition_round(name: str) -> int | None:
    """The round of a per-round partition name (None for ``_default`` and foreign names)."""
    rest = name[len(PARTITION_PREFIX) :]
    return int(rest) if name.startswith(PARTITION_PREFIX) and rest.isdigit() else None


def matching(parts: Sequence[str], filters: MemoryFilter) -> list[str]:
    """The per-round partitions among ``parts`` whose round ``filters`` admits."""
    keep = []
    for p in parts:
        r = partition_round(p)
        if r is None:
            continue
        if filters.rounds is not None and r not in filters.rounds:
            continue
        if filters.max_round is not None and r > filters.max_round:
            continue
        keep.append(p)
    return keep


def put_rows(
    client: MilvusClient,
    call: Callable[..., Any],
    name: str,
    rows: list[dict[str, Any]],
    *,
    partition: str | None = None,
    new: bool = False,
    timeout_s: float = 30.0,
) -> None:
    """Write one batch: ``insert`` when the caller knows none of the ids has a row (``new``),
    else ``upsert``.

    Milvus checks no primary key on insert (a second insert of an id makes a second row), so
    the insert is tried once, without the connection retry: if it fails its outcome is
    unknown, and the batch is upserted instead, which overwrites whatever part landed.
    """
    kwargs: dict[str, Any] = {} if partition is None else {"partition_name": partition}
    if new:
        try:
            client.insert(name, rows, timeout=timeout_s, **kwargs)
            return
        except Exception as exc:  # noqa: BLE001 - upserted below, through the retry
            log.info("insert of %d rows into %s failed, upserting: %s", len(rows), name, exc)
    call(client.upsert, name, rows, **kwargs)


class RoundPartitions:
    """The per-round partitions of the store's collections (created on first write).

    ``call`` runs one pymilvus call with the store's retry (``MemoryStore._call``);
    ``batch`` is the rows per upsert call.
    """

    def __init__(
        self,
        client: MilvusClient,
        call: Callable[..., Any],
        *,
        batch: int,
        timeout_s: float,
    ) -> None:
        self.client = client
        self.call = call
        self.batch = batch
        self.timeout_s = timeout_s
        self._known: dict[str, set[str]] = {}  # partitions known to exist, per collection

    def forget(self, name: str) -> None:
        self._known.pop(name, None)

    def for_filter(self, name: str, filters: MemoryFilter | None) -> list[str] | None:
        """The partitions a filtered read must touch (None: all of them; []: none can match).

        Asked of Milvus on each round-filtered read: another process may have made a round's
        partition since, and a cached list would silently miss its rows.
        """
        if filters is None or (filters.rounds is None and filters.max_round is None):
            return None
        return matching(self.call(self.client.list_partitions, name), filters)

    def rounds(self, name: str) -> list[int]:
        parts = self.call(self.client.list_partitions, name)
        return sorted(r for p in parts if (r := partition_round(p)) is not None)

    def write(self, name: str, batch: list[dict[str, Any]], *, new: bool = False) -> None:
        """Upsert rows into their round's partition; a row whose round changed leaves the old one.

        An upsert only overwrites within the partition it names, so a frame that moves round
        (a candidate re-sent in a later pilot round) is deleted first, else a search of the
        old round's partition alone would still see it there. Costs one primary-key lookup
        per batch, skipped for ``new`` rows (no row of theirs exists: see :func:`put_rows`).
        """
        by_round: dict[int, list[dict[str, Any]]] = {}
        for row in batch:
            by_round.setdefault(row["round"], []).append(row)
        for start in range(0, 0 if new else len(batch), self.batch):
            ids = [r["id"] for r in batch[start : start + self.batch]]
            new_round = {r["id"]: r["round"] for r in batch[start : start + self.batch]}
            old = self.call(self.client.get, name, ids=ids, output_fields=["round"])
            moved = [int(r["id"]) for r in old if int(r["round"]) != new_round[int(r["id"])]]
            if moved:
                self.call(self.client.delete, name, ids=moved)
                # Sealed at once: Milvus Lite forgets an unsealed delete when the same key is
                # inserted again, and the old partition would show the row again.
                self.call(self.client.flush, name)
        for round_no, rows in sorted(by_round.items()):
            part = self.ensure(name, round_no)
            for start in range(0, len(rows), self.batch):
                put_rows(
                    self.client,
                    self.call,
                    name,
                    rows[start : start + self.batch],
                    partition=part,
                    new=new,
                    timeout_s=self.timeout_s,
                )

    def ensure(self, name: str, round_no: int) -> str:
        """The round's partition, created if missing (by this or another process)."""
        part = partition_name(round_no)
        known = self._known.setdefault(name, set())
        if part not in known:
            if not self.call(self.client.has_partition, name, part):
                try:
                    self.call(self.client.create_partition, name, part)
                except AppError:  # created by another process in between?
                    if not self.call(self.client.has_partition, name, part):
                        raise
            known.add(part)
        return part

    def drop(self, name: str, rounds: Sequence[int]) -> int:
        """Drop the partitions of ``rounds`` that exist; returns how many were dropped."""
        have = set(self.rounds(name))
        done = 0
        for r in rounds:
            if r not in have:
                continue
            part = partition_name(r)
            try:  # standalone Milvus drops only a released partition; Lite cannot release one
                self.client.release_partitions(name, [part], timeout=self.timeout_s)
            except Exception as exc:  # noqa: BLE001 - the drop below reports a real failure
                log.debug("releasing %s/%s: %s", name, part, exc)
            self.call(self.client.drop_partition, name, part)
            self._known.get(name, set()).discard(part)
            done += 1
        self.call(self.client.load_collection, name)
        return done
