"""How many independent views of M0 back a sighting (the exam's "known" standard).

A VLM errs alike on frames that look alike: a hallucinated "fallen tree" persists over the
consecutive frames of a flight segment, so neighbouring frames vouch for each other and the
agent's corroboration confirms it. Those frames are one view, not several. A sighting is
*independently supported* when M0 names the thing, at the same place, in frames of different
UAVs or of one UAV at least ``VIEW_GAP_S`` apart (another pass or a later stretch of the same
pass). The judge (:func:`services.gae.scoring.judge_exam`) then counts M0 as knowing a thing
only from sightings with ``MIN_VIEWS`` such views, so a persistent caption error in M0 no longer
makes the candidate's real discovery look known.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

VIEW_GAP_S = 5.0  # frames of one UAV closer in time than this look alike: one view
MIN_VIEWS = 2  # independent views that make a sighting knowledge
VIEW_K = 200  # frames naming the thing that one text search reads (all of M0's UAVs)
MAX_GROUNDS = 4  # distinct places checked per answer (the rest reuse the nearest count)


def count_views(sightings: Sequence[tuple[str, float]], gap_s: float = VIEW_GAP_S) -> int:
    """Independent views among ``(uav_id, time)`` sightings: per UAV, the most sightings that
    lie pairwise at least ``gap_s`` apart (greedy in time order), summed over UAVs."""
    by_uav: dict[str, list[float]] = {}
    for uav, t in sightings:
        by_uav.setdefault(uav, []).append(float(t))
    views = 0
    for times in by_uav.values():
        last = -math.inf
        for t in sorted(times):
            if t - last >= gap_s:
                views += 1
                last = t
    return views


def _xy_dist(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


def independent_views(retriever: Any, question: str, result: Any) -> dict[int, int]:
    """Views (:func:`count_views`) behind each supporting sighting of an agent answer.

    One text search for the asked thing (``VIEW_K`` frames, M0 at the exam's version only)
    finds the frames that strongly name it; those within the judge's radius of a sighting are
    its views. Empty when the question names no thing or the answer has no support.
    """
    from services.qa.agent_base import evidence_from_hit
    from services.qa.parser import parse_question
    from services.qa.reader import mentioning
    from services.qa.scoring import WHERE_RADIUS_M

    ids = set(getattr(result, "supporting_ids", None) or [])
    support = [ev for ev in getattr(result, "evidence", None) or [] if ev.memory_id in ids]
    parsed = parse_question(question)
    if not support or parsed.entity is None:
        return {}
    hits = retriever.search_text(parsed.target_text, k=VIEW_K)
    named, grade = mentioning(parsed, [evidence_from_hit(h) for h in hits])
    named = named if grade == "strong" else []
    out: dict[int, int] = {}
    grounds: list[tuple[Any, int]] = []
    for ev in support:
        done = [n for g, n in grounds if _xy_dist(g.pose, ev.pose) <= WHERE_RADIUS_M]
        if done or len(grounds) >= MAX_GROUNDS:
            out[ev.memory_id] = max(done) if done else 1
            continue
        near = [(o.uav_id, o.time) for o in named if _xy_dist(o.pose, ev.pose) <= WHERE_RADIUS_M]
        n = count_views([*near, (ev.uav_id, ev.time)])
        grounds.append((ev, n))
        out[ev.memory_id] = n
    return out
