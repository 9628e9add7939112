"""Pilot sampling (§III-A, step 1): which of a candidate's frames the UAV uploads for the exam.

Random sampling is the low-complexity fallback; key-frame sampling walks the flight and keeps the
frames whose caption embedding is most novel with respect to what is already kept, so a short
sparse event (a burning car seen in three frames of a thousand) is not missed. Both are
deterministic for a given input (random: for a given seed). The pilot payload
``S̃_k = Σ_{i ∈ Ĩ_k} V_{i,k}`` feeds ``T_Pilot`` (eq. pilot-overhead).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.errors import InvalidInput

SAMPLINGS = ("random", "keyframe")


@dataclass(frozen=True)
class CandidateFrame:
    """One frame of a candidate memory D_k as the examiner may see it (no ground truth)."""

    frame_id: int
    uav_id: str
    index: int
    time: float
    pose: tuple[float, float, float, float, float, float]
    caption: str
    payload_bits: int = 0


def pilot_count(n_frames: int, *, ratio: float | None = None, count: int | None = None) -> int:
    """|D̃_k| for ratio ρ_k (at least one frame) or an explicit count, capped at ``n_frames``."""
    if n_frames <= 0:
        return 0
    if count is not None:
        if count < 1:
            raise InvalidInput("pilot_count must be >= 1", details={"field": "pilot_count"})
        return min(count, n_frames)
    rho = 0.1 if ratio is None else ratio
    if not (math.isfinite(rho) and 0.0 < rho <= 1.0):
        raise InvalidInput(
            f"pilot_ratio must be in (0, 1], got {rho}", details={"field": "pilot_ratio"}
        )
    return max(1, min(n_frames, round(rho * n_frames)))


def sample_random(
    frames: Sequence[CandidateFrame],
    *,
    ratio: float | None = None,
    count: int | None = None,
    seed: int = 0,
) -> list[CandidateFrame]:
    """A uniform sample without replacement, returned in flight order."""
    n = pilot_count(len(frames), ratio=ratio, count=count)
    ordered = sorted(frames, key=lambda f: (f.index, f.frame_id))
    rng = np.random.default_rng(seed)
    picks = np.sort(rng.choice(len(ordered), size=n, replace=False)) if n else []
    return [ordered[int(i)] for i in picks]


def sample_keyframes(
    frames: Sequence[CandidateFrame],
    embeddings: np.ndarray,
    *,
    ratio: float | None = None,
    count: int | None = None,
) -> list[CandidateFrame]:
    """Greedy novelty sampling along the flight.

    Parameters
    ----------
    frames : sequence of CandidateFrame, length n, any order.
    embeddings : float array, shape (n, d), rows aligned with ``frames``, unit norm.

    The first frame of the flight is kept; each further pick maximises the cosine distance to its
    nearest already-kept frame (ties: the larger scene change to the previous frame, then the
    earlier index), so repeated views of one scene are kept once.
    """
    emb = np.asarray(embeddings, dtype=np.float64)
    if emb.ndim != 2 or emb.shape[0] != len(frames):
        raise InvalidInput(
            f"embeddings must have shape ({len(frames)}, d), got {emb.shape}",
            details={"field": "embeddings"},
        )
    n = pilot_count(len(frames), ratio=ratio, count=count)
    if n == 0:
        return []
    order = sorted(range(len(frames)), key=lambda i: (frames[i].index, frames[i].frame_id))
    emb = emb[order]
    norms = np.linalg.norm(emb, axis=1, keepdims=True)
    emb = emb / np.where(norms > 0, norms, 1.0)
    change = np.zeros(len(order))
    if len(order) > 1:
        change[1:] = 1.0 - np.sum(emb[1:] * emb[:-1], axis=1)
    chosen = [0]
    min_dist = 1.0 - emb @ emb[0]
    min_dist[0] = -np.inf
    while len(chosen) < n:
        # lexsort: last key is primary. Maximise novelty, then scene change; earliest index wins.
        keys = (np.arange(len(order)), -np.round(change, 9), -np.round(min_dist, 9))
        best = int(np.lexsort(keys)[0])
        chosen.append(best)
        min_dist = np.minimum(min_dist, 1.0 - emb @ emb[best])
        min_dist[chosen] = -np.inf
    return [frames[order[i]] for i in sorted(chosen)]


def sample_pilots(
    frames: Sequence[CandidateFrame],
    *,
    sampling: str = "random",
    ratio: float | None = None,
    count: int | None = None,
    seed: int = 0,
    embeddings: np.ndarray | None = None,
) -> list[CandidateFrame]:
    if sampling == "random":
        return sample_random(frames, ratio=ratio, count=count, seed=seed)
    if sampling == "keyframe":
        if embeddings is None:
            raise InvalidInput("keyframe sampling needs caption embeddings")
        return sample_keyframes(frames, embeddings, ratio=ratio, count=count)
    raise InvalidInput(
        f"sampling must be one of {SAMPLINGS}, got {sampling!r}", details={"field": "sampling"}
    )


def pilot_payload_bits(pilots: Sequence[CandidateFrame]) -> int:
    """S̃_k in bits."""
    return int(sum(max(0, int(p.payload_bits or 0)) for p in pilots))


def pilot_set_hash(pilots: Sequence[CandidateFrame]) -> str:
    """A content hash of a pilot set: the same frames with the same captions hash the same."""
    rows = sorted(
        (p.uav_id, p.index, p.frame_id, p.caption, [round(v, 3) for v in p.pose], p.time)
        for p in pilots
    )
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()
