"""GAE's exam with and without the independent-views standard on Town05 (development seeds).

One Table V trial per seed (``benchmarks.tables._town05_trial``: VLM perception, 3 random M0
UAVs, rescue η, L_k = 10). Its exam records carry both verdicts of M0's sightings
(``support[].corroborated``: the standard before, ``support[].verified``: with
``MIN_VIEWS`` independent views, :mod:`services.gae.support`), so both QoMs come from the very
same answers; the rest of the trial is shared. Per seed:

- Spearman(QoM, Δ) over the candidates, Δ_k = acc(M0 ∪ {k}) − acc(M0) (ground truth through
  the same QA pipeline, for this report only; no method reads it), and the regret of the
  exam's top pick (best Δ − Δ of the highest-QoM UAV), both standards;
- every Table V method on the new QoM, and MemCen on the old one (same forecast channel):
  accuracy, needs-aggregation accuracy, and MemCen's gain over Remember there.

``python -m benchmarks.town05_gae_views --seeds 100-102`` (development seeds only: the
confirmatory blocks are refused). ``--captions`` only checks the standard on M0's captions
against the simulator's ground truth (no trial, ≈ 40 s a seed): the share of M0's mentions of
present objects, and of hallucinated ones, that have two independent views.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.stats import CONFIRM_SEEDS, bootstrap_interval


def rejudged(records: dict[str, list[dict[str, Any]]], key: str) -> dict[str, tuple[int, float]]:
    """(Score_k, QoM_k) per UAV with M0's sightings verified by ``support[key]``."""
    from services.gae.scoring import CORRECT_VERDICTS, judge_exam

    out = {}
    for u, recs in records.items():
        valid = [r for r in recs if not r.get("invalid")]
        failed = 0
        for r in valid:
            ans = r.get("answer") if r.get("answered") else None
            if ans is not None:
                sup = [
                    {**s, "verified": s.get(key, s.get("verified", True))}
                    for s in ans.get("support") or []
                ]
                ans = {**ans, "support": sup}
            failed += judge_exam(r["qtype"], r["expected"], ans) not in CORRECT_VERDICTS
        out[u] = (failed, failed / len(valid) if valid else 0.0)
    return out


def rank_quality(qom: dict[str, float], delta: dict[str, float]) -> tuple[float, float]:
    """Spearman(QoM, Δ) (0 when either side is constant) and the top pick's regret (points)."""
    from scipy.stats import spearmanr

    ids = list(delta)
    q = [qom[u] for u in ids]
    d = [delta[u] for u in ids]
    rho = 0.0 if len(set(q)) < 2 or len(set(d)) < 2 else float(spearmanr(q, d).statistic)
    pick = max(ids, key=lambda u: qom[u])
    return rho, 100.0 * (max(d) - delta[pick])


def one_seed(env: Any, seed: int) -> dict[str, Any]:
    from benchmarks.e2e import score_memory
    from benchmarks.tables import TOWN05_METHODS, _town05_trial
    from benchmarks.town05 import two_timescale
    from benchmarks.town05_diag import uav_values

    t0 = time.perf_counter()
    trial = _town05_trial(env, seed, fw_frames=2000, fw_cap=2000, progress=print)
    try:
        old = rejudged(trial.exam_records, "corroborated")
        diag = uav_values(trial)
        delta = {u: v["marginal"] for u, v in diag["uavs"].items() if u not in trial.m0}
        old_q = {u: old[u][1] for u in trial.ids}
        new_rows = two_timescale(trial, methods=TOWN05_METHODS)
        before = replace(trial, qoms=old_q, scores={u: float(old[u][0]) for u in trial.ids})
        old_rows = two_timescale(before, methods=[("MemCen", "pso")])
        for r in [*new_rows, *old_rows]:
            score_memory(trial, r)
    finally:
        trial.close()
    rows = {r.name: r for r in new_rows}
    rem = rows["Remember"].aggregation_accuracy or 0.0
    accs = {r.name: r.qa_accuracy for r in new_rows}
    return {
        "seed": seed,
        "m0": list(trial.m0),
        "delta": delta,
        "qom_old": old_q,
        "qom_new": dict(trial.qoms),
        "rank_old": rank_quality(old_q, delta),
        "rank_new": rank_quality(trial.qoms, delta),
        "accuracy": accs,
        "memcen_old": {
            "accuracy": old_rows[0].qa_accuracy,
            "aggregation": old_rows[0].aggregation_accuracy,
            "selected": old_rows[0].selected,
        },
        "memcen_new_selected": rows["MemCen"].selected,
        "gain_old": 100.0 * ((old_rows[0].aggregation_accuracy or 0.0) - rem),
        "gain_new": 100.0 * ((rows["MemCen"].aggregation_accuracy or 0.0) - rem),
        "memcen_rank_new": 1 + sum(a > accs["MemCen"] for n, a in accs.items() if n != "MemCen"),
        "seconds": time.perf_counter() - t0,
        "load_avg_1min": os.getloadavg()[0],
    }


