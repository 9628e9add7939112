"""The write side of the object memory: frames in, observations and instances out.

Incremental: :func:`update_from_frames` reads only the frames it is given, loads only the
instances within reach of their mentions (a bounding-box query on the instance position
index) and writes only the instances it touched. Idempotent: a frame already in
``object_frames`` is skipped. Frames are fused in id (= arrival) order, so :func:`rebuild`,
which replays every stored global frame in id order, re-derives what the increments built.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from sqlalchemy import bindparam, delete, func, insert, select, update
from sqlalchemy.orm import Session

from services.db.models import Frame, Memory, Uav
from services.geometry import (
    footprint_half_extents_m,
    is_panoramic,
    panoramic_ground_radius_m,
)
from services.objects import vectors
from services.objects.extract import Mention, detection_mentions, extract_captions
from services.objects.fuse import (
    GATE_MARGIN_M,
    MAX_INSTANCE_RADIUS_M,
    FusedMention,
    Fuser,
    Track,
)
from services.objects.models import (
    MAX_PHRASE_CHARS,
    ObjectFrame,
    ObjectIndexState,
    ObjectInstance,
    ObjectObservation,
)

log = logging.getLogger(__name__)

# A caption phrase and a detection in the same frame are one object at a looser similarity
# than fusion across frames asks (car / sedan .69, taxi / cab .71): the frame already says
# both are there. Car / bus (.50) stay apart.
FRAME_MERGE_SIMILARITY = 0.6
DETECTION_RADIUS_M = 3.0  # a projected box centre: metres, not a footprint
MIN_CAPTION_RADIUS_M = 5.0
DEFAULT_FOV_DEG, DEFAULT_ASPECT = 90.0, 0.75  # a camera profile that says nothing
DEFAULT_PANORAMA_WIDTH_PX = 1920  # a 360° profile without a width
CHUNK = 500
VECTOR_SYNC_ROWS = 2000  # deferred Milvus instance rows written in one bulk upsert
_SQL_IN = 900

_vec_cache: dict[tuple[str, str], np.ndarray] = {}


@contextlib.contextmanager
def _one_torch_thread() -> Iterator[None]:
    """Embed a handful of short phrases on one intra-op thread.

    Measured on the 2-core dev machine at load 13: 5 phrases took 1.3 s on torch's 2 threads
    (spin-waiting for a busy core) and 0.07 s on one. Process-wide while it lasts: an encode
    racing it in another thread only runs on one thread too.
    """
    try:
        import torch
    except ImportError:  # an embedder without torch
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def phrase_vectors(embedder: Any, phrases: Sequence[str]) -> dict[str, np.ndarray]:
    """Unit embeddings of phrases, cached per process (the vocabulary of a memory is small)."""
    model = str(getattr(embedder, "model_name", id(embedder)))
    todo = sorted({p for p in phrases if (model, p) not in _vec_cache})
    if todo:
        if len(_vec_cache) > 50000:
            _vec_cache.clear()
        with _one_torch_thread():
            vecs = embedder.encode(todo)
        for p, v in zip(todo, vecs, strict=True):
            _vec_cache[(model, p)] = np.asarray(v, dtype=np.float32)
    return {p: _vec_cache[(model, p)] for p in set(phrases)}


def caption_radius_m(profile: dict[str, Any] | None, altitude_m: float) -> float:
    """How far from the camera's ground point a caption's objects can be: the half diagonal
    of a nadir footprint, or the radius of the ground disc a 360° frame resolves
    (``services.geometry.panoramic_ground_radius_m``; both centred under the camera)."""
    profile = profile or {}
    if is_panoramic(profile):
        try:
            width = int(profile["width"])
            if width <= 0:
                raise ValueError
        except (KeyError, TypeError, ValueError):
            width = DEFAULT_PANORAMA_WIDTH_PX
        disc = float(panoramic_ground_radius_m(max(altitude_m, 0.0), width))
        return max(disc, MIN_CAPTION_RADIUS_M)
    try:
        w, h = int(profile["width"]), int(profile["height"])
        fov = float(profile["fov_deg"])
        if w <= 0 or h <= 0 or not 0 < fov < 180:
            raise ValueError
    except (KeyError, TypeError, ValueError):
        w, h, fov = 4, 3, DEFAULT_FOV_DEG
    half_w, half_l = footprint_half_extents_m(max(altitude_m, 0.0), fov, w, h)
    return max(math.hypot(float(half_w), float(half_l)), MIN_CAPTION_RADIUS_M)


@dataclass
class _FrameMentions:
    frame: Frame
    round_id: int
    mentions: list[Mention]
    fused: list[FusedMention]


def _merge_with_detections(
    caption: Sequence[Mention], dets: Sequence[Mention], vecs: dict[str, np.ndarray]
) -> list[Mention]:
    """A caption phrase and a detection of a like kind in one frame are one mention: the
    caption's words and attributes at the detection's position (Hungarian on similarity)."""
    if not dets:
        return list(caption)
    if not caption:
        return list(dets)
    sim = np.stack([vecs[m.phrase] for m in caption]) @ np.stack([vecs[d.phrase] for d in dets]).T
    rows, cols = linear_sum_assignment(-sim)
    merged: list[Mention] = []
    used_c, used_d = set(), set()
    for r, c in zip(rows, cols, strict=True):
        if sim[r, c] >= FRAME_MERGE_SIMILARITY:
            m, d = caption[r], dets[c]
            attrs = {**d.attributes, **m.attributes}  # the caption's words win per kind
            alias = d.phrase if d.phrase != m.phrase else None  # the detector's word
            if alias is not None:  # kept: what the detector called it, when the caption differs
                attrs["detector"] = [alias]
            both = "caption+detection"
            merged.append(Mention(m.phrase, attrs, both, d.position, d.radius_m, d.score, alias))
            used_c.add(r)
            used_d.add(c)
    merged += [m for i, m in enumerate(caption) if i not in used_c]
    merged += [d for i, d in enumerate(dets) if i not in used_d]
    return merged


def _collect(session: Session, frames: Sequence[Frame], embedder: Any) -> list[_FrameMentions]:
    """Every frame's mentions with embeddings and ground positions."""
    ids = [f.id for f in frames]
    rounds = dict(
        session.execute(select(Memory.frame_id, Memory.round_id).where(Memory.frame_id.in_(ids)))
        .tuples()
        .all()
    )
    uav_ids = sorted({f.uav_id for f in frames})
    profiles = dict(
        session.execute(select(Uav.id, Uav.camera_profile).where(Uav.id.in_(uav_ids)))
        .tuples()
        .all()
    )
    per_caption = extract_captions([f.caption or "" for f in frames])
    per_dets = [detection_mentions(f.detections) for f in frames]
    phrases = [m.phrase for ms in (*per_caption, *per_dets) for m in ms]
    vecs = phrase_vectors(embedder, phrases)
    out: list[_FrameMentions] = []
    for f, cap, dets in zip(frames, per_caption, per_dets, strict=True):
        mentions = _merge_with_detections(cap, dets, vecs)
        cap_r = caption_radius_m(profiles.get(f.uav_id), f.z)
        fused = []
        for m in mentions:
            x, y, z = m.position if m.position is not None else (f.x, f.y, 0.0)
            r = m.radius_m or (DETECTION_RADIUS_M if m.position is not None else cap_r)
            colours = m.attributes.get("colour") or [None]
            alias = (m.alias, vecs[m.alias]) if m.alias else None
            fused.append(FusedMention(m.phrase, vecs[m.phrase], x, y, z, r, colours[0], alias))
        out.append(_FrameMentions(f, int(rounds.get(f.id, 0)), mentions, fused))
    return out


