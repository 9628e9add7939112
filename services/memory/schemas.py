"""The shapes the memory store speaks: records in, hits out, filters as Milvus expressions.

Kept free of pymilvus so the QA agent, the GAE examinee and the ingestion service can build
filters and read hits without a Milvus client at hand.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from services.errors import InvalidInput

Collection = Literal["global", "candidate"]
HitSource = Literal["text", "position", "time"]

MAX_UAV_ID_CHARS = 256
MAX_CAPTION_BYTES = 4096
POSE_FIELDS = ("x", "y", "z", "roll", "pitch", "yaw")
# Scalar fields stored next to the two vectors; also what a hit carries back.
SCALAR_FIELDS = ("id", "uav_id", "round", "frame_index", "time", *POSE_FIELDS, "caption")
NEVER = "id < -9223372036854775807"  # a filter no row matches (ids are SQL frame ids)


@dataclass
class MemoryRecord:
    """One captioned, embedded, posed frame as Milvus stores it.

    ``id`` is the SQL frame id, so SQL and vector rows correspond 1:1 and re-sending a frame
    overwrites its row instead of duplicating it. ``embedding`` is the normalised caption
    embedding, shape ``(dim,)``.
    """

    id: int
    uav_id: str
    round: int
    frame_index: int
    time: float
    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    caption: str
    embedding: Sequence[float] | np.ndarray = field(repr=False, default=())
    # ground-projected detector output: [{"label", "position": [x, y, z], "score"?}]
    detections: Sequence[dict[str, Any]] = ()
    # end of the interval a keyframe stands for (its folded observations); None: ``time``
    time_end: float | None = None

    @property
    def pose(self) -> list[float]:
        return [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]

    @property
    def position(self) -> list[float]:
        return [self.x, self.y, self.z]

    @classmethod
    def from_pose(
        cls,
        *,
        id: int,  # noqa: A002 - the contract's field name
        uav_id: str,
        round: int,  # noqa: A002
        frame_index: int,
        time: float,
        pose: Sequence[float],
        caption: str,
        embedding: Sequence[float] | np.ndarray,
        detections: Sequence[dict[str, Any]] = (),
        time_end: float | None = None,
    ) -> MemoryRecord:
        """Build a record from a 6-D pose ``[x, y, z, roll, pitch, yaw]`` as frames carry it."""
        if len(pose) != 6:
            raise InvalidInput(
                f"pose must have 6 numbers, got {len(pose)}", details={"field": "pose"}
            )
        x, y, z, roll, pitch, yaw = (float(v) for v in pose)
        return cls(
            id=id,
            uav_id=uav_id,
            round=round,
            frame_index=frame_index,
            time=time,
            x=x,
            y=y,
            z=z,
            roll=roll,
            pitch=pitch,
            yaw=yaw,
            caption=caption,
            embedding=embedding,
            detections=detections,
            time_end=time_end,
        )


@dataclass
class MemoryHit:
    """A retrieved memory: the record's scalar fields, a score (higher = better) and its source.

    Scores are comparable only within one source: cosine similarity for ``text``, minus the
    distance in metres for ``position``, ``1 / (1 + |t - window centre|)`` for ``time``.
    """

    id: int
    uav_id: str
    round: int
    frame_index: int
    time: float
    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    caption: str
    score: float
    source: HitSource
    detections: Sequence[dict[str, Any]] = ()
    time_end: float | None = None  # a keyframe's interval end (None: a single instant)

    @property
    def pose(self) -> list[float]:
        return [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]

    @property
    def position(self) -> list[float]:
        return [self.x, self.y, self.z]

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def finite_value(value: Any, name: str) -> float:
    """``value`` as a finite float, or a 422 naming ``name`` (filters and records share it)."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a number", details={"field": name}) from exc
    if not math.isfinite(out):
        raise InvalidInput(f"{name} must be finite, got {out}", details={"field": name})
    return out