def caption_views(seed: int) -> dict[str, Any]:
    """Per mention of a thing in M0's captions: does it have ``MIN_VIEWS`` independent views
    (M0's mentions of that name within the judge's radius)? Split by ground truth: a mention
    is *present* when its frame observes an object of that class, else a caption error
    (hallucination, or a confusion naming a look-alike). Ground truth, for this report only."""
    from collections import defaultdict

    from benchmarks.trial_steps import simulate_fleet
    from services.gae.sightings import PLACE_CATEGORY, things_in
    from services.gae.support import MIN_VIEWS, count_views
    from services.qa.lexicon import default_lexicon
    from services.qa.scoring import WHERE_RADIUS_M

    lex = default_lexicon()
    sc, frames, _, m0 = simulate_fleet(
        "town05", seed, n_uavs=10, frames_per_uav=None, platform_caps=None, m0_size=3,
        perception="vlm",
    )  # fmt: skip
    label = {o.id: o.label for o in sc.objects}
    seen: dict[tuple[str, int], set[str]] = defaultdict(set)
    for ob in sc.observations:
        if ob.visible or ob.occluded:
            seen[(ob.uav_id, ob.frame_index)].add(label[ob.object_id])
    by_name: dict[str, list[tuple[str, float, float, float, bool]]] = defaultdict(list)
    for u in m0:
        for f in frames[u]:
            for m in things_in(f.caption, lex):
                if m.entity.category == PLACE_CATEGORY:
                    continue
                name = f"{m.colour} {m.entity.label}" if m.colour else m.entity.label
                there = seen[(f.uav_id, f.index)]
                real = name in there or any(lab.endswith(" " + name) for lab in there)
                by_name[name].append((f.uav_id, f.time, f.pose[0], f.pose[1], real))
    tally = {True: [0, 0], False: [0, 0]}
    for rows in by_name.values():
        xy = np.array([(r[2], r[3]) for r in rows])
        for _, _, x, y, real in rows:
            near = np.hypot(xy[:, 0] - x, xy[:, 1] - y) <= WHERE_RADIUS_M
            views = count_views([(rows[j][0], rows[j][1]) for j in np.flatnonzero(near)])
            tally[real][0] += 1
            tally[real][1] += views >= MIN_VIEWS
    return {
        "seed": seed,
        "m0": m0,
        "present_mentions": tally[True][0],
        "present_kept": tally[True][1] / max(tally[True][0], 1),
        "error_mentions": tally[False][0],
        "error_kept": tally[False][1] / max(tally[False][0], 1),
    }


def summary_md(results: list[dict[str, Any]]) -> str:
    """Means with 95 % bootstrap intervals over the seeds, old vs new standard."""

    def iv(vals: list[float]) -> str:
        return bootstrap_interval(vals).num()

    n = len(results)
    lines = [
        f"# GAE with independent views, Town05 development seeds (n = {n})",
        "",
        "seeds: " + ", ".join(str(r["seed"]) for r in results),
        "",
        "| measure | before (corroborated) | now (≥ 2 independent views) |",
        "|---|---|---|",
    ]
    pairs = [
        (
            "Spearman(QoM, Δ)",
            [r["rank_old"][0] for r in results],
            [r["rank_new"][0] for r in results],
        ),
        (
            "top-pick regret (points)",
            [r["rank_old"][1] for r in results],
            [r["rank_new"][1] for r in results],
        ),
        (
            "MemCen accuracy",
            [r["memcen_old"]["accuracy"] for r in results],
            [r["accuracy"]["MemCen"] for r in results],
        ),
        (
            "MemCen − Remember, needs aggregation (points)",
            [r["gain_old"] for r in results],
            [r["gain_new"] for r in results],
        ),
        (
            "mean QoM of candidates",
            [float(np.mean([r["qom_old"][u] for u in r["delta"]])) for r in results],
            [float(np.mean([r["qom_new"][u] for u in r["delta"]])) for r in results],
        ),
    ]
    for name, a, b in pairs:
        lines.append(f"| {name} | {iv(a)} | {iv(b)} |")
    lines += [
        "",
        "| seed | " + " | ".join(results[0]["accuracy"]) + " | MemCen (before) |",
        "|---" * (len(results[0]["accuracy"]) + 2) + "|",
    ]
    for r in results:
        lines.append(
            f"| {r['seed']} | "
            + " | ".join(f"{100 * v:.1f}" for v in r["accuracy"].values())
            + f" | {100 * r['memcen_old']['accuracy']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    from benchmarks.e2e import Env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100-102", help="a-b, inclusive (development seeds)")
    ap.add_argument("--out", default="benchmarks/results/town05_gae_views")
    ap.add_argument("--captions", action="store_true", help="caption-level check only")
    args = ap.parse_args(argv)
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    if set(seeds) & set(CONFIRM_SEEDS):
        raise SystemExit("confirmatory seeds (benchmarks/prereg.md) are not for development")
    if args.captions:
        rows = [caption_views(seed) for seed in seeds]
        Path(args.out + "_captions.json").write_text(json.dumps(rows, indent=1))
        for key in ("present_kept", "error_kept"):
            print(key, bootstrap_interval([r[key] for r in rows]).pct(), flush=True)
        return
    env = Env.start()
    results: list[dict[str, Any]] = []
    try:
        for seed in seeds:
            results.append(one_seed(env, seed))
            out = Path(args.out)
            out.with_suffix(".json").write_text(json.dumps(results, indent=1, default=float))
            out.with_suffix(".md").write_text(summary_md(results))
            print(f"seed {seed} done: {results[-1]['seconds']:.0f} s", flush=True)
    finally:
        env.stop()


if __name__ == "__main__":
    main()