_TRACK_COLUMNS = [
    getattr(ObjectInstance, c)
    for c in (
        "id", "label", "labels", "colours", "x", "y", "z", "radius_m", "weight", "observations",
    )
]  # fmt: skip


def _load_tracks(session: Session, items: Sequence[_FrameMentions], embedder: Any) -> list[Track]:
    """Instances within reach of any mention of the update: one indexed box query (plain
    rows, not ORM objects), then only those some mention's widest gate could reach (a k-d
    tree of the mentions): a UAV's batch spans a long strip, its box far more."""
    pts = [(m.x, m.y, m.radius_m) for it in items for m in it.fused]
    if not pts:
        return []
    arr = np.array(pts)
    reach = float(arr[:, 2].max()) + MAX_INSTANCE_RADIUS_M + GATE_MARGIN_M
    rows = session.execute(
        select(*_TRACK_COLUMNS).where(
            ObjectInstance.x.between(float(arr[:, 0].min()) - reach, arr[:, 0].max() + reach),
            ObjectInstance.y.between(float(arr[:, 1].min()) - reach, arr[:, 1].max() + reach),
        )
    ).all()
    if rows:
        xy = np.array([(r.x, r.y) for r in rows])
        gap, _ = cKDTree(arr[:, :2]).query(xy, k=1)
        limit = np.array([r.radius_m for r in rows]) + float(arr[:, 2].max()) + GATE_MARGIN_M
        rows = [r for r, keep in zip(rows, (gap <= limit).tolist(), strict=True) if keep]
    labels = phrase_vectors(embedder, [r.label for r in rows])
    return [
        Track(
            id=r.id,
            labels=Counter(r.labels or {r.label: r.observations}),
            vec=labels[r.label],
            x=r.x,
            y=r.y,
            z=r.z,
            radius_m=r.radius_m,
            weight=r.weight,
            observations=r.observations,
            colours=Counter(r.colours or {}),
        )
        for r in rows
    ]


