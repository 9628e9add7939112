"""Why MemCen is not first on Table III: GAE's estimate, the allocation, or the answering.

``python -m benchmarks.town04_diag --seeds 300-305 [--json F]``: Table III's trial (K = 10,
M0 = 5 random UAVs, L_k = 10 questions from 10 random pilots) on development seeds, and per
trial the three places a loss can come from (ground truth, for this report only; no method
reads it):

- **GAE's estimate**: Spearman(QoM, Δ_k) over the candidates outside M0, Δ_k = acc(M0 ∪ {k})
  − acc(M0) through the same QA pipeline;
- **the allocation**: MemCen's solver on the true values (QoM := max(Δ_k, 0)), and the best
  set of the candidates outside M0 among those tried (M0 alone, each single candidate, every
  rule's set);
- **retrieval / answering**: the accuracy of every UAV uploaded against the best subset (more
  memory that answers worse means the answering path is hurt by what uploads add).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmarks.diagnose import _spearman, report_trial
from benchmarks.e2e import Trial, allocation_request, evaluate_methods, gains_of
from demo.evaluation import METHODS, method_result

NO_FILL = "MemCen (no fill)"
L_K = 10  # Table III: L_k = 10 questions per UAV


def memcen_variant(trial: Trial, name: str, *, fill: bool = True) -> Any:
    """MemCen's PSO on ``trial``'s QoMs; ``fill=False``: only UAVs whose η·QoM is positive."""
    from benchmarks.e2e import score_memory
    from services.allocation.service import allocate
    from services.config import get_settings

    c = trial.comm
    g = gains_of(trial.h, c.receiver, c.noise_power_w)
    req = allocation_request(trial, solver="pso", gains=g).model_copy(
        update={"options": {"fill": fill}}
    )
    req = type(req).model_validate(req.model_dump())
    resp = allocate(req, get_settings())
    r = method_result(
        name, "pso", resp.model_dump(), ids=trial.ids, scores=trial.scores, qoms=trial.qoms
    )
    score_memory(trial, r)
    return r


def _request(trial: Trial) -> Any:
    c = trial.comm
    return allocation_request(
        trial, solver="pso", gains=gains_of(trial.h, c.receiver, c.noise_power_w)
    )


def decompose(trial: Trial) -> dict[str, Any]:
    """The per-trial account of the module docstring (JSON-friendly)."""
    m0 = list(trial.m0)
    cand = [u for u in trial.ids if u not in m0]
    base, _ = trial.ask(m0)
    delta = {u: trial.ask([*m0, u])[0] - base for u in cand}
    methods = evaluate_methods(trial, methods=METHODS)
    methods.append(memcen_variant(trial, NO_FILL, fill=False))
    asked = {u: len(trial.exam_records.get(u, [])) for u in trial.ids}
    per_asked = dataclasses.replace(  # Score_k over the L_k the exam was given, not generated
        trial, qoms={u: trial.scores[u] / L_K for u in trial.ids}
    )
    methods.append(memcen_variant(per_asked, "MemCen, Score/L_k"))
    methods.append(memcen_variant(per_asked, "MemCen, Score/L_k, no fill", fill=False))
    truth = dataclasses.replace(
        trial, qoms={u: (max(delta[u], 0.0) if u in delta else 0.0) for u in trial.ids}
    )
    oracle = [
        memcen_variant(truth, "MemCen on true values"),
        memcen_variant(truth, "MemCen on true, no fill", fill=False),
    ]
    subsets = [(base, [])] + [(delta[u] + base, [u]) for u in cand]
    for r in methods + oracle:  # every set some rule picked (the whole 2^5 is too slow here)
        sel = [u for u in cand if u in r.selected]
        subsets.append((trial.ask([*m0, *sel])[0], sel))
    best_acc = max(a for a, _ in subsets)
    best_sets = [s for a, s in subsets if a == best_acc]
    return {
        "seed": trial.seed,
        "m0": m0,
        "m0_accuracy": base,
        "ceiling": trial.ask(trial.ids)[0],
        "best_subset_accuracy": best_acc,
        "best_subsets": best_sets,
        "mean_subset_accuracy": float(np.mean([a for a, _ in subsets])),
        "subset_accuracy": {",".join(x): a for a, x in subsets},  # over the candidates
        "request": _request(trial).model_dump(mode="json"),
        "candidates": {
            u: {
                "qom": trial.qoms[u],
                "delta": delta[u],
                "score": trial.scores[u],
                "asked": asked[u],
            }
            for u in cand
        },
        "spearman_qom_delta": _spearman([trial.qoms[u] for u in cand], [delta[u] for u in cand]),
        "spearman_score_delta": _spearman(
            [trial.scores[u] for u in cand], [delta[u] for u in cand]
        ),
        "methods": {
            r.name: {
                "accuracy": r.qa_accuracy,
                "selected": [u for u in r.selected if u not in m0],
                "selected_m0": [u for u in r.selected if u in m0],
                "absent": r.absent_accuracy,
                "aggregation": r.aggregation_accuracy,
            }
            for r in methods + oracle
        },
    }


def summary(d: dict[str, Any]) -> list[str]:
    out = [
        f"seed {d['seed']}: M0 {d['m0']} acc {100 * d['m0_accuracy']:.0f} %, ceiling "
        f"{100 * d['ceiling']:.0f} %, best subset {100 * d['best_subset_accuracy']:.0f} % "
        f"{d['best_subsets'][:3]}, Spearman(QoM, Δ) {d['spearman_qom_delta']:.2f}, "
        f"Spearman(Score, Δ) {d['spearman_score_delta']:.2f}"
    ]
    for u, v in d["candidates"].items():
        out.append(
            f"  {u} qom {v['qom']:.2f} score {v['score']:.0f}/{v['asked']} "
            f"Δ {100 * v['delta']:+.0f}"
        )
    for name, m in d["methods"].items():
        out.append(
            f"  {name:<22} {100 * (m['accuracy'] or 0):5.1f} % new {m['selected']} "
            f"(M0 {len(m['selected_m0'])})"
        )
    return out


def _seeds(spec: str) -> list[int]:
    lo, _, hi = spec.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv: Sequence[str] | None = None) -> None:
    import argparse
    import os
    from pathlib import Path

    from benchmarks.e2e import Env, run_trial
    from benchmarks.stats import CONFIRM_SEEDS

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="300-305", help="LO-HI (development seeds)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    seeds = _seeds(a.seeds)
    if set(seeds) & set(CONFIRM_SEEDS) or any(7200 <= s < 7400 for s in seeds):
        raise SystemExit("development seeds only: not the blocks of benchmarks/prereg.md")
    env = Env.start()
    out = []
    try:
        for seed in seeds:
            trial = run_trial(
                env, preset="town04", seed=seed, m0_size=5, pilots_per_uav=10,
                pilot_sampling="random",
            )  # fmt: skip
            report_trial(trial, decompose, summary, out, a.json)
    finally:
        env.stop()


if __name__ == "__main__":
    main()
