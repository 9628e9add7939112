"""The object memory's public API: search and read instances, update and rebuild the index.

Reads aggregate the observations that pass the caller's filters (memory version
``max_round``, rounds, time window, UAVs), so an instance seen only after the memory version
an exam reads is invisible to it, and counts / intervals / UAV sets agree with the filters.
Text matches instance labels by embedding similarity (the ``<prefix>_objects`` Milvus
collection) and by a fuzzy match of the singular query phrase to every phrase an instance was
called (rapidfuzz: typos), so any word a caption used is searchable.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from services.db.models import Frame, Uav
from services.errors import InvalidInput, NotFound
from services.objects import vectors
from services.objects.extract import extract_captions, kind_phrase, normalise_label
from services.objects.index import (
    catch_up,
    index_version,
    on_frames_stored,
    phrase_vectors,
    rebuild,
    sync_vectors,
    update_from_frames,
)
from services.objects.models import ObjectInstance, ObjectObservation
from services.objects.schemas import (
    EvidenceFrame,
    ObjectDetailRead,
    ObjectHit,
    ObjectInstanceRead,
    ObjectPage,
)

__all__ = [
    "catch_up",
    "DEFAULT_MIN_SIMILARITY",
    "get_object",
    "get_object_detail",
    "has_instances",
    "index_version",
    "on_frames_stored",
    "query_phrase",
    "rebuild",
    "search_objects",
    "search_page",
    "sync_vectors",
    "update_from_frames",
]

DEFAULT_MIN_SIMILARITY = 0.6
FUZZY_MIN_SCORE = 85.0  # rapidfuzz ratio (0-100) for a typo to count as the word
FUZZY_MIN_CHARS = 4  # "car" vs "cart" is not a typo
INTERVAL_GAP_S = 10.0  # observations further apart start a new interval
MAX_LIMIT = 1000
MAX_EVIDENCE = 200  # evidence frames in an instance's detail, spread over its time span
TEXT_CANDIDATES = 4096
LOCAL_MAX_INSTANCES = 20000  # label vectors searched in-process up to this many instances
_SQL_IN = 900


class ObsFilter:
    """The observation filters of one read, as SQL conditions."""

    def __init__(
        self,
        *,
        time_window: tuple[float, float] | None = None,
        uav_ids: Sequence[str] | None = None,
        rounds: Sequence[int] | None = None,
        max_round: int | None = None,
    ) -> None:
        if time_window is not None:
            t0, t1 = (float(v) for v in time_window)
            if math.isnan(t0) or math.isnan(t1) or t0 > t1:
                raise InvalidInput(
                    "time_window must be [t0, t1] with t0 <= t1", details={"field": "time_window"}
                )
        self.time_window = time_window
        self.uav_ids = list(uav_ids) if uav_ids is not None else None
        self.rounds = [int(r) for r in rounds] if rounds is not None else None
        self.max_round = max_round

    def apply(self, stmt: Select[Any]) -> Select[Any]:
        o = ObjectObservation
        if self.time_window is not None:
            stmt = stmt.where(o.time >= self.time_window[0], o.time <= self.time_window[1])
        if self.uav_ids is not None:
            stmt = stmt.where(o.uav_id.in_(self.uav_ids))
        if self.rounds is not None:
            stmt = stmt.where(o.round_id.in_(self.rounds))
        if self.max_round is not None:
            stmt = stmt.where(o.round_id <= self.max_round)
        return stmt


def _observations(session: Session, ids: Sequence[int], flt: ObsFilter) -> dict[int, list[Any]]:
    """Observation rows (plain rows, not ORM objects: ~5x cheaper) by instance, time order."""
    out: dict[int, list[Any]] = {}
    o = ObjectObservation
    for start in range(0, len(ids), _SQL_IN):
        chunk = list(ids[start : start + _SQL_IN])
        stmt = flt.apply(select(*_OBS_COLUMNS).where(o.instance_id.in_(chunk)))
        for row in session.execute(stmt.order_by(o.time, o.id)):
            out.setdefault(row.instance_id, []).append(row)
    return out


_OBS_COLUMNS = [
    getattr(ObjectObservation, c)
    for c in (
        "instance_id", "frame_id", "uav_id", "round_id", "time", "x", "y", "z", "radius_m",
        "phrase", "source", "attributes",
    )
]  # fmt: skip


def aggregate(instance_id: int, obs: Sequence[Any]) -> ObjectInstanceRead:
    """An instance as its observations (already filtered) describe it."""
    labels = Counter(o.phrase for o in obs)
    attrs: dict[str, Counter[str]] = {}
    for o in obs:
        for kind, values in (o.attributes or {}).items():
            for v in set(values):
                attrs.setdefault(kind, Counter())[v] += 1
    w = [1.0 / max(o.radius_m, 0.1) ** 2 for o in obs]
    total = sum(w)
    pos = [sum(wi * getattr(o, a) for wi, o in zip(w, obs, strict=True)) / total for a in "xyz"]
    radius = max(1.0 / math.sqrt(total), 0.5 * min(o.radius_m for o in obs))
    times = sorted(o.time for o in obs)
    intervals: list[list[float]] = [[times[0], times[0]]]
    for t in times[1:]:
        if t - intervals[-1][1] > INTERVAL_GAP_S:
            intervals.append([t, t])
        else:
            intervals[-1][1] = t
    frame_ids = list(dict.fromkeys(o.frame_id for o in obs))
    return ObjectInstanceRead(
        id=instance_id,
        label=labels.most_common(1)[0][0],
        labels=[p for p, _ in labels.most_common()],
        attributes={k: dict(c.most_common()) for k, c in sorted(attrs.items())},
        position=[round(v, 3) for v in pos],
        radius_m=round(radius, 3),
        first_seen=times[0],
        last_seen=times[-1],
        intervals=intervals,
        uav_ids=sorted({o.uav_id for o in obs}),
        round_ids=sorted({o.round_id for o in obs}),
        frame_ids=frame_ids,
        observations=len(obs),
    )


def get_object(
    session: Session, object_id: int, *, max_round: int | None = None
) -> ObjectInstanceRead:
    """One instance under a memory version; NotFound when it has no observation there."""
    obs = _observations(session, [object_id], ObsFilter(max_round=max_round)).get(object_id)
    if not obs:
        raise NotFound(
            f"unknown object id {object_id}"
            + (f" in memory version {max_round}" if max_round is not None else ""),
            details={"field": "object_id", "object_id": object_id},
        )
    return aggregate(object_id, obs)


def get_object_detail(
    session: Session, object_id: int, *, max_round: int | None = None
) -> ObjectDetailRead:
    """An instance with its evidence frames (captions, how each frame named it)."""
    obs = _observations(session, [object_id], ObsFilter(max_round=max_round)).get(object_id)
    if not obs:
        get_object(session, object_id, max_round=max_round)  # raises NotFound
        raise AssertionError("unreachable")
    per_frame = list({o.frame_id: o for o in obs}.values())  # one row per frame, time order
    if len(per_frame) > MAX_EVIDENCE:  # spread over the whole time span
        picks = np.linspace(0, len(per_frame) - 1, MAX_EVIDENCE).round().astype(int)
        per_frame = [per_frame[i] for i in sorted(set(picks.tolist()))]
    captions = dict(
        session.execute(
            select(Frame.id, Frame.caption).where(Frame.id.in_({o.frame_id for o in per_frame}))
        )
        .tuples()
        .all()
    )
    evidence = [
        EvidenceFrame(
            frame_id=o.frame_id, uav_id=o.uav_id, time=o.time, round_id=o.round_id,
            caption=captions.get(o.frame_id), phrase=o.phrase, source=o.source,
            position=[o.x, o.y, o.z], radius_m=o.radius_m,
        )
        for o in per_frame
    ]  # fmt: skip
    base = aggregate(object_id, obs)
    return ObjectDetailRead(
        **base.model_dump(), memory_version=index_version(session), evidence=evidence
    )


def has_instances(session: Session) -> bool:
    """Whether the index holds any instance (one indexed row read, not a scan)."""
    return session.scalar(select(ObjectInstance.id).limit(1)) is not None


def query_phrase(text: str) -> str:
    """The object phrase of a query ("red cars parked" → "car"); the text itself otherwise."""
    mentions = extract_captions([text])[0]
    return mentions[0].phrase if mentions else normalise_label(text)


def _text_similarities(session: Session, store: Any, embedder: Any, text: str) -> dict[int, float]:
    """Instance id → best of label-embedding cosine and fuzzy phrase match.

    Up to ``LOCAL_MAX_INSTANCES`` instances the cosine is one matrix product over the label
    vectors cached in-process (a Milvus Lite round trip costs 30–130 ms on the dev machine,
    the product well under 1 ms); a larger index asks its Milvus collection.
    """
    from rapidfuzz import fuzz, process

    phrase = query_phrase(text)
    vec = phrase_vectors(embedder, [phrase])[phrase]
    table = _label_table(session, store, embedder)
    if table.matrix is not None:
        cos = table.matrix @ vec
        sims = {i: float(c) for i, c in zip(table.ids, cos.tolist(), strict=True)}
    else:
        sims = dict(vectors.search(store, vec, k=TEXT_CANDIDATES))
    by_phrase = table.by_phrase
    scored: dict[str, float] = {p: 1.0 for p in (phrase, normalise_label(text)) if p in by_phrase}
    if len(phrase) >= FUZZY_MIN_CHARS:
        choices = [p for p in by_phrase if len(p) >= FUZZY_MIN_CHARS]
        for p, score, _ in process.extract(
            phrase, choices, scorer=fuzz.ratio, score_cutoff=FUZZY_MIN_SCORE, limit=None
        ):
            scored[p] = max(scored.get(p, 0.0), score / 100.0)
    for p in by_phrase:  # a more specific name of the query's kind ("injured person": person)
        if p not in scored and " " in p and kind_phrase(p) == phrase:
            scored[p] = 1.0
    for p, s in scored.items():
        for iid in by_phrase[p]:
            sims[iid] = max(sims.get(iid, 0.0), s)
    return sims


@dataclass
class _LabelTable:
    ids: list[int]
    matrix: np.ndarray | None  # (len(ids), dim) unit label vectors; None: use Milvus
    by_phrase: dict[str, list[int]]  # every phrase an instance was called → instance ids


_label_tables: dict[tuple[str, str, int, int], _LabelTable] = {}


def _label_table(session: Session, store: Any, embedder: Any) -> _LabelTable:
    """Instance labels and phrases, read once per index version (not a scan per query).

    Keyed by database, model, index version and highest instance id (two indexed single-row
    reads); every update bumps the version. An index too large for the in-process matrix is
    searched in Milvus, whose deferred rows are brought up to this version first.
    """
    top = session.scalar(select(func.max(ObjectInstance.id))) or 0
    bind = session.get_bind()
    model = str(getattr(embedder, "model_name", id(embedder)))
    key = (f"{bind.url}#{id(bind)}", model, index_version(session), int(top))
    table = _label_tables.get(key)
    if table is not None:
        return table
    rows = session.execute(
        select(ObjectInstance.id, ObjectInstance.label, ObjectInstance.labels)
    ).all()
    by_phrase: dict[str, list[int]] = {}
    for iid, _, labels in rows:
        for p in labels or {}:
            by_phrase.setdefault(p, []).append(iid)
    matrix = None
    if len(rows) > LOCAL_MAX_INSTANCES:
        sync_vectors(session, store=store, embedder=embedder)
    else:
        vecs = phrase_vectors(embedder, [r.label for r in rows])
        dim = int(getattr(embedder, "dim", 0) or 0)
        matrix = np.stack([vecs[r.label] for r in rows]) if rows else np.zeros((0, dim), np.float32)
    table = _LabelTable([int(r.id) for r in rows], matrix, by_phrase)
    if len(_label_tables) >= 8:
        _label_tables.clear()
    _label_tables[key] = table
    return table


def _check(limit: int, offset: int, near: tuple[float, float, float] | None) -> None:
    if not 1 <= limit <= MAX_LIMIT:
        raise InvalidInput(f"limit must be in 1..{MAX_LIMIT}", details={"field": "limit"})
    if offset < 0:
        raise InvalidInput("offset must be >= 0", details={"field": "offset"})
    if near is not None and (
        len(near) != 3 or not all(math.isfinite(float(v)) for v in near) or near[2] < 0
    ):
        raise InvalidInput(
            "near must be (x, y, radius_m) with finite numbers and radius_m >= 0",
            details={"field": "near"},
        )


def search_objects(
    session: Session,
    *,
    store: Any,
    embedder: Any,
    text: str | None = None,
    near: tuple[float, float, float] | None = None,
    time_window: tuple[float, float] | None = None,
    uav_ids: list[str] | None = None,
    rounds: list[int] | None = None,
    max_round: int | None = None,
    min_similarity: float | None = None,
    limit: int = 50,
    offset: int = 0,
    attributes: dict[str, str] | None = None,
) -> list[ObjectHit]:
    """Instances matching the text / region with an observation passing every filter.

    Ordered by similarity (text), else by distance (region), else by id. ``near`` is
    ``(x, y, radius_m)`` and tests the position aggregated under the filters;
    ``attributes`` (e.g. ``{"colour": "red"}``) keeps instances some filtered observation
    describes so.
    """
    _check(limit, offset, near)
    flt = ObsFilter(time_window=time_window, uav_ids=uav_ids, rounds=rounds, max_round=max_round)
    sims: dict[int, float] | None = None
    if text is not None:
        if not text.strip():
            raise InvalidInput("text must not be blank", details={"field": "text"})
        floor = DEFAULT_MIN_SIMILARITY if min_similarity is None else float(min_similarity)
        sims = {
            i: s
            for i, s in _text_similarities(session, store, embedder, text).items()
            if s >= floor
        }
        if not sims:
            return []
    box: list[Any] = []
    if near is not None:
        x, y, r = (float(v) for v in near)
        slack = r + 2 * 250.0  # stored positions are over all rounds: re-tested below
        box = [
            ObjectInstance.x.between(x - slack, x + slack),
            ObjectInstance.y.between(y - slack, y + slack),
        ]
    ids = _matching_ids(session, flt, sims, box)
    if near is None and not attributes:  # order without aggregating: only the page is read
        if sims is not None:
            ids.sort(key=lambda i: (-sims[i], i))
        page = ids[offset : offset + limit]
        agg = _aggregates(session, page, flt)
        return [ObjectHit(object=agg[i], similarity=_sim(sims, i)) for i in page if i in agg]
    agg = _aggregates(session, ids, flt)
    objs = [agg[i] for i in ids if i in agg]
    if attributes:
        objs = [o for o in objs if _has_attributes(o, attributes)]
    if near is not None:
        x, y, r = (float(v) for v in near)
        dist = {o.id: math.hypot(o.position[0] - x, o.position[1] - y) for o in objs}
        objs = [o for o in objs if dist[o.id] <= r]
        if sims is None:
            objs.sort(key=lambda o: (dist[o.id], o.id))
    if sims is not None:
        objs.sort(key=lambda o: (-sims[o.id], o.id))
    return [ObjectHit(object=o, similarity=_sim(sims, o.id)) for o in objs[offset : offset + limit]]


_agg_cache: dict[tuple[Any, ...], ObjectInstanceRead] = {}
_agg_version: dict[str, int] = {}
AGG_CACHE_MAX = 50000


def _aggregates(
    session: Session, ids: Sequence[int], flt: ObsFilter
) -> dict[int, ObjectInstanceRead]:
    """Each instance aggregated under the filters, cached per index version.

    Reading and aggregating an instance's observations is what a family question spends
    (thousands of rows at 10^4 frames); between two updates of the index the answer for a given
    filter cannot change, so it is kept in-process, keyed by database, index version and
    filter, and dropped when the version moves. Returned objects are shared: callers copy
    before mutating.
    """
    bind = session.get_bind()
    db = f"{bind.url}#{id(bind)}"
    version = index_version(session)
    if _agg_version.get(db) != version or len(_agg_cache) >= AGG_CACHE_MAX:
        for k in [k for k in _agg_cache if k[0] == db]:
            del _agg_cache[k]
        if len(_agg_cache) >= AGG_CACHE_MAX:
            _agg_cache.clear()
        _agg_version[db] = version
    fkey = (
        db, version, flt.time_window, tuple(flt.uav_ids) if flt.uav_ids is not None else None,
        tuple(flt.rounds) if flt.rounds is not None else None, flt.max_round,
    )  # fmt: skip
    out: dict[int, ObjectInstanceRead] = {}
    todo = []
    for i in ids:
        got = _agg_cache.get((*fkey, i))
        if got is None:
            todo.append(i)
        else:
            out[i] = got
    if todo:
        obs = _observations(session, todo, flt)
        for i in todo:
            if i in obs:
                out[i] = _agg_cache[(*fkey, i)] = aggregate(i, obs[i])
    return out


def _sim(sims: dict[int, float] | None, iid: int) -> float:
    return round(min(sims[iid], 1.0), 4) if sims is not None else 1.0


def _has_attributes(obj: ObjectInstanceRead, wanted: dict[str, str]) -> bool:
    """Every wanted ``kind: value`` is said of it by at least one observation ("red" matches
    "dark red")."""
    for kind, value in wanted.items():
        said = obj.attributes.get(kind, {})
        v = value.strip().lower()
        if not any(v == s or v in s.split() for s in said):
            return False
    return True


def _matching_ids(
    session: Session, flt: ObsFilter, sims: dict[int, float] | None, box: list[Any]
) -> list[int]:
    """Instance ids with at least one observation passing the filters, ascending."""
    base = select(ObjectObservation.instance_id).distinct()
    if box:
        base = base.join(ObjectInstance, ObjectInstance.id == ObjectObservation.instance_id).where(
            *box
        )
    base = flt.apply(base)
    if sims is None:
        return sorted(session.scalars(base))
    cands = sorted(sims)
    out: list[int] = []
    for start in range(0, len(cands), _SQL_IN):
        chunk = cands[start : start + _SQL_IN]
        out += session.scalars(base.where(ObjectObservation.instance_id.in_(chunk)))
    return sorted(out)


def search_page(
    session: Session,
    *,
    store: Any,
    embedder: Any,
    q: str | None = None,
    x: float | None = None,
    y: float | None = None,
    radius: float | None = None,
    t0: float | None = None,
    t1: float | None = None,
    uav_id: str | None = None,
    round_id: int | None = None,
    max_round: int | None = None,
    min_similarity: float | None = None,
    limit: int = 50,
    offset: int = 0,
) -> ObjectPage:
    """``GET /objects``: the query parameters checked together, then :func:`search_objects`."""
    region = [x, y, radius]
    if any(v is not None for v in region) and any(v is None for v in region):
        missing = [n for n, v in zip(("x", "y", "radius"), region, strict=True) if v is None]
        raise InvalidInput(
            f"a region needs x, y and radius together: {', '.join(missing)} missing",
            details={"field": missing[0]},
        )
    if t0 is not None and t1 is not None and t1 < t0:
        raise InvalidInput("t1 must be >= t0", details={"field": "t1"})
    if uav_id is not None and session.get(Uav, uav_id) is None:
        raise NotFound(f"unknown UAV {uav_id!r}", details={"field": "uav_id", "uav_id": uav_id})
    window = None
    if t0 is not None or t1 is not None:
        window = (-math.inf if t0 is None else t0, math.inf if t1 is None else t1)
    hits = search_objects(
        session, store=store, embedder=embedder, text=q,
        near=None if x is None else (x, y, radius),  # type: ignore[arg-type]
        time_window=window, uav_ids=[uav_id] if uav_id else None,
        rounds=[round_id] if round_id is not None else None, max_round=max_round,
        min_similarity=min_similarity, limit=limit, offset=offset,
    )  # fmt: skip
    return ObjectPage(items=hits, limit=limit, offset=offset, memory_version=index_version(session))
