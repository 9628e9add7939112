"""Why a method wins or loses on a trial: GAE QoM against the true marginal value of each UAV.

``diagnose(trial)`` answers the questions one asks when MemCen is not above a baseline: which
UAVs carry objects M0 has never seen (ground truth, for the report only — no solver reads
it), what each UAV adds to M0's QA accuracy when uploaded alone, what GAE said about it (per
exam question type), how PSO compares with the exact optimum on the same weights, the
accuracy ceiling (every UAV uploaded), and per question which methods got it right.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

from benchmarks.e2e import Trial, evaluate_methods
from demo.evaluation import METHODS


def _spearman(a: Sequence[float], b: Sequence[float]) -> float:
    from scipy.stats import spearmanr

    if len(set(a)) < 2 or len(set(b)) < 2:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def diagnose(
    trial: Trial, *, methods: Sequence[tuple[str, str]] = (*METHODS, ("Exact", "exact"))
) -> dict[str, Any]:
    """A JSON-friendly account of one trial (see the module docstring)."""
    sc = trial.scenario
    m0 = set(trial.m0)
    ids = trial.ids
    base_acc, _ = trial.ask(list(m0))
    ceiling, _ = trial.ask(ids)
    uavs = []
    for u in ids:
        new_objects = [o.label for o in sc.objects if u in o.seen_by and not (set(o.seen_by) & m0)]
        acc, _ = trial.ask([*m0, u])
        recs = trial.exam_records.get(u, [])
        by_type: dict[str, list[int]] = {}
        for r in recs:
            asked_failed = by_type.setdefault(r["qtype"], [0, 0])
            asked_failed[0] += 1
            asked_failed[1] += int(not r["correct"])
        uavs.append(
            {
                "uav_id": u,
                "in_m0": u in m0,
                "new_objects": new_objects,
                "marginal_acc": acc - base_acc,
                "qom": trial.qoms[u],
                "score": trial.scores[u],
                "eta": trial.eta[u],
                "exam_asked_failed_by_type": by_type,
                "failed_questions": [r["question"] for r in recs if not r["correct"]],
            }
        )
    results = evaluate_methods(trial, methods=methods)
    qs = trial.questions
    per_question = []
    for i, q in enumerate(qs):
        row = {"question": q["question"], "type": q["type"]}
        for r in results:
            row[r.name] = trial.verdicts(list(m0) + r.selected)[i] if trial.verdicts else None
        row["ceiling"] = trial.verdicts(ids)[i] if trial.verdicts else None
        per_question.append(row)
    truth = dataclasses.replace(
        trial, qoms={u["uav_id"]: max(u["marginal_acc"], 0.0) for u in uavs}
    )
    oracle = evaluate_methods(truth, methods=(("Oracle (exact on true marginal)", "exact"),))
    return {
        "preset": trial.preset,
        "seed": trial.seed,
        "m0": sorted(m0),
        "remember_acc": base_acc,
        "ceiling_acc": ceiling,
        "spearman_qom_vs_marginal": _spearman(
            [u["qom"] for u in uavs], [u["marginal_acc"] for u in uavs]
        ),
        "uavs": uavs,
        "methods": [r.as_dict() for r in results + oracle],
        "per_question": per_question,
        "weights_pso_over_exact": _ratio(results, "MemCen", "Exact", trial),
    }


def _ratio(results: Sequence[Any], a: str, b: str, trial: Trial) -> float:
    w = {u: trial.eta[u] * trial.qoms[u] for u in trial.ids}
    by = {r.name: r for r in results}
    if a not in by or b not in by:
        return float("nan")
    wa = sum(w[u] for u in by[a].selected)
    wb = sum(w[u] for u in by[b].selected)
    return float(wa / wb) if wb > 0 else float("nan")


def summary_lines(d: dict[str, Any]) -> list[str]:
    """Human-readable lines of :func:`diagnose`'s result."""
    out = [
        f"{d['preset']} seed {d['seed']}: M0 {d['m0']}, Remember {100 * d['remember_acc']:.0f} %, "
        f"ceiling {100 * d['ceiling_acc']:.0f} %, Spearman(QoM, marginal) "
        f"{d['spearman_qom_vs_marginal']:.2f}, PSO/exact Σw {d['weights_pso_over_exact']:.3f}"
    ]
    for u in d["uavs"]:
        out.append(
            f"  {u['uav_id']} {'M0' if u['in_m0'] else '  '} qom {u['qom']:.2f} "
            f"marg {100 * u['marginal_acc']:+.0f} % new {u['new_objects']} "
            f"exam {u['exam_asked_failed_by_type']}"
        )
    for m in d["methods"]:
        out.append(f"  {m['name']:<34} {100 * (m['qa_accuracy'] or 0):5.1f} % {m['selected']}")
    names = [m["name"] for m in d["methods"] if m["name"] in d["per_question"][0]]
    for q in d["per_question"]:
        if len({q[n] for n in names}) > 1 or not q["ceiling"]:
            right = [n for n in names if q[n]]
            out.append(f"  [{q['type']}] {q['question']!r}: right {right}; ceiling {q['ceiling']}")
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m benchmarks.diagnose --seeds 0,1 [--preset town04] [--json F]
    [--pilot-sampling random --pilots-per-uav 10]`` (the pilots before issue #5)."""
    import argparse
    import os
    from pathlib import Path

    from benchmarks.e2e import Env, run_trial

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    ap = argparse.ArgumentParser(description="Per-UAV and per-question account of trials.")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--preset", default="town04", choices=("town04", "town05"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--pilot-sampling",
        default=None,
        choices=("random", "keyframe_pair"),
        help="default: the gae_pilot_sampling setting",
    )
    ap.add_argument("--pilot-ratio", type=float, default=None, help="default: gae_pilot_ratio")
    ap.add_argument("--pilots-per-uav", type=int, default=None, help="a count instead of ρ")
    a = ap.parse_args(argv)
    env = Env.start()
    out = []
    try:
        for seed in (int(s) for s in a.seeds.split(",")):
            kw: dict[str, Any] = {}
            if a.preset == "town05":  # Table V's trial: 3 random M0 UAVs, the rescue mission
                kw = {"m0_size": 3, "eta_prior": "rescue", "question_set": "rescue"}
            trial = run_trial(
                env,
                preset=a.preset,
                seed=seed,
                pilot_sampling=a.pilot_sampling,
                pilot_ratio=a.pilot_ratio,
                pilots_per_uav=a.pilots_per_uav,
                **kw,
            )
            report_trial(trial, diagnose, summary_lines, out, a.json)
    finally:
        env.stop()


def report_trial(
    trial: Trial,
    account: Callable[[Trial], dict[str, Any]],
    lines: Callable[[dict[str, Any]], list[str]],
    out: list[dict[str, Any]],
    json_path: Any,
) -> None:
    """Account for one trial, close it, print its lines, rewrite the JSON of ``out``."""
    import json

    try:
        d = account(trial)
    finally:
        trial.close()
    out.append(d)
    print("\n".join(lines(d)), flush=True)
    if json_path:
        json_path.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()

__all__ = ["diagnose", "summary_lines", "report_trial", "main"]
