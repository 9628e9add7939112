"""Key-frame vs random pilots without an exam: which things each pilot's exam would ask about.

``python -m benchmarks.keyframe_diag PRESET SEED FRAMES L_K`` (e.g. ``town04 0 1050 10``): per
candidate, the distinct things of the full-data facts, and for ρ ∈ {2, 5, 20} % of each sampler
the share of its first L_k asked things that the full-data exam asks too, the share absent from
the UAV's clean (error-free) captions, and their mean mentions. Prints JSON (means over the
candidates); used for the key-frame question in ``docs/reproducing-the-paper.md``.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np

RATIOS = (0.02, 0.05, 0.20)


def diagnose(preset: str, seed: int, frames: int, l_k: int) -> dict[str, Any]:
    """Means over the candidates of the measures in the module docstring."""
    from services.config import get_settings
    from services.embedding import get_embedder
    from services.gae.examiner import extract_facts
    from services.gae.pilots import (
        CandidateFrame,
        sample_keyframe_pairs,
        sample_keyframes,
        sample_random,
    )
    from services.gae.sightings import things_in
    from services.qa.lexicon import default_lexicon
    from simulator.generate import generate_scenario

    kw: dict[str, Any] = {"seed": seed, "frames_per_uav": frames}
    if preset == "campus":
        kw["n_uavs"] = 3
    vlm = generate_scenario(preset, perception="vlm", **kw)
    clean = generate_scenario(preset, perception="clean", **kw)
    lex = default_lexicon()
    enc = get_embedder(get_settings().model_copy(update={"embedding_cache": "off"}))

    def things(c: str | None) -> set[tuple[str, str | None]]:
        return {(m.entity.label, m.colour) for m in things_in(c or "", lex)}

    def asked(facts: list[Any]) -> list[tuple[str, str | None]]:
        return [(f.label, f.colour) for f in facts if not f.place][:l_k]

    m0 = set(vlm.manifest.initial_memory_uavs)
    out: dict[str, dict[str, Any]] = {}
    for u in vlm.uavs:
        if preset != "campus" and u.id in m0:
            continue
        fv, fc = vlm.frames_of(u.id), clean.frames_of(u.id)
        rows = [
            CandidateFrame(frame_id=i, uav_id=u.id, index=f.index, time=f.time,
                           pose=tuple(f.pose), caption=f.caption or "")  # type: ignore[arg-type]
            for i, f in enumerate(fv)
        ]  # fmt: skip
        truth = set().union(*[things(f.caption) for f in fc])
        full = extract_facts(rows)
        full_asked = set(asked(full))
        res: dict[str, Any] = {"things_full": sum(not f.place for f in full)}
        emb = enc.encode([r.caption for r in rows])
        for rho in RATIOS:
            for name, pick in (
                ("random", sample_random(rows, ratio=rho, seed=1)),
                ("keyframe", sample_keyframes(rows, emb, ratio=rho)),
                ("keyframe_pair", sample_keyframe_pairs(rows, ratio=rho, seed=1)),
            ):
                facts = extract_facts(pick)
                a = asked(facts)
                res[f"{name}@{rho:.0%}"] = {
                    "asked_same_as_full": len(set(a) & full_asked) / max(1, len(full_asked)),
                    "asked_false": sum(x not in truth for x in a) / max(1, len(a)),
                }
        out[u.id] = res
    first = next(iter(out.values()))
    agg: dict[str, Any] = {}
    for k, v0 in first.items():
        vals = [v[k] for v in out.values()]
        agg[k] = (
            {m: round(float(np.mean([x[m] for x in vals])), 3) for m in v0}
            if isinstance(v0, dict)
            else float(np.mean(vals))
        )
    return agg


if __name__ == "__main__":
    p, s, n, lk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    print(json.dumps({"preset": p, "seed": s, "L_k": lk, **diagnose(p, s, n, lk)}, indent=1))
