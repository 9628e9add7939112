"""Object instances for the QA families: from the object index, or fused from frames on the fly.

"Which UAVs", "how many", "when", attributes and spatial relations are questions about *things*,
so the reader asks an :class:`ObjectSource` for instances (label, colour, states, position with
an uncertainty radius, observation intervals, UAVs, frames) rather than reading a top-k of frames.
Two sources share one shape:

* :class:`IndexObjects` reads the object-instance index (``services.objects``: fused across
  frames, UAVs and rounds at ingestion, SQL + Milvus) through its public search API;
* :class:`FrameInstances` fuses the mentions of a wide frame retrieval itself (hierarchical
  clustering in ``scipy`` over a gate that grows with each mention's position uncertainty), for
  callers without a database session (the GAE examinee, a bare retriever) or a memory the index
  has not covered yet.

Either way the instances come from memory content only: captions, detections, poses, times.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from services.memory.schemas import MemoryFilter
from services.qa.agent_base import evidence_from_hit
from services.qa.lexicon import Lexicon, Mention, matches, state_words
from services.qa.parser import Target
from services.qa.reader import Evidence, detection_matches, target_grade
from services.qa.spans import uav_matches

WIDE_K = 200  # frames a family question reads per query (returning rows is what k costs)
EVIDENCE_K = 50  # frames per query read beside the index: evidence only, the index counts
DETECTION_RADIUS_M = 6.0  # a projected detection's position uncertainty
FOOTPRINT_RADIUS_PER_M = 0.5  # a caption-only mention: within about half the height of the pose
MIN_RADIUS_M = 5.0
INTERVAL_GAP_S = 2.0  # sightings further apart than this are separate observation intervals
FRAGMENT_REACH = 2.0  # a fragment lies within this many fusion gates of its instance
FRAGMENT_RATIO = 4  # ... which was seen at least this many times as often
# Scenery every aerial caption mentions: not "things seen" for describe / relation answers.
SCENERY = frozenset(
    {"road", "building", "residential building", "house", "intersection", "park", "roundabout",
     "parking lot", "tower", "bridge", "landmark", "event", "vehicle", "person", "tree"}
)  # fmt: skip


@dataclass
class Instance:
    """One object instance with the aggregates the families read."""

    id: int
    label: str
    position: list[float]
    radius_m: float
    intervals: list[list[float]]
    uav_ids: list[str]
    frame_ids: list[int]
    observations: int
    labels: list[str] = field(default_factory=list)
    attributes: dict[str, dict[str, int]] = field(default_factory=dict)
    similarity: float = 1.0
    source: str = "frames"
    located: int = 0  # sightings placed by a projected detection (not the observer's pose)

    @property
    def first_seen(self) -> float:
        return min(t0 for t0, _ in self.intervals) if self.intervals else math.nan

    @property
    def last_seen(self) -> float:
        return max(t1 for _, t1 in self.intervals) if self.intervals else math.nan

    @property
    def colour(self) -> str | None:
        colours = self.attributes.get("colour") or {}
        return max(colours, key=lambda c: colours[c]) if colours else None

    @property
    def name(self) -> str:
        """How an answer names it ("black car"): the colour the observations agree on + label."""
        colour = self.colour
        if colour and not self.label.startswith(colour):
            return f"{colour} {self.label}"
        return self.label

    def distance_m(self, xy: Sequence[float]) -> float:
        return math.hypot(self.position[0] - float(xy[0]), self.position[1] - float(xy[1]))

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "label": self.label,
            "name": self.name,
            "labels": list(self.labels),
            "attributes": {k: dict(v) for k, v in self.attributes.items()},
            "position": [round(float(v), 3) for v in self.position],
            "radius_m": round(float(self.radius_m), 3),
            "first_seen": self.first_seen,
            "last_seen": self.last_seen,
            "intervals": [list(iv) for iv in self.intervals],
            "uav_ids": list(self.uav_ids),
            "frame_ids": list(self.frame_ids),
            "observations": self.observations,
            "similarity": round(float(self.similarity), 4),
            "source": self.source,
        }


@dataclass
class Query:
    """What the families ask a source: a target (None: anything), restrictions, a region."""

    target: Target | None = None
    time_window: tuple[float, float] | None = None
    uav_refs: tuple[str, ...] = ()
    near: tuple[float, float, float] | None = None  # (x, y, radius_m)
    limit: int = 200


class ObjectSource(Protocol):
    """Where instances come from (:class:`IndexObjects`, :class:`FrameInstances`)."""

    def find(self, query: Query) -> list[Instance]: ...

    def frames(self) -> list[Evidence]: ...  # the frames read so far (evidence for the answer)

    def seen_uavs(self) -> set[str]: ...  # every UAV id the reads met (to tell unknown ids)

    def latest_time(self) -> float | None: ...


def merge_intervals(times: Sequence[float], gap_s: float = INTERVAL_GAP_S) -> list[list[float]]:
    """Sighting times merged into ``[[t0, t1], ...]``, split at gaps over ``gap_s``."""
    out: list[list[float]] = []
    for t in sorted(float(v) for v in times):
        if out and t - out[-1][1] <= gap_s:
            out[-1][1] = t
        else:
            out.append([t, t])
    return [[round(a, 3), round(b, 3)] for a, b in out]


def _in_window(t: float, window: tuple[float, float] | None) -> bool:
    return window is None or window[0] <= t <= window[1]


def _uav_ok(uav_id: str, refs: Sequence[str]) -> bool:
    return not refs or any(uav_matches(r, uav_id) for r in refs)


@dataclass
class _Sighting:
    frame: Evidence
    mention: Mention | None
    label: str
    colour: str | None
    states: tuple[str, ...]
    xy: tuple[float, float]
    radius: float
    phrase: str
    kinds: frozenset[str] = frozenset()  # the label and every more generic kind of it


def same_kind(a: _Sighting, b: _Sighting) -> bool:
    """One object may be named by both: the same label, or one a more generic kind of the
    other ("person" and "pedestrian"), never two siblings ("taxi" and "sedan")."""
    return a.label == b.label or a.label in b.kinds or b.label in a.kinds


class FrameInstances:
    """Instances fused from a wide frame retrieval (see the module docstring)."""

    def __init__(self, retriever: Any, lexicon: Lexicon, *, wide_k: int = WIDE_K) -> None:
        self.retriever = retriever
        self.lex = lexicon
        self.wide_k = wide_k
        self.read: dict[int, Evidence] = {}
        self.trace: list[dict[str, Any]] = []
        self._next_id = 1

    def frames(self) -> list[Evidence]:
        return list(self.read.values())

    def seen_uavs(self) -> set[str]:
        return {ev.uav_id for ev in self.read.values()}

    def latest_time(self) -> float | None:
        return max((ev.time for ev in self.read.values()), default=None)

    def _fetch(self, query: Query) -> list[Evidence]:
        k = self.wide_k
        if query.target is not None:
            texts = [query.target.text, *query.target.entity.synonyms[:1]]
            texts = list(dict.fromkeys(t for t in texts if t.strip()))
            many = getattr(self.retriever, "search_text_many", None)
            if many is not None and len(texts) > 1:
                hits = [h for hs in many(texts, k=k) for h in hs]
            else:
                hits = [h for t in texts for h in self.retriever.search_text(t, k=k)]
            tool = {"tool": "search_text", "queries": texts}
        elif query.near is not None:
            x, y, r = query.near
            hits = self.retriever.search_position([x, y, 0.0], k=k, radius_m=r + 150.0)
            tool = {"tool": "search_position", "xyz": [x, y, 0.0], "radius_m": r + 150.0}
        else:
            t0, t1 = query.time_window or (0.0, 1e12)
            t1 = min(t1, 1e12)
            hits = self.retriever.search_time(t0, t1, k=k)
            tool = {"tool": "search_time", "t0": t0, "t1": t1}
            ids = sorted({evidence_from_hit(h).uav_id for h in hits} | self.seen_uavs())
            ids = [u for u in ids if _uav_ok(u, query.uav_refs)]
            if query.uav_refs and ids and len(hits) >= k:  # truncated: read that UAV's own frames
                hits = self.retriever.search_time(t0, t1, k=k, filters=MemoryFilter(uav_ids=ids))
                tool["uav_ids"] = ids
        self.trace.append({**tool, "k": k, "hits": len(hits)})
        out = []
        for h in hits:
            ev = evidence_from_hit(h)
            self.read.setdefault(ev.memory_id, ev)
            out.append(ev)
        return list({ev.memory_id: ev for ev in out}.values())

    def _sightings(self, frames: Sequence[Evidence], query: Query) -> list[_Sighting]:
        out: list[_Sighting] = []
        for ev in frames:
            if not _in_window(ev.time, query.time_window) or not _uav_ok(ev.uav_id, query.uav_refs):
                continue
            used: set[int] = set()  # a detection places one mention of its frame, not two
            for m in self._mentions(ev, query.target):
                xy, radius = self._locate(ev, m, query.target, used)
                label = query.target.entity.label if m is None else m.entity.label
                colour = (
                    (query.target.colour if m is None else m.colour)
                    if query.target
                    else (m.colour if m else None)
                )
                states = m.attributes if m is not None else ()
                phrase = " ".join(p for p in (colour, label) if p)
                kinds = (query.target.entity if m is None else m.entity).kinds
                out.append(_Sighting(ev, m, label, colour, states, xy, radius, phrase, kinds))
        return out

    def _mentions(self, ev: Evidence, target: Target | None) -> list[Mention | None]:
        if target is not None and target.free_text:
            return [None] if target_grade(target, ev.caption, self.lex) == "strong" else []
        found: list[Mention | None] = []
        for m in self.lex.mentions(ev.caption):
            if m.negated:
                continue
            if target is None:
                generic = m.entity.label == m.entity.category
                if generic or (m.entity.label in SCENERY and not state_words(m.attributes)):
                    continue
                found.append(m)
            elif matches(target.entity, target.colour, m, target.attributes) == "strong":
                found.append(m)
        return found

    def _locate(
        self, ev: Evidence, m: Mention | None, target: Target | None, used: set[int]
    ) -> tuple[tuple[float, float], float]:
        """The first unused detection of the mention's kind in its frame, else the pose."""
        want = target if m is None else Target(m.entity, m.colour, m.attributes)
        for k, det in enumerate(ev.detections):
            pos = det.get("position")
            if k in used or pos is None or len(pos) < 2:
                continue
            if detection_matches(want, str(det.get("label", "")), self.lex):
                used.add(k)
                return (float(pos[0]), float(pos[1])), DETECTION_RADIUS_M
        radius = max(MIN_RADIUS_M, FOOTPRINT_RADIUS_PER_M * max(float(ev.pose[2]), 0.0))
        return (float(ev.pose[0]), float(ev.pose[1])), radius

    def find(self, query: Query) -> list[Instance]:
        frames = self._fetch(query)
        sightings = self._sightings(frames, query)
        instances = self._fuse(sightings)
        if query.near is not None:
            x, y, r = query.near
            instances = [i for i in instances if i.distance_m((x, y)) <= r + i.radius_m]
        instances.sort(key=lambda i: (-i.observations, i.first_seen))
        return instances[: query.limit]

    def _fuse(self, sightings: list[_Sighting]) -> list[Instance]:
        """Sightings fused into instances: average-linkage clustering on a gated distance.

        Two sightings may be one object when they name the same kind (label), agree on colour
        (or one says none) and lie within the sum of their uncertainty radii; the distance is
        scaled by that sum, so the gate grows with uncertainty, and clusters cut at 1.
        """
        if not sightings:
            return []
        from scipy.cluster.hierarchy import fcluster, linkage
        from scipy.spatial.distance import squareform

        n = len(sightings)
        if n == 1:
            return [self._instance([sightings[0]])]
        xy = np.array([s.xy for s in sightings])
        radius = np.array([s.radius for s in sightings])
        dist = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        dist = dist / (radius[:, None] + radius[None, :])
        kinds, kind_of = _kind_classes(sightings)
        colours = np.array([s.colour or "" for s in sightings])
        conflict = ~kinds[kind_of[:, None], kind_of[None, :]] | (
            (colours[:, None] != colours[None, :])
            & (colours[:, None] != "")
            & (colours[None, :] != "")
        )
        dist = np.where(conflict, 1e6, dist)
        np.fill_diagonal(dist, 0.0)
        groups = fcluster(linkage(squareform(dist, checks=False), "average"), 1.0, "distance")
        clusters = [[sightings[i] for i in np.flatnonzero(groups == g)] for g in np.unique(groups)]
        return [self._instance(c) for c in _absorb_colour_errors(clusters)]

    def _instance(self, members: list[_Sighting]) -> Instance:
        precise = [s for s in members if s.radius <= DETECTION_RADIUS_M] or members
        xy = np.median(np.array([s.xy for s in precise]), axis=0)
        colours = Counter(s.colour for s in members if s.colour)
        states = Counter(a for s in members for a in s.states)
        attributes: dict[str, dict[str, int]] = {}
        if colours:
            attributes["colour"] = dict(colours.most_common())
        if states:
            attributes["state"] = dict(states.most_common())
        frames = sorted(
            {s.frame.memory_id: s.frame for s in members}.values(), key=lambda e: e.time
        )
        inst = Instance(
            id=self._next_id,
            label=Counter(s.label for s in members).most_common(1)[0][0],
            labels=[p for p, _ in Counter(s.phrase for s in members).most_common()],
            position=[float(xy[0]), float(xy[1]), 0.0],
            radius_m=float(np.median([s.radius for s in precise])),
            intervals=merge_intervals([e.time for e in frames]),
            uav_ids=sorted({e.uav_id for e in frames}),
            frame_ids=[e.memory_id for e in frames],
            observations=len(frames),
            attributes=attributes,
            located=sum(1 for s in members if s.radius <= DETECTION_RADIUS_M),
        )
        self._next_id += 1
        return inst


