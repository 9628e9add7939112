"""Are the SQL rows and the Milvus vectors of the memory still the same set? Find and repair.

A frame lives in two stores: its row (and its ``memories`` / ``pilots`` membership) in SQL, its
vector in Milvus (id = frame id). The write path (``service.ingest_frames``) keeps them in step
through ``status``, but a store can still lose or gain rows behind its back: a Milvus volume
restored from an older snapshot, a collection dropped by hand, a SQL database restored without
its Milvus, a vector written by a tool that bypassed the API. This module finds every kind of
dangling row, page by page so a memory of 100k+ frames never sits in one query:

- ``missing``: a frame marked ``stored`` whose vector is absent from the collection it belongs in
  (repair: mark it ``pending`` and re-embed it from the stored caption via ``retry_pending``);
- ``orphans``: a vector with no SQL frame / membership behind it (repair: delete the vector);
- ``duplicates``: one id seen more than once in a collection (repair: delete, then re-write);
- ``stale``: both present but the vector's uav / index / round / time / caption disagree with
  SQL (repair: re-write it from SQL, which is the source of truth);
- ``unfinished``: frames still ``pending`` / ``failed`` (not an inconsistency by itself: the
  retry queue; repair runs that retry);
- ``folded``: global-memory frames stored as observations of a keyframe (keyframe policy):
  counted, never expected to have a vector of their own;
- ``missing_blobs`` (a frame names an image whose file is gone) and ``unreferenced_blobs`` (a
  file no frame names, e.g. written before a refused request): reported only. A missing image
  cannot be recreated, and an unreferenced file may belong to an upload in flight.
- ``stale_jobs``: jobs ``running`` with a heartbeat older than ``stale_after_s``: reported only,
  the GAE reaper re-queues them.

Races with live ingestion: Milvus is read before SQL, and the write path commits SQL before it
writes a vector, so a vector seen in Milvus always has its committed row; suspects of either
kind are confirmed by a second lookup before they are reported or repaired.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import select
from sqlalchemy.orm import Session

from services.db.models import Frame, Memory, Pilot
from services.memory.store import COLLECTIONS, MemoryStore

SQL_PAGE = 1000
MILVUS_PAGE = 16384  # the most one query may return: in Milvus Lite each page is a full pass
SAMPLE = 20  # ids shown per finding in reports
_VECTOR_FIELDS = ("uav_id", "round", "frame_index", "time", "x", "y", "z", "caption")


@dataclass
class CollectionCheck:
    """Findings for one Milvus collection (``global`` or ``candidate``)."""

    collection: str
    expected: int = 0  # SQL membership rows: vectors that should exist
    vectors: int = 0  # rows Milvus holds
    missing: list[int] = field(default_factory=list)
    orphans: list[int] = field(default_factory=list)
    duplicates: list[int] = field(default_factory=list)
    stale: list[int] = field(default_factory=list)
    unfinished: list[int] = field(default_factory=list)
    folded: int = 0  # observations folded into a keyframe: members without a vector of their own

    @property
    def problems(self) -> int:
        return len(self.missing) + len(self.orphans) + len(self.duplicates) + len(self.stale)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "expected": self.expected,
            "vectors": self.vectors,
            "folded": self.folded,
        }
        for name in ("missing", "orphans", "duplicates", "stale", "unfinished"):
            ids = getattr(self, name)
            out[name] = {"count": len(ids), "sample": ids[:SAMPLE]}
        return out


@dataclass
class ConsistencyReport:
    frames: int = 0
    collections: dict[str, CollectionCheck] = field(default_factory=dict)
    frames_without_membership: list[int] = field(default_factory=list)
    missing_blobs: list[int] = field(default_factory=list)  # frame ids
    unreferenced_blobs: list[str] = field(default_factory=list)  # sha256 names
    stale_jobs: list[str] = field(default_factory=list)

    @property
    def problems(self) -> int:
        """Dangling rows of either store (what ``--repair`` fixes, plus missing images)."""
        return sum(c.problems for c in self.collections.values()) + len(self.missing_blobs)

    @property
    def unfinished(self) -> int:
        return len({i for c in self.collections.values() for i in c.unfinished})

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.problems == 0,
            "problems": self.problems,
            "frames": self.frames,
            "unfinished_frames": self.unfinished,
            "collections": {k: c.to_dict() for k, c in self.collections.items()},
            "frames_without_membership": _sample(self.frames_without_membership),
            "missing_blobs": _sample(self.missing_blobs),
            "unreferenced_blobs": _sample(self.unreferenced_blobs),
            "stale_jobs": _sample(self.stale_jobs),
        }


@dataclass
class RepairReport:
    before: ConsistencyReport
    after: ConsistencyReport
    deleted_vectors: dict[str, int] = field(default_factory=dict)
    requeued_frames: int = 0  # marked pending to be re-embedded and re-written
    retried: int = 0
    stored: int = 0
    failed: int = 0
    errors: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.after.problems == 0,
            "deleted_vectors": self.deleted_vectors,
            "requeued_frames": self.requeued_frames,
            "retry": {
                "attempted": self.retried,
                "stored": self.stored,
                "failed": self.failed,
                "errors": self.errors,
            },
            "before": self.before.to_dict(),
            "after": self.after.to_dict(),
        }


def _sample(items: list[Any]) -> dict[str, Any]:
    return {"count": len(items), "sample": items[:SAMPLE]}


# --- the check -------------------------------------------------------------------------------
def open_check_store(settings: Any, *, retry_s: float = 2.0) -> MemoryStore:
    """A store to check with, without loading the embedding model or creating collections.

    The dimension is read from the existing collection: a check neither writes nor searches,
    so any dimension does when there is no collection yet.
    """
    from services.memory.client import connect

    client = connect(settings, retry_s=retry_s)
    prefix = settings.milvus_collection_prefix
    dim = 384
    name = f"{prefix}_global"
    if client.has_collection(name):
        for f in client.describe_collection(name).get("fields", []):
            if f.get("name") == "embedding":
                dim = int(f.get("params", {}).get("dim", 0)) or dim
    return MemoryStore(client, dim=dim, prefix=prefix)


def check(
    session: Session,
    store: MemoryStore,
    *,
    blob_root: Path | None = None,
    stale_after_s: float | None = None,
    page_size: int = SQL_PAGE,
) -> ConsistencyReport:
    """Compare every SQL frame with both Milvus collections (read-only)."""
    report = ConsistencyReport()
    vectors: dict[str, dict[int, tuple[Any, ...]]] = {}
    for coll in COLLECTIONS:
        cc = CollectionCheck(coll)
        report.collections[coll] = cc
        vectors[coll] = _scan_vectors(store, coll, cc)  # Milvus first: see the module docstring

    referenced: set[str] = set()
    for frames, global_round, pilot_round in _frame_pages(session, page_size):
        report.frames += len(frames)
        for row in frames:
            fid = row.id
            member = False
            for coll, rounds in (("global", global_round), ("candidate", pilot_round)):
                if fid not in rounds:
                    continue
                member = True
                cc = report.collections[coll]
                if row.status == "folded" and coll == "global":
                    cc.folded += 1  # its keyframe's vector stands for it
                    continue
                cc.expected += 1
                vec = vectors[coll].pop(fid, None)
                if row.status != "stored":
                    cc.unfinished.append(fid)
                elif vec is None:
                    cc.missing.append(fid)
                elif not _same(vec, row, rounds[fid]):
                    cc.stale.append(fid)
            if not member:
                report.frames_without_membership.append(fid)
            if row.image_sha256:
                referenced.add(row.image_sha256)
                if blob_root is not None and not _blob_path(blob_root, row.image_sha256).exists():
                    report.missing_blobs.append(fid)

    for coll, leftover in vectors.items():
        cc = report.collections[coll]
        cc.orphans = sorted(set(leftover) - set(cc.duplicates))
        # confirm the suspects (an upload may have landed between the two reads)
        if cc.missing:
            present = store.existing_ids(coll, cc.missing)
            cc.missing = [i for i in cc.missing if i not in present]
        if cc.orphans:
            cc.orphans = sorted(set(cc.orphans) - _members(session, coll, cc.orphans))
    if blob_root is not None:
        report.unreferenced_blobs = sorted(
            p.name for p in _blob_files(blob_root) if p.name not in referenced
        )
    if stale_after_s is not None:
        report.stale_jobs = _stale_jobs(session, stale_after_s)
    return report


def _scan_vectors(store: MemoryStore, coll: str, cc: CollectionCheck) -> dict[int, tuple[Any, ...]]:
    """``{id: (uav_id, round, frame_index, time, x, y, z, caption)}`` of one collection."""
    out: dict[int, tuple[Any, ...]] = {}
    if not store.has_collection(coll):  # type: ignore[arg-type]
        return out
    dups: set[int] = set()
    for page in store.scan(coll, output_fields=_VECTOR_FIELDS, batch_size=MILVUS_PAGE):  # type: ignore[arg-type]
        for r in page:
            rid = int(r["id"])
            if rid in out:
                dups.add(rid)
            out[rid] = tuple(r[f] for f in _VECTOR_FIELDS)
            cc.vectors += 1
    cc.duplicates = sorted(dups)
    return out


def _frame_pages(
    session: Session, page_size: int
) -> Iterator[tuple[list[Any], dict[int, int], dict[int, int]]]:
    """Frames in id order (keyset pages) with their global round and latest pilot round."""
    cols = (
        Frame.id,
        Frame.uav_id,
        Frame.index,
        Frame.time,
        Frame.x,
        Frame.y,
        Frame.z,
        Frame.caption,
        Frame.status,
        Frame.image_sha256,
    )
    last = 0
    while True:
        rows = session.execute(
            select(*cols).where(Frame.id > last).order_by(Frame.id).limit(page_size)
        ).all()
        if not rows:
            return
        last = rows[-1].id
        ids = [r.id for r in rows]
        from services.ingestion.service import memberships  # the rule every write follows

        global_round, pilot_round = memberships(session, ids)
        yield rows, global_round, pilot_round


def _same(vec: tuple[Any, ...], row: Any, round_no: int) -> bool:
    uav_id, rnd, index, t, x, y, z, caption = vec
    numbers_agree = all(
        math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-9)
        for a, b in ((t, row.time), (x, row.x), (y, row.y), (z, row.z))
    )
    return (
        uav_id == row.uav_id
        and int(rnd) == int(round_no)
        and int(index) == int(row.index)
        and caption == (row.caption or "")
        and numbers_agree
    )


def _members(session: Session, coll: str, ids: list[int]) -> set[int]:
    """Which of ``ids`` have a membership row for ``coll`` now."""
    col = Memory.frame_id if coll == "global" else Pilot.frame_id
    out: set[int] = set()
    for start in range(0, len(ids), SQL_PAGE):
        chunk = ids[start : start + SQL_PAGE]
        out.update(session.scalars(select(col).where(col.in_(chunk)).distinct()))
    return out


def _blob_path(root: Path, sha: str) -> Path:
    return root / sha[:2] / sha[2:4] / sha  # FileBlobStore's layout


def _blob_files(root: Path) -> Iterator[Path]:
    if not root.is_dir():
        return
    for path in root.glob("??/??/*"):
        if path.is_file() and not path.name.startswith(".tmp-"):
            yield path


def _stale_jobs(session: Session, stale_after_s: float) -> list[str]:
    from services.jobs.models import Job
    from services.jobs.service import utcnow

    if not sa.inspect(session.get_bind()).has_table(Job.__tablename__):
        return []
    cutoff = utcnow() - timedelta(seconds=stale_after_s)
    return list(
        session.scalars(
            select(Job.id).where(Job.state == "running", Job.heartbeat_at < cutoff).order_by(Job.id)
        )
    )


# --- the repair ------------------------------------------------------------------------------
def repair(
    session: Session,
    ctx: Any,
    *,
    stale_after_s: float | None = None,
    page_size: int = SQL_PAGE,
) -> RepairReport:
    """Make Milvus match SQL again; returns what was found, what was done, what is left.

    ``ctx`` is a ``services.ingestion.service.IngestContext`` (store, embedder, blobs,
    settings): missing and stale vectors are re-embedded from the stored captions through the
    ingestion retry path, so they are written exactly as an upload would write them.
    """
    from services.ingestion import service as ingestion

    blob_root = getattr(ctx.blobs, "root", None)
    store: MemoryStore = ctx.store
    before = check(
        session, store, blob_root=blob_root, stale_after_s=stale_after_s, page_size=page_size
    )
    deleted: dict[str, int] = {}
    rewrite: set[int] = set()
    for coll, cc in before.collections.items():
        doomed = sorted(set(cc.orphans) | set(cc.duplicates))
        if doomed:
            store.delete(coll, doomed)  # type: ignore[arg-type]
            deleted[coll] = len(doomed)
            # duplicates that belong here, and any orphan whose row appeared meanwhile
            rewrite |= _members(session, coll, doomed)
        rewrite |= set(cc.missing) | set(cc.stale)
    requeued = _mark_pending(session, sorted(rewrite), max_attempts=ingestion.MAX_ATTEMPTS)
    session.commit()
    rep = ingestion.retry_pending(session, ctx)
    after = check(
        session, store, blob_root=blob_root, stale_after_s=stale_after_s, page_size=page_size
    )
    return RepairReport(
        before=before,
        after=after,
        deleted_vectors=deleted,
        requeued_frames=requeued,
        retried=rep.attempted,
        stored=rep.stored,
        failed=rep.failed,
        errors=rep.errors,
    )


def _mark_pending(session: Session, ids: list[int], *, max_attempts: int) -> int:
    """Put frames back on the retry queue, leaving them one attempt at least."""
    n = 0
    for start in range(0, len(ids), SQL_PAGE):
        chunk = ids[start : start + SQL_PAGE]
        res = session.execute(
            sa.update(Frame)
            .where(Frame.id.in_(chunk))
            .values(
                status="pending",
                error="laqa doctor: vector missing or out of date in Milvus; re-writing it",
                attempts=sa.case(
                    (Frame.attempts >= max_attempts, max_attempts - 1), else_=Frame.attempts
                ),
            )
            .execution_options(synchronize_session=False)
        )
        n += int(res.rowcount or 0)
    return n
