"""Fusion of posed mentions into object instances (pure: arrays and tracks in, tracks out).

The scheme is the one ConceptGraphs / Hydra-style mapping uses for posed observations, cut to
what captions allow: a new observation joins the existing instance that is of the *same kind*
(cosine similarity of the phrase embeddings ≥ :data:`SAME_KIND_SIMILARITY`, or
:data:`PRECISE_SAME_KIND_SIMILARITY` when both are placed within 10 m, or
:data:`CLOSE_SAME_KIND_SIMILARITY` when two detections lie within :data:`CLOSE_M`; a caption
phrase merged with a detection also counts as the detector's word) and *close in
space* (centre distance ≤ the gate ``sqrt(r_obs² + r_inst²) + GATE_MARGIN_M``, which grows
with both uncertainties), else it starts a new instance. The mentions of one frame are
assigned jointly by the Hungarian algorithm (``scipy.optimize.linear_sum_assignment``), so two
cars in one frame never collapse into one instance. Candidates come from a uniform grid
(spatial hash), never from a scan of every instance. Positions fuse by inverse-variance
weights ``w = 1 / r²``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

SAME_KIND_SIMILARITY = 0.70  # measured on MiniLM: fire truck/engine .78, taxi/cab .71, car/bus .50
COLOUR_CONFLICT_PENALTY = 0.2  # a "white car" joins a "black car" one only if the same word
# Two precisely placed observations (detections) at one spot need less word agreement: a
# "sedan" and a "car" detected on the same metre are one thing (car / sedan .69).
PRECISE_RADIUS_M = 10.0
PRECISE_SAME_KIND_SIMILARITY = 0.6
# Two detections within a detection's own uncertainty of each other are one thing even when
# the words differ as much as a kind and its generic name do (taxi / car .52, taxi / vehicle
# .54: a detector that calls the taxi "car" in some frames); a person beside a car (.40) or a
# scooter (.45) stays apart. Two objects of one kind closer than this already fuse (the gate).
CLOSE_M = 3.0
CLOSE_SAME_KIND_SIMILARITY = 0.5
GATE_MARGIN_M = 5.0
GRID_CELL_M = 64.0
MAX_INSTANCE_RADIUS_M = 250.0
_INFEASIBLE = 1e6


@dataclass
class FusedMention:
    """A mention with its embedding and ground position (what the fusion consumes)."""

    phrase: str
    vec: np.ndarray
    x: float
    y: float
    z: float
    radius_m: float
    colour: str | None = None
    # a detector's word for the object a caption phrase names (caption + detection merged in
    # one frame): the mention is of the same kind as a track called either word
    alias: tuple[str, np.ndarray] | None = None


@dataclass
class Track:
    """The fused state of one instance while an update runs (``id`` None until written)."""

    id: int | None
    labels: Counter[str]
    vec: np.ndarray  # embedding of the current label
    x: float
    y: float
    z: float
    radius_m: float
    weight: float
    observations: int
    colours: Counter[str] = field(default_factory=Counter)
    touched: bool = False
    # cached: the majority label and colour (recounted only when another word gains), and the
    # phrase whose embedding ``vec`` is
    label: str = field(init=False, default="")
    colour: str | None = field(init=False, default=None)
    vec_key: str = field(init=False, default="")

    def __post_init__(self) -> None:
        self.label = self.labels.most_common(1)[0][0]
        self.colour = self.colours.most_common(1)[0][0] if self.colours else None
        self.vec_key = self.label

    def absorb(self, m: FusedMention) -> None:
        """Inverse-variance update of the position; the radius never drops below half the
        sharpest observation's (a caption's footprint centre is not the object)."""
        w = 1.0 / max(m.radius_m, 0.1) ** 2
        total = self.weight + w
        self.x = (self.x * self.weight + m.x * w) / total
        self.y = (self.y * self.weight + m.y * w) / total
        self.z = (self.z * self.weight + m.z * w) / total
        self.weight = total
        self.radius_m = max(1.0 / math.sqrt(total), min(self.radius_m, 0.5 * m.radius_m))
        self.labels[m.phrase] += 1
        if m.phrase != self.label:
            self.label = self.labels.most_common(1)[0][0]
        if m.colour:
            self.colours[m.colour] += 1
            if m.colour != self.colour:
                self.colour = self.colours.most_common(1)[0][0]
        self.observations += 1
        self.touched = True


def new_track(m: FusedMention) -> Track:
    w = 1.0 / max(m.radius_m, 0.1) ** 2
    return Track(
        id=None,
        labels=Counter({m.phrase: 1}),
        vec=m.vec,
        x=m.x,
        y=m.y,
        z=m.z,
        radius_m=min(m.radius_m, MAX_INSTANCE_RADIUS_M),
        weight=w,
        observations=1,
        colours=Counter({m.colour: 1}) if m.colour else Counter(),
        touched=True,
    )


class Grid:
    """Uniform-grid spatial hash of track indices (cell → indices), for gated lookups."""

    def __init__(self, cell_m: float = GRID_CELL_M) -> None:
        self.cell_m = cell_m
        self.cells: dict[tuple[int, int], list[int]] = {}
        self.where: dict[int, tuple[int, int]] = {}

    def _key(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.cell_m), math.floor(y / self.cell_m)

    def put(self, idx: int, x: float, y: float) -> None:
        key = self._key(x, y)
        old = self.where.get(idx)
        if old == key:
            return
        if old is not None:
            self.cells[old].remove(idx)
        self.cells.setdefault(key, []).append(idx)
        self.where[idx] = key

    def near(self, x: float, y: float, reach_m: float) -> list[int]:
        i0, j0 = self._key(x - reach_m, y - reach_m)
        i1, j1 = self._key(x + reach_m, y + reach_m)
        out: list[int] = []
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                out.extend(self.cells.get((i, j), ()))
        return out


class Fuser:
    """Tracks of one update (loaded candidates plus the ones it creates) behind a grid.

    A frame has a few mentions and a few candidates, so its cost is plain Python over the
    pairs (numpy's per-call overhead on such tiny arrays cost ~3x more, measured); phrase
    similarities are cached per pair of phrases, as a memory's vocabulary is small.
    """

    def __init__(self, tracks: Sequence[Track], vec_of: dict[str, np.ndarray]) -> None:
        self.tracks: list[Track] = list(tracks)
        self.vec_of = vec_of  # phrase -> unit embedding (labels change as support grows)
        self.grid = Grid()
        self._vecs: dict[str, np.ndarray] = dict(vec_of)
        for t in self.tracks:
            self._vecs.setdefault(t.vec_key, t.vec)
        self._sims: dict[tuple[str, str], float] = {}
        for i, t in enumerate(self.tracks):
            self.grid.put(i, t.x, t.y)
        # the widest track radius so far bounds the candidate search exactly: no gate
        # sqrt(r_m² + r_t²) + margin reaches further than r_m + max r_t + margin
        self.max_radius_m = max((t.radius_m for t in self.tracks), default=0.0)

    def _sim(self, a: str, b: str) -> float:
        key = (a, b) if a <= b else (b, a)
        got = self._sims.get(key)
        if got is None:
            got = float(np.dot(self._vecs[a], self._vecs[b]))
            self._sims[key] = got
        return got

    def assign_frame(self, mentions: Sequence[FusedMention]) -> list[int]:
        """Fuse one frame's mentions; returns the track index each one joined or started."""
        if not mentions:
            return []
        for m in mentions:
            self._vecs.setdefault(m.phrase, m.vec)
            if m.alias is not None:
                self._vecs.setdefault(*m.alias)
        reach = max(m.radius_m for m in mentions) + self.max_radius_m + GATE_MARGIN_M
        spots = {(m.x, m.y) for m in mentions}  # a caption's mentions share the footprint
        cands = sorted({i for x, y in spots for i in self.grid.near(x, y, reach)})
        result = [-1] * len(mentions)
        if cands:
            cost = self._cost(mentions, cands)
            if len(mentions) == 1:
                best = min(range(len(cands)), key=cost[0].__getitem__)
                if cost[0][best] < _INFEASIBLE:
                    result[0] = cands[best]
            else:
                rows, cols = linear_sum_assignment(np.array(cost))
                for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                    if cost[r][c] < _INFEASIBLE:
                        result[r] = cands[c]
        for r, m in enumerate(mentions):
            if result[r] >= 0:
                track = self.tracks[result[r]]
                before = track.label
                track.absorb(m)
                if track.label != before and track.label in self.vec_of:
                    track.vec = self.vec_of[track.label]
                    track.vec_key = track.label
            else:
                self.tracks.append(new_track(m))
                result[r] = len(self.tracks) - 1
            t = self.tracks[result[r]]
            self.grid.put(result[r], t.x, t.y)
            self.max_radius_m = max(self.max_radius_m, t.radius_m)
        return result

    def _kind_sim(self, m: FusedMention, t: Track) -> float:
        """How alike the mention's words and the track's label are (1: a word it was called)."""
        words = (m.phrase,) if m.alias is None else (m.phrase, m.alias[0])
        if any(w in t.labels for w in words):
            return 1.0
        return max(self._sim(w, t.vec_key) for w in words)

    def _cost(self, mentions: Sequence[FusedMention], cands: Sequence[int]) -> list[list[float]]:
        """``(mentions, candidates)`` cost: (1 − similarity) + distance / gate; gated pairs
        and pairs of another kind are infeasible."""
        out: list[list[float]] = []
        tracks = [self.tracks[i] for i in cands]
        for m in mentions:
            row: list[float] = []
            m_precise = m.radius_m <= PRECISE_RADIUS_M
            for t in tracks:
                gate = math.sqrt(m.radius_m**2 + t.radius_m**2) + GATE_MARGIN_M
                dist = math.hypot(m.x - t.x, m.y - t.y)
                if dist > gate:
                    row.append(_INFEASIBLE)
                    continue
                sim = self._kind_sim(m, t)
                if m.colour and t.colour and m.colour != t.colour:
                    sim -= COLOUR_CONFLICT_PENALTY
                precise = m_precise and t.radius_m <= PRECISE_RADIUS_M
                floor = SAME_KIND_SIMILARITY
                if precise:
                    floor = CLOSE_SAME_KIND_SIMILARITY if dist <= CLOSE_M else floor
                    floor = min(floor, PRECISE_SAME_KIND_SIMILARITY)
                if sim < floor:
                    row.append(_INFEASIBLE)
                    continue
                row.append((1.0 - min(sim, 1.0)) + dist / gate)
            out.append(row)
        return out