def _kind_classes(sightings: Sequence[_Sighting]) -> tuple[np.ndarray, np.ndarray]:
    """(compatible[u, v] over the distinct labels, each sighting's label index)."""
    first: dict[str, _Sighting] = {}
    for s in sightings:
        first.setdefault(s.label, s)
    reps = list(first.values())
    compat = np.array([[same_kind(a, b) for b in reps] for a in reps], dtype=bool)
    index = {s.label: i for i, s in enumerate(reps)}
    return compat, np.array([index[s.label] for s in sightings])


def _absorb_colour_errors(clusters: list[list[_Sighting]]) -> list[list[_Sighting]]:
    """Merge a same-kind minority cluster into a larger one it belongs to.

    Two cases, both the captioner's or the projection's errors rather than a second object:

    * an overlapping cluster of another colour: an object has one colour; when a few of its
      sightings say another ("a blue car" where dozens of frames say green), the minority
      joins the majority (its colour votes stay in the attribute support, where the majority
      wins);
    * a fragment just outside the gate, a few sightings next to an instance seen
      ``FRAGMENT_RATIO`` times as often, never in the same frame as it (co-visibility: two
      objects in view together are two sightings of one frame; one object's detection projected
      off by a few metres in some frames is never beside itself).
    """
    order = sorted(range(len(clusters)), key=lambda i: -len(clusters[i]))
    centre = [np.median(np.array([s.xy for s in c]), axis=0) for c in clusters]
    reach = [float(np.median([s.radius for s in c])) for c in clusters]
    frames = [{s.frame.memory_id for s in c} for c in clusters]
    merged: dict[int, int] = {}
    for rank, i in enumerate(order):
        for j in order[:rank]:
            j = merged.get(j, j)
            if not same_kind(clusters[j][0], clusters[i][0]) or len(clusters[j]) < 2 * len(
                clusters[i]
            ):
                continue
            dist = float(np.hypot(*(centre[i] - centre[j])))
            gate = reach[i] + reach[j]
            if dist <= gate or (
                dist <= FRAGMENT_REACH * gate
                and len(clusters[j]) >= FRAGMENT_RATIO * len(clusters[i])
                and not frames[i] & frames[j]
            ):
                merged[i] = j
                break
    out: dict[int, list[_Sighting]] = {}
    for i in order:
        out.setdefault(merged.get(i, i), []).extend(clusters[i])
    return list(out.values())


