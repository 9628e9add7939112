"""Table VII and Fig. 14 of the paper on the ``campus`` preset (§VI), in process.

``laqa bench --table VII`` runs :func:`run_table7`: per trial seed one campus scenario (three
panoramic UAVs), M0 one random UAV, a GAE exam of the other two (L_k = 5 from 10 % random
pilots), then Remember, SenCen, ComCen, FairCen and MemCen select before the flight and upload
over it (``benchmarks.town05.two_timescale``, the same two timescales as Table V), scored on the
scenario's presence and where questions. ``laqa bench --figure 14`` runs :func:`run_fig14`:
each UAV's memory as M0 in turn (marginal QoM and GAE-score matrices) and the one-upload
redundancy ablation with trajectory / semantic overlaps computed from the poses and captions.
Rules, hypotheses and seed blocks: ``benchmarks/prereg.md`` (Table VII and Fig. 14 section).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.campus_setup import (
    CampusConfig,
    Say,
    campus_trial,
    candidates_of,
    header_line,
    run_seeds,
)
from benchmarks.e2e import Env, score_memory
from benchmarks.stats import bootstrap_interval, holm, paired_greater
from benchmarks.town05 import two_timescale
from demo.evaluation import MethodResult

CAMPUS_METHODS = (
    ("Remember", "remember"),
    ("SenCen", "sencen"),
    ("ComCen", "comcen"),
    ("FairCen", "faircen"),
    ("MemCen", "pso"),
)
PAPER_TABLE7 = {  # accuracy, YES/NO, Where (%), sum QoM, uploads, sum rate (Mbit/s)
    "Remember": (45.25, 50.5, 40.0, 0.000, 0.00, None),
    "SenCen": (76.50, 83.5, 69.5, 0.640, 1.90, 36.53),
    "ComCen": (61.50, 71.0, 52.0, 0.320, 1.15, 36.68),
    "FairCen": (62.00, 72.5, 51.5, 0.310, 1.30, 36.63),
    "MemCen": (88.50, 98.0, 79.0, 0.990, 1.90, 25.65),
}
TABLE7_BLOCK = range(7200, 7220)
FIG14_BLOCK = range(7220, 7240)
TABLE7_ALL_BLOCK = range(7240, 7260)  # --campus-candidates all (prereg.md, addendum)
MIN_TRIALS_H7 = 7  # 4 one-sided tests under Holm: 4 · 2⁻ⁿ < 0.05 needs n ≥ 7
MARGIN_POINTS = 12.0


# ------------------------------------------------------------------------------------------
# Table VII
# ------------------------------------------------------------------------------------------


def table7_trial(env: Env, seed: int, config: CampusConfig, say: Say) -> dict[str, Any]:
    """One Table VII trial: every method's decision, uploads and QA on the same exam."""
    with campus_trial(env, seed, config, say=say) as trial:
        cand = candidates_of(trial, config.candidates)
        details: list[dict[str, Any]] = []
        t0 = time.perf_counter()
        rows = two_timescale(cand, methods=CAMPUS_METHODS, with_qa=False, details=details)
        trial.timings_s["methods"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for r in rows:
            score_memory(trial, r)
        trial.timings_s["qa"] = time.perf_counter() - t0
        return {
            "seed": seed,
            "m0": list(trial.m0),
            "qoms": dict(trial.qoms),
            "scores": dict(trial.scores),
            "rows": [r.as_dict() for r in rows],
            "details": details,
            "timings_s": dict(trial.timings_s),
        }


def run_table7(out_dir: Path, config: CampusConfig, *, say: Say = print) -> dict[str, Any]:
    """Table VII over ``config.seeds`` trials; writes ``table7.md`` and ``table7.json``."""

    def progress(seed: int, trial: dict[str, Any], seconds: float) -> str:
        accs = ", ".join(f"{r['name']} {100 * (r['qa_accuracy'] or 0):.0f}%" for r in trial["rows"])
        return f"campus seed {seed} ({seconds:.0f} s, load {os.getloadavg()[0]:.1f}): {accs}"

    return run_seeds(out_dir, config, table7_trial, _write_table7, progress, say)


def _time_line(trials: Sequence[dict[str, Any]], timings: dict[str, float]) -> list[str]:
    """Where the run's time went: stack start, embedding, and each trial phase summed."""
    phases: dict[str, float] = {}
    for t in trials:
        for k, v in t.get("timings_s", {}).items():
            phases[k] = phases.get(k, 0.0) + float(v)
    if not phases:
        return []
    parts = [f"stack start {timings['stack_start_s']:.0f} s"] if "stack_start_s" in timings else []
    parts += [f"{k} {v:.0f} s" for k, v in phases.items()]
    if "embedding_s" in timings:
        parts.append(
            f"of which caption embedding {timings['embedding_s']:.0f} s "
            f"({timings['captions_embedded']:.0f} distinct of "
            f"{timings['caption_lookups']:.0f} texts)"
        )
    return ["Time (all trials): " + ", ".join(parts) + ".", ""]


def _rows(trials: Sequence[dict[str, Any]]) -> list[list[MethodResult]]:
    return [[MethodResult(**r) for r in t["rows"]] for t in trials]


def h7_tests(runs: list[list[MethodResult]]) -> dict[str, dict[str, float]]:
    """H7: MemCen > each baseline on QA accuracy, one-sided Wilcoxon, Holm over the 4."""
    names = [m.name for m in runs[0]]
    mc = names.index("MemCen")
    raw = {
        n: paired_greater([r[mc].qa_accuracy for r in runs], [r[i].qa_accuracy for r in runs])
        for i, n in enumerate(names)
        if i != mc
    }
    adj = holm(raw)
    return {n: {"p": raw[n], "p_holm": adj[n]} for n in raw}


def table7_md(
    trials: Sequence[dict[str, Any]], config: CampusConfig, timings: dict[str, float]
) -> str:
    """Table VII as Markdown: every cell mean [95 % bootstrap interval], n, the paper beside."""
    runs = _rows(trials)
    extra = [f"perception {config.perception}", f"candidates {config.candidates}"]
    head = [
        "# Table VII (campus, paper §VI)",
        "",
        header_line(config, timings, "laqa bench --table VII", extra,
                    seeds_note=f" (n fixed before the run: {config.seeds})"),
        "",
    ]  # fmt: skip
    head += _time_line(trials, timings)
    if not runs:
        return "\n".join(head + ["(no trial finished)"])
    n = len(runs)
    lines = head + [
        f"n = {n} trials. Cells: mean [95 % percentile bootstrap interval over trials]; "
        "paper's value in parentheses. Where: within 50 m.",
        "",
        "| method | QA accuracy | YES/NO | Where | sum QoM | uploads | sum rate (Mbit/s) | "
        "p: MemCen > row (raw / Holm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    tests = h7_tests(runs) if n >= 2 else {}
    for i, m in enumerate(runs[0]):
        pap = PAPER_TABLE7.get(m.name, (None,) * 6)
        col = [r[i] for r in runs]
        acc = bootstrap_interval([c.qa_accuracy for c in col])
        yn = bootstrap_interval([c.per_type.get("yes_no") for c in col])
        wh = bootstrap_interval([c.per_type.get("where") for c in col])
        qom = bootstrap_interval([c.sum_qom for c in col])
        up = bootstrap_interval([float(len(c.selected)) for c in col])
        rate = bootstrap_interval([c.sum_rate_bps / 1e6 for c in col])
        t = tests.get(m.name)
        p = "(reference)" if m.name == "MemCen" else (
            "–" if t is None else f"{t['p']:.3g} / {t['p_holm']:.3g}"
        )  # fmt: skip
        lines.append(
            f"| {m.name} | {acc.pct()} ({pap[0]} %) | {yn.pct()} ({pap[1]} %) | "
            f"{wh.pct()} ({pap[2]} %) | {qom.num('{:.3f}')} ({pap[3]}) | "
            f"{up.num('{:.2f}')} ({pap[4]}) | {rate.num('{:.2f}')} ({pap[5] or '–'}) | {p} |"
        )
    lines += ["", *_verdict(runs, tests)]
    return "\n".join(lines)


def _verdict(runs: list[list[MethodResult]], tests: dict[str, dict[str, float]]) -> list[str]:
    """MemCen's rank and margin over the best baseline (paired interval), H7's status."""
    names = [m.name for m in runs[0]]
    means = {
        nm: float(np.mean([r[i].qa_accuracy or 0 for r in runs])) for i, nm in enumerate(names)
    }
    order = sorted(means, key=lambda k: -means[k])
    best = max((k for k in names if k != "MemCen"), key=lambda k: means[k])
    mc, bi = names.index("MemCen"), names.index(best)
    diff = bootstrap_interval(
        [100 * ((r[mc].qa_accuracy or 0) - (r[bi].qa_accuracy or 0)) for r in runs]
    )
    status = "met" if diff.mean >= MARGIN_POINTS else "not met"
    if diff.n and diff.low >= MARGIN_POINTS:
        status = "confirmed"
    n = len(runs)
    h7 = (
        f"descriptive only (n = {n} < {MIN_TRIALS_H7}: no p survives Holm over 4)"
        if n < MIN_TRIALS_H7
        else ("rejected for all 4" if all(t["p_holm"] < 0.05 for t in tests.values())
              else "not rejected for every baseline")
    )  # fmt: skip
    return [
        f"- Rank by mean accuracy: {' > '.join(order)}; MemCen is #{order.index('MemCen') + 1}.",
        f"- Margin over the best baseline ({best}): {diff.num('{:.1f}')} points (paired, n = "
        f"{diff.n}); the paper's ≥ {MARGIN_POINTS:.0f}-point claim: {status}.",
        f"- H7 (MemCen > each baseline, Holm over 4): {h7}.",
    ]


def _write_table7(
    out_dir: Path, trials: list[dict[str, Any]], config: CampusConfig, timings: dict[str, float]
) -> dict[str, Any]:
    md = table7_md(trials, config, timings)
    (out_dir / "table7.md").write_text(md + "\n")
    raw = {"config": config.__dict__, "timings": timings, "trials": trials}
    (out_dir / "table7.json").write_text(json.dumps(raw, indent=1, default=str))
    files = {"table7_md": str(out_dir / "table7.md"), "table7_json": str(out_dir / "table7.json")}
    return {"markdown": md, "files": files, "timings_s": timings}
