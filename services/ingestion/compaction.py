"""Compaction (TTL) of old rounds: their frames leave SQL and their vectors leave Milvus.

A memory that keeps every round grows with the fleet's airtime; an operator who only asks
about recent rounds removes the older ones with ``laqa memory compact --before-round N``.
Milvus goes first, by dropping the rounds' partitions (collections of the per-round layout)
or deleting by filter (older ones); SQL second, in one transaction (memberships, then every
frame left without one: its detections, object observations and folded observations go with
it by foreign key). That order matters on SQLite, which hands the ids of the highest deleted
rows to the next inserts: with SQL first, a crash between the two would leave vectors whose ids
a new frame could take, so they would no longer be orphans. Milvus first, a crash leaves rows
whose vectors are gone (rounds being removed, so nothing asked of them is lost); running the
command again finishes the job, since dropping a partition already gone does nothing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from sqlalchemy import delete, exists, select
from sqlalchemy.orm import Session

from services.db.models import Frame, Memory, Pilot
from services.memory.schemas import round_number

CHUNK = 900  # ids per IN (...) list: SQLite's parameter limit is 999 on old builds


@dataclass
class CompactionReport:
    before_round: int
    dry_run: bool
    global_rounds: list[int] = field(default_factory=list)
    candidate_rounds: list[int] = field(default_factory=list)
    memberships: int = 0  # memories + pilots rows removed
    frames: int = 0  # frames removed (no membership left)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def compact_rounds(
    session: Session, store: Any, *, before_round: int, dry_run: bool = False
) -> CompactionReport:
    """Remove every round ``< before_round`` from both memories; commits.

    ``store`` is a ``services.memory.store.MemoryStore``. ``dry_run`` counts without removing.
    """
    before = round_number(before_round, "before_round")
    rep = CompactionReport(before_round=before, dry_run=dry_run)
    sql_global = set(
        session.scalars(select(Memory.round_id).where(Memory.round_id < before).distinct())
    )
    sql_pilot = set(
        session.scalars(select(Pilot.round_id).where(Pilot.round_id < before).distinct())
    )
    rep.global_rounds = sorted(sql_global | {r for r in _rounds(store, "global") if r < before})
    rep.candidate_rounds = sorted(
        sql_pilot | {r for r in _rounds(store, "candidate") if r < before}
    )
    frame_ids = sorted(
        set(session.scalars(select(Memory.frame_id).where(Memory.round_id < before)))
        | set(session.scalars(select(Pilot.frame_id).where(Pilot.round_id < before)))
    )
    rep.memberships = int(
        session.query(Memory).filter(Memory.round_id < before).count()
        + session.query(Pilot).filter(Pilot.round_id < before).count()
    )
    if dry_run:
        rep.frames = sum(1 for _ in _orphaned(session, frame_ids, before=before))
        return rep
    if store.has_collection("global"):
        store.drop_rounds("global", rep.global_rounds)
    if store.has_collection("candidate"):
        store.drop_rounds("candidate", rep.candidate_rounds)
    session.execute(delete(Memory).where(Memory.round_id < before))
    session.execute(delete(Pilot).where(Pilot.round_id < before))
    session.flush()
    gone = list(_orphaned(session, frame_ids, before=None))
    for start in range(0, len(gone), CHUNK):
        chunk = gone[start : start + CHUNK]
        # folded observations of a removed keyframe are in the same round, hence in `gone`
        session.execute(
            Frame.__table__.update().where(Frame.keyframe_id.in_(chunk)).values(keyframe_id=None)
        )
        session.execute(delete(Frame).where(Frame.id.in_(chunk)))
    rep.frames = len(gone)
    session.commit()
    return rep


def _rounds(store: Any, collection: str) -> list[int]:
    return list(store.rounds(collection)) if store.has_collection(collection) else []


def _orphaned(session: Session, ids: list[int], *, before: int | None) -> Any:
    """Frames of ``ids`` without a membership (``before``: ignoring rounds ``< before``)."""
    mem, pil = select(Memory.frame_id), select(Pilot.frame_id)
    if before is not None:
        mem = mem.where(Memory.round_id >= before)
        pil = pil.where(Pilot.round_id >= before)
    for start in range(0, len(ids), CHUNK):
        chunk = ids[start : start + CHUNK]
        stmt = select(Frame.id).where(
            Frame.id.in_(chunk),
            ~exists(mem.where(Memory.frame_id == Frame.id)),
            ~exists(pil.where(Pilot.frame_id == Frame.id)),
        )
        yield from session.scalars(stmt)