def _bump(session: Session, max_round: int | None) -> int:
    state = session.get(ObjectIndexState, 1)
    if state is None:
        state = ObjectIndexState(id=1, version=0, max_round=None)
        session.add(state)
    state.version = (state.version or 0) + 1
    if max_round is not None:
        state.max_round = max(state.max_round or 0, max_round)
    session.flush()
    return state.version


def index_version(session: Session) -> int:
    """The object memory's version: bumped by every update that wrote and by rebuilds."""
    state = session.get(ObjectIndexState, 1)
    return int(state.version) if state is not None else 0


def _pending_frames(session: Session, frame_ids: Sequence[int]) -> list[Frame]:
    """Stored global-memory frames among ``frame_ids`` the index has not processed yet."""
    out: list[Frame] = []
    ids = sorted(set(int(i) for i in frame_ids))
    for start in range(0, len(ids), _SQL_IN):
        chunk = ids[start : start + _SQL_IN]
        done = set(
            session.scalars(select(ObjectFrame.frame_id).where(ObjectFrame.frame_id.in_(chunk)))
        )
        todo = [i for i in chunk if i not in done]
        if todo:
            out += session.scalars(
                select(Frame)
                .join(Memory, Memory.frame_id == Frame.id)
                .where(Frame.id.in_(todo), Frame.status == "stored")
            )
    return sorted(out, key=lambda f: f.id)


def update_from_frames(
    session: Session, *, store: Any, embedder: Any, frame_ids: Sequence[int]
) -> int:
    """Fuse the mentions of newly stored frames into the index; returns instances touched.

    Commits nothing itself (the caller's edge does); flushes so instance ids exist. The
    instances' Milvus rows are deferred (:func:`sync_vectors`): written once
    :data:`VECTOR_SYNC_ROWS` new or relabelled instances have piled up in this process, and by
    any reader that needs the collection, rebuilds and catch-ups.
    """
    frames = _pending_frames(session, frame_ids)
    if not frames:
        return 0
    touched: set[int] = set()
    relabelled: dict[int, str] = {}
    for start in range(0, len(frames), CHUNK):
        t, r = _update_chunk(session, embedder, frames[start : start + CHUNK])
        touched |= t
        relabelled.update(r)
    key = _store_key(store)
    _unsynced[key] = _unsynced.get(key, 0) + len(relabelled)
    if _unsynced[key] >= VECTOR_SYNC_ROWS:
        sync_vectors(session, store=store, embedder=embedder)
    return len(touched)