def _corroborated(frames: list[Evidence]) -> list[Evidence]:
    """An instance's frames without the lone ones: a UAV that saw it once while another UAV saw
    it in many frames, or a single-frame sighting interval beside longer ones, is most likely a
    caption error (a real object stays in view while the camera passes over it)."""
    per_uav = Counter(e.uav_id for e in frames)
    if max(per_uav.values(), default=0) >= 3:
        frames = [e for e in frames if per_uav[e.uav_id] >= 2]
    times = [e.time for e in frames]
    spans = merge_intervals(times)
    counts = [sum(1 for t in times if a <= t <= b) for a, b in spans]
    if counts and max(counts) >= 3:
        lone = [(a, b) for (a, b), c in zip(spans, counts, strict=True) if c == 1]
        frames = [e for e in frames if not any(a <= e.time <= b for a, b in lone)]
    return frames


class IndexObjects:
    """Instances from the object index (``services.objects.service.search_objects``).

    Hits are re-checked against the question's words (``target_grade`` on each label with the
    instance's majority colour), because embedding similarity alone calls a white car a black
    one; the index's own restrictions (memory version, time window, UAVs) are passed through.
    """

    def __init__(
        self,
        session: Any,
        *,
        store: Any,
        embedder: Any,
        lexicon: Lexicon,
        max_round: int | None = None,
        uav_ids: list[str] | None = None,
        time_window: tuple[float, float] | None = None,
        frames: FrameInstances | None = None,
    ) -> None:
        self.session = session
        self.store = store
        self.embedder = embedder
        self.lex = lexicon
        self.max_round = max_round
        self.uav_ids = uav_ids
        self.time_window = time_window
        self.fallback = frames  # evidence frames and UAV/time bounds come from frame reads
        self.trace: list[dict[str, Any]] = []

    def frames(self) -> list[Evidence]:
        return self.fallback.frames() if self.fallback else []

    def seen_uavs(self) -> set[str]:
        return self.fallback.seen_uavs() if self.fallback else set()

    def latest_time(self) -> float | None:
        return self.fallback.latest_time() if self.fallback else None

    def find(self, query: Query) -> list[Instance]:
        from services.objects.service import search_objects

        window = query.time_window or self.time_window
        if query.time_window and self.time_window:
            window = (max(query.time_window[0], self.time_window[0]),
                      min(query.time_window[1], self.time_window[1]))  # fmt: skip
        t0 = time.perf_counter()
        hits = search_objects(
            self.session, store=self.store, embedder=self.embedder,
            text=query.target.text if query.target else None, near=query.near,
            time_window=window, uav_ids=self.uav_ids, max_round=self.max_round,
            limit=max(query.limit, 50),
        )  # fmt: skip
        self.trace.append({"tool": "search_objects", "text": query.target.text if query.target
                           else None, "near": query.near, "hits": len(hits),
                           "ms": round((time.perf_counter() - t0) * 1000, 2)})  # fmt: skip
        out = []
        sightings = self._sightings([int(h.object.id) for h in hits], window)
        for hit in hits:
            inst = _corroborate(from_index(hit.object, float(hit.similarity)), sightings)
            if inst is None or not _uav_ok_any(inst.uav_ids, query.uav_refs):
                continue
            if query.target is not None and not self._names(inst, query.target):
                continue
            if query.target is None and self._scenery(inst, sightings.get(inst.id)):
                continue
            out.append(inst)
        if self.fallback is not None:
            self.fallback._fetch(query)  # evidence frames (and the time span read) for the answer
        return out[: query.limit]

    def _scenery(self, inst: Instance, seen: list[_Seen] | None) -> bool:
        """Not a "thing seen" for describe / near answers, as the frame path decides: a generic
        word or a place ("street", "junction"); a phrase the lexicon does not know counts as a
        thing only when a detector boxed it (captions name paths and kerbs, detectors do not)."""
        if inst.label in SCENERY:
            return True
        found = self.lex.mentions(inst.label)
        if found:
            m = found[0]
            generic = m.entity.label == m.entity.category
            return (generic or m.entity.label in SCENERY) and not state_words(m.attributes)
        return seen is not None and all(s.source == "caption" for s in seen)

    def _sightings(
        self, ids: list[int], window: tuple[float, float] | None
    ) -> dict[int, list[_Seen]]:
        """Each hit instance's observations (frame, UAV, time) under the read's filters."""
        from sqlalchemy import select

        from services.objects.models import ObjectObservation as O
        from services.objects.service import ObsFilter

        if not ids:
            return {}
        flt = ObsFilter(time_window=window, uav_ids=self.uav_ids, max_round=self.max_round)
        stmt = flt.apply(select(O.instance_id, O.frame_id, O.uav_id, O.time, O.source)).where(
            O.instance_id.in_(ids)
        )
        out: dict[int, list[_Seen]] = {}
        for iid, fid, uav, t, src in self.session.execute(stmt):
            out.setdefault(int(iid), []).append(_Seen(int(fid), str(uav), float(t), str(src)))
        return out

    def _names(self, inst: Instance, target: Target) -> bool:
        colour = inst.colour
        for label in inst.labels or [inst.label]:
            phrase = label if (not colour or colour in label) else f"{colour} {label}"
            states = " ".join((inst.attributes.get("state") or {}).keys())
            if target_grade(target, f"{states} {phrase}".strip(), self.lex) == "strong":
                return True
        return False


