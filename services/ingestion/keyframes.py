"""The keyframe policy: a frame that barely differs from the last kept one is folded into it.

A hovering or slow UAV sends runs of frames with the same view and (almost) the same caption;
storing each as a vector makes the memory, every search's pass over it and the object index
grow with airtime instead of with what was seen. With the policy on, a frame whose position,
heading and caption embedding stay within the thresholds of the UAV's current keyframe (same
round, no more than ``max_span_s`` later) becomes an *observation* of it: its SQL row is kept
(status ``folded``, ``keyframe_id`` = the keyframe), no vector is written, and the keyframe's
interval ``[time, time_end]`` is extended to cover it (the vector row is rewritten with the new
``time_end``, so a time-window search that falls on the observation finds the keyframe).

Invariant (checked by ``benchmarks/city_scale.py`` and ``tests/ingestion/test_keyframes.py``):
SQL rows = frames sent = ``stored`` (keyframes, one vector each) + ``folded`` observations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from services.config import Settings
from services.db.models import Frame, Memory


@dataclass(frozen=True)
class KeyframePolicy:
    """Thresholds under which a frame is folded into its UAV's current keyframe.

    ``max_move_m``: 3-D distance between the two camera positions; ``max_turn_rad``: largest
    of the roll / pitch / yaw differences (wrapped); ``min_similarity``: cosine similarity of
    the two caption embeddings; ``max_span_s``: longest interval one keyframe may stand for
    (a UAV hovering for an hour still leaves a keyframe every ``max_span_s``).
    """

    max_move_m: float = 2.0
    max_turn_rad: float = math.radians(10.0)
    min_similarity: float = 0.97
    max_span_s: float = 10.0

    def folds(
        self,
        key_pose: Sequence[float],
        key_time: float,
        key_vec: np.ndarray,
        pose: Sequence[float],
        time: float,
        vec: np.ndarray,
    ) -> bool:
        """Whether a frame (``pose``, ``time``, unit ``vec``) is an observation of the keyframe."""
        if not 0.0 <= time - key_time <= self.max_span_s:
            return False
        if math.dist(key_pose[:3], pose[:3]) > self.max_move_m:
            return False
        for a, b in zip(key_pose[3:6], pose[3:6], strict=True):
            turn = abs((b - a + math.pi) % (2 * math.pi) - math.pi)
            if turn > self.max_turn_rad:
                return False
        return float(np.dot(key_vec, vec)) >= self.min_similarity


def unit(vecs: np.ndarray) -> np.ndarray:
    """Rows scaled to length 1 (a zero row stays zero)."""
    arr = np.asarray(vecs, dtype=np.float32)
    norms = np.linalg.norm(arr, axis=-1, keepdims=True)
    return arr / np.where(norms > 0, norms, 1.0)


class Precomputed:
    """An encoder that answers from vectors already computed for these captions.

    The policy needs every caption's embedding before it can decide what to write; the
    pipelined writer then asks again per chunk, and this hands back the same vectors.
    """

    def __init__(self, by_caption: dict[str, np.ndarray], dim: int) -> None:
        self.by_caption = by_caption
        self.dim = dim

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        if not texts:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.stack([self.by_caption[t] for t in texts])


def keyframe_policy(settings: Settings) -> KeyframePolicy:
    """The policy of ``settings`` (degrees turned to radians)."""
    return KeyframePolicy(
        max_move_m=settings.keyframe_max_move_m,
        max_turn_rad=np.radians(settings.keyframe_max_turn_deg),
        min_similarity=settings.keyframe_min_similarity,
        max_span_s=settings.keyframe_max_span_s,
    )


def fold_observations(
    session: Session,
    policy: KeyframePolicy,
    embedder: Any,
    ready: list[Frame],
    global_round: dict[int, int],
    pilot_round: dict[int, int],
) -> tuple[list[Frame], set[int], list[Frame], Precomputed]:
    """Apply the keyframe policy to the global-memory frames of ``ready``.

    Each UAV's frames (per round, in time order) are compared with its current keyframe: the
    latest stored one of the round, then each frame kept here. Returns the frames still to
    write (keyframes, with any earlier keyframe whose interval grew appended), the folded
    frame ids, those earlier keyframes, and an encoder holding every caption's vector (each
    caption embedded once; the cache serves repeats).
    """
    texts = sorted({f.caption or "" for f in ready})
    by_caption = dict(zip(texts, unit(embedder.encode(texts)), strict=True))
    groups: dict[tuple[str, int], list[Frame]] = {}
    for f in ready:
        f.keyframe_id = None
        if f.id in global_round and f.id not in pilot_round:  # pilots are exam items: kept
            groups.setdefault((f.uav_id, global_round[f.id]), []).append(f)
    folded: set[int] = set()
    regrown: dict[int, Frame] = {}
    for (uav_id, round_no), group in groups.items():
        group.sort(key=lambda f: (f.time, f.index))
        key = _current_keyframe(session, uav_id=uav_id, round_no=round_no, until=group[0].time)
        key_vec = None
        if key is not None:
            caption = key.caption or ""
            if caption not in by_caption:
                by_caption[caption] = unit(embedder.encode([caption]))[0]
            key_vec = by_caption[caption]
        for f in group:
            vec = by_caption[f.caption or ""]
            has_observations = f.time_end is not None  # a keyframe retried: it stays one
            if (
                key is not None
                and not has_observations
                and policy.folds(key.pose, key.time, key_vec, f.pose, f.time, vec)
            ):
                f.keyframe_id = key.id
                key.time_end = max(key.time_end or key.time, f.time)
                folded.add(f.id)
                if key.status == "stored":
                    regrown[key.id] = key
            else:
                key, key_vec = f, vec
    write = [f for f in ready if f.id not in folded] + list(regrown.values())
    return write, folded, list(regrown.values()), Precomputed(by_caption, embedder.dim)


def _current_keyframe(
    session: Session, *, uav_id: str, round_no: int, until: float
) -> Frame | None:
    """The UAV's latest stored keyframe of ``round_no`` taken at or before ``until``."""
    return session.scalars(
        select(Frame)
        .join(Memory, Memory.frame_id == Frame.id)
        .where(
            Frame.uav_id == uav_id,
            Memory.round_id == round_no,
            Frame.status == "stored",
            Frame.time <= until,
        )
        .order_by(Frame.time.desc(), Frame.id.desc())
        .limit(1)
    ).first()