_unsynced: dict[tuple[int, str], int] = {}  # per store: instances relabelled since a sync


def _store_key(store: Any) -> tuple[int, str]:
    return id(getattr(store, "client", store)), str(getattr(store, "prefix", ""))


def sync_vectors(session: Session, *, store: Any, embedder: Any) -> int:
    """Write the Milvus rows of every instance touched since the collection's sync mark;
    returns rows written.

    The mark (``vectors.MARK_ID``) holds the index version the collection is complete for;
    the instances with a later ``version`` are read from SQL and upserted in bulk, then the
    mark moves. Idempotent and safe from any process: a crash between the two only rewrites
    rows next time. Flushes the session first so its own uncommitted instances count.
    """
    session.flush()
    version = index_version(session)
    done = vectors.synced_version(store)
    _unsynced[_store_key(store)] = 0
    if done >= version:
        return 0
    rows = session.execute(
        select(ObjectInstance.id, ObjectInstance.label).where(ObjectInstance.version > done)
    ).all()
    vecs = phrase_vectors(embedder, [r.label for r in rows])
    vectors.upsert(
        store, [{"id": r.id, "label": r.label, "embedding": vecs[r.label]} for r in rows]
    )
    vectors.mark_synced(store, version)
    return len(rows)


def _write_tracks(session: Session, tracks: Sequence[Track], version: int) -> list[int | None]:
    """Write the touched tracks (one executemany UPDATE, one multi-row INSERT … RETURNING for
    the new ones); returns every track's instance id (None: untouched and new, never)."""

    def row(t: Track) -> dict[str, Any]:
        return {
            "label": t.label[:MAX_PHRASE_CHARS], "labels": dict(t.labels),
            "colours": dict(t.colours), "x": t.x, "y": t.y, "z": t.z, "radius_m": t.radius_m,
            "weight": t.weight, "observations": t.observations, "version": version,
        }  # fmt: skip

    table = ObjectInstance.__table__
    old = [{"b_id": t.id, **row(t)} for t in tracks if t.touched and t.id is not None]
    if old:
        stmt = (
            update(table)
            .where(table.c.id == bindparam("b_id"))
            .values(**{k: bindparam(k) for k in old[0] if k != "b_id"}, updated_at=func.now())
        )
        session.execute(stmt, old)
    fresh = [i for i, t in enumerate(tracks) if t.id is None]
    if fresh:
        stmt = insert(table).returning(table.c.id, sort_by_parameter_order=True)
        new_ids = session.execute(stmt, [row(tracks[i]) for i in fresh]).scalars().all()
        for i, iid in zip(fresh, new_ids, strict=True):
            tracks[i].id = int(iid)
    return [t.id for t in tracks]