def round_number(value: Any, name: str) -> int:
    """``value`` as a round number (a non-negative int, not a bool), or a 422 naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise InvalidInput(f"{name} must be a non-negative integer", details={"field": name})
    return int(value)


_SHORT_ESCAPES = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\r": "\\r", "\t": "\\t"}


def quote(value: str) -> str:
    """A Milvus string literal for ``value`` that cannot break out of its quotes.

    Milvus parses Go-style escapes in double-quoted literals: quotes, backslashes and common
    control characters (newline, tab, CR) their short escapes, and everything else, non-ASCII
    included, stays literal. Other control characters have no escape Milvus accepts and are
    refused with ``InvalidInput``.
    """
    out = []
    for c in str(value):
        if c in _SHORT_ESCAPES:
            out.append(_SHORT_ESCAPES[c])
        elif ord(c) < 32 or ord(c) == 127:
            # Milvus knows no escape for the rest (it rejects \\u and \\x): refuse, don't 500.
            raise InvalidInput(f"control character {c!r} is not allowed in filter value {value!r}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


@dataclass(frozen=True)
class MemoryFilter:
    """Scalar restrictions on a memory search.

    ``time_window`` is inclusive ``(t0_s, t1_s)``; ``max_round`` is the memory version (rows
    with ``round <= max_round``); ``rounds`` keeps only the listed rounds. ``None`` means no
    restriction; an empty ``uav_ids`` or ``rounds`` matches nothing.
    """

    uav_ids: Sequence[str] | None = None
    time_window: tuple[float, float] | None = None
    max_round: int | None = None
    rounds: Sequence[int] | None = None

    def __post_init__(self) -> None:
        if self.uav_ids is not None:
            if isinstance(self.uav_ids, str):
                raise InvalidInput(
                    "uav_ids must be a list of UAV ids, not one string",
                    details={"field": "uav_ids"},
                )
            ids = tuple(dict.fromkeys(str(u) for u in self.uav_ids))
            object.__setattr__(self, "uav_ids", ids)
        if self.time_window is not None:
            if len(self.time_window) != 2:
                raise InvalidInput("time_window must be [t0, t1]", details={"field": "time_window"})
            t0 = finite_value(self.time_window[0], "time_window")
            t1 = finite_value(self.time_window[1], "time_window")
            if t1 < t0:
                raise InvalidInput(
                    f"time_window must have t0 <= t1, got [{t0}, {t1}]",
                    details={"field": "time_window"},
                )
            object.__setattr__(self, "time_window", (t0, t1))
        if self.max_round is not None:
            object.__setattr__(self, "max_round", round_number(self.max_round, "max_round"))
        if self.rounds is not None:
            rounds = tuple(sorted({round_number(r, "rounds") for r in self.rounds}))
            object.__setattr__(self, "rounds", rounds)

    def is_empty(self) -> bool:
        return all(v is None for v in (self.uav_ids, self.time_window, self.max_round, self.rounds))

    def merge(self, other: MemoryFilter | None) -> MemoryFilter:
        """The intersection of two filters (a row must pass both)."""
        if other is None:
            return self
        uav_ids = _intersect(self.uav_ids, other.uav_ids)
        rounds = _intersect(self.rounds, other.rounds)
        window = self.time_window
        if other.time_window is not None:
            if window is None:
                window = other.time_window
            else:
                lo, hi = max(window[0], other.time_window[0]), min(window[1], other.time_window[1])
                window = (lo, hi) if lo <= hi else None
                if window is None:  # disjoint windows: nothing can match
                    return MemoryFilter(uav_ids=())
        max_round = self.max_round
        if other.max_round is not None:
            max_round = other.max_round if max_round is None else min(max_round, other.max_round)
        return MemoryFilter(uav_ids=uav_ids, time_window=window, max_round=max_round, rounds=rounds)

    def to_expr(self, *, intervals: bool = False) -> str:
        """The Milvus boolean expression for this filter (``""`` when unrestricted).

        ``intervals``: rows carry ``[time, time_end]`` (keyframes standing for the frames
        folded into them), so a time window keeps the rows whose interval overlaps it.
        """
        parts: list[str] = []
        if self.uav_ids is not None:
            if not self.uav_ids:
                return NEVER
            parts.append(f"uav_id in [{', '.join(quote(u) for u in self.uav_ids)}]")
        if self.time_window is not None:
            t0, t1 = self.time_window
            if intervals:
                parts.append(f"time <= {t1!r} and time_end >= {t0!r}")
            else:
                parts.append(f"time >= {t0!r} and time <= {t1!r}")
        if self.max_round is not None:
            parts.append(f"round <= {self.max_round}")
        if self.rounds is not None:
            if not self.rounds:
                return NEVER
            parts.append(f"round in [{', '.join(str(r) for r in self.rounds)}]")
        return " and ".join(f"({p})" for p in parts)


def _intersect(a: Sequence[Any] | None, b: Sequence[Any] | None) -> tuple[Any, ...] | None:
    if a is None:
        return None if b is None else tuple(b)
    if b is None:
        return tuple(a)
    keep = set(b)
    return tuple(v for v in a if v in keep)


def merge_filters(*filters: MemoryFilter | None) -> MemoryFilter | None:
    """Intersect any number of optional filters; ``None`` when none was given."""
    out: MemoryFilter | None = None
    for f in filters:
        if f is None:
            continue
        out = f if out is None else out.merge(f)
    return out