@dataclass(frozen=True)
class _Seen:
    frame_id: int
    uav_id: str
    time: float
    source: str = "caption"


def _corroborate(inst: Instance, sightings: dict[int, list[_Seen]]) -> Instance | None:
    """The index instance without its lone sightings (:func:`_corroborated`, the rule the frame
    path applies) and, once a detector placed it, without the UAVs that only captioned it: a
    caption error fused into a real object must not add a UAV or a time."""
    seen = sightings.get(inst.id)
    if not seen:
        return inst
    kept = _corroborated(seen)  # type: ignore[arg-type]
    located = {s.uav_id for s in kept if s.source != "caption"}
    if located:  # a detector placed it: a UAV that only ever captioned it is a caption error
        kept = [s for s in kept if s.uav_id in located]
    if not kept:
        return None
    inst.located = sum(1 for s in kept if s.source != "caption")
    inst.intervals = merge_intervals([s.time for s in kept])  # the frame path's gap, not 10 s
    if len(kept) == len(seen):
        return inst
    inst.uav_ids = sorted({s.uav_id for s in kept})
    inst.frame_ids = list(dict.fromkeys(s.frame_id for s in kept))
    inst.observations = len(kept)
    return inst


def _uav_ok_any(uav_ids: Sequence[str], refs: Sequence[str]) -> bool:
    return not refs or any(uav_matches(r, u) for r in refs for u in uav_ids)


def from_index(obj: Any, similarity: float) -> Instance:
    """An :class:`Instance` from an ``ObjectInstanceRead`` (or a dict with its fields)."""
    get = obj.get if isinstance(obj, dict) else lambda k, d=None: getattr(obj, k, d)
    pos = list(get("position") or [0.0, 0.0, 0.0])
    return Instance(
        id=int(get("id")),
        label=str(get("label")),
        labels=list(get("labels") or []),
        attributes={k: dict(v) for k, v in (get("attributes") or {}).items()},
        position=[float(v) for v in (pos + [0.0, 0.0, 0.0])[:3]],
        radius_m=float(get("radius_m") or 0.0),
        intervals=[list(map(float, iv)) for iv in (get("intervals") or [])],
        uav_ids=list(get("uav_ids") or []),
        frame_ids=list(get("frame_ids") or []),
        observations=int(get("observations") or 0),
        similarity=similarity,
        source="index",
    )


def index_available() -> bool:
    """Whether this build has the object index (``services.objects``)."""
    try:
        from services.objects.service import search_objects  # noqa: F401
    except ImportError:
        return False
    return True