def _update_chunk(
    session: Session, embedder: Any, frames: Sequence[Frame]
) -> tuple[set[int], dict[int, str]]:
    """Fuse one chunk; returns (instances touched, {new or relabelled instance: label})."""
    items = _collect(session, frames, embedder)
    vecs = phrase_vectors(embedder, [m.phrase for it in items for m in it.fused])
    tracks = _load_tracks(session, items, embedder)
    labels_before = [t.label for t in tracks]
    fuser = Fuser(tracks, vecs)
    assigned = [fuser.assign_frame(it.fused) for it in items]
    version = _bump(session, max((it.round_id for it in items), default=None))
    ids = _write_tracks(session, fuser.tracks, version)
    touched = {ids[i] for i, t in enumerate(fuser.tracks) if t.touched}
    relabelled = {
        ids[i]: t.label[:MAX_PHRASE_CHARS]
        for i, t in enumerate(fuser.tracks)
        if t.touched and (i >= len(tracks) or labels_before[i] != t.label)
    }
    obs: list[dict[str, Any]] = []
    marks: list[dict[str, Any]] = []
    for it, joined in zip(items, assigned, strict=True):
        f = it.frame
        for k, (m, fm, idx) in enumerate(zip(it.mentions, it.fused, joined, strict=True)):
            obs.append(
                dict(
                    instance_id=ids[idx], frame_id=f.id, mention_index=k, uav_id=f.uav_id,
                    round_id=it.round_id, time=f.time, x=fm.x, y=fm.y, z=fm.z,
                    radius_m=fm.radius_m, phrase=fm.phrase[:MAX_PHRASE_CHARS], source=m.source,
                    score=m.score, attributes=m.attributes,
                )
            )  # fmt: skip
        marks.append({"frame_id": f.id, "mentions": len(it.mentions), "version": version})
    # Core inserts on the tables (executemany): the ORM's bulk path costs ~5x more per row
    if obs:
        session.execute(insert(ObjectObservation.__table__), obs)
    session.execute(insert(ObjectFrame.__table__), marks)
    return touched, relabelled


def rebuild(session: Session, *, store: Any, embedder: Any) -> int:
    """Drop the object memory and re-derive it from every stored global frame; instances."""
    session.execute(delete(ObjectObservation))
    session.execute(delete(ObjectFrame))
    session.execute(delete(ObjectInstance))
    session.flush()
    vectors.drop(store)
    vectors.ensure(store)
    last = 0
    while True:
        ids = list(
            session.scalars(
                select(Frame.id)
                .join(Memory, Memory.frame_id == Frame.id)
                .where(Frame.status == "stored", Frame.id > last)
                .order_by(Frame.id)
                .limit(CHUNK)
            )
        )
        if not ids:
            break
        last = ids[-1]
        update_from_frames(session, store=store, embedder=embedder, frame_ids=ids)
    _bump(session, None)
    sync_vectors(session, store=store, embedder=embedder)
    return len(list(session.scalars(select(ObjectInstance.id))))


def catch_up(session: Session, *, store: Any, embedder: Any, limit: int | None = None) -> int:
    """Process stored global frames the index has not seen (an update that failed, frames
    stored before the index existed); returns frames processed. Cheaper than a rebuild."""
    done = 0
    last = 0
    while limit is None or done < limit:
        n = CHUNK if limit is None else min(CHUNK, limit - done)
        ids = list(
            session.scalars(
                select(Frame.id)
                .join(Memory, Memory.frame_id == Frame.id)
                .outerjoin(ObjectFrame, ObjectFrame.frame_id == Frame.id)
                .where(Frame.status == "stored", ObjectFrame.frame_id.is_(None), Frame.id > last)
                .order_by(Frame.id)
                .limit(n)
            )
        )
        if not ids:
            break
        last = ids[-1]
        update_from_frames(session, store=store, embedder=embedder, frame_ids=ids)
        done += len(ids)
    sync_vectors(session, store=store, embedder=embedder)
    return done


def on_frames_stored(
    session: Session, *, store: Any, embedder: Any, frame_ids: Sequence[int]
) -> None:
    """The ingestion hook: update the index and commit; a failure is logged, never raised
    (the frames stay unprocessed; ``laqa objects update`` picks them up)."""
    if not frame_ids:
        return
    try:
        update_from_frames(session, store=store, embedder=embedder, frame_ids=frame_ids)
        session.commit()
    except Exception as exc:  # noqa: BLE001 - the object index must never fail an upload
        session.rollback()
        log.warning(
            "object index update of %d frames failed: %s", len(frame_ids), exc, exc_info=True
        )
