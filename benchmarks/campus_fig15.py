"""Fig. 15 of the paper on the ``campus`` preset: how small may the pilot be?

Per trial seed one campus trial under Table VII's protocol (M0 = one random UAV, the other two
are the candidates, every frame ingested once), then further exams on the same memory
(``Trial.reexam``, a new pilot round each): the full-data reference (ρ = 100 %, every frame a
pilot), and for ρ ∈ {1, 2, 5, 10, 20} % ``DRAWS`` random draws, the caption-novelty key frames
(``keyframe``, the sampler of the Town04 study ``benchmarks/gae_pilot_ratio.py``) and the
on-board key-frame pairs (``keyframe_pair``, the fleet's sampler). Per exam: Spearman's ρ of the
candidates' QoM with the full-data QoM, and the downstream regret (best accuracy of M0 ∪ {k}
over the candidates minus that of the exam's pick, in points). A ratio is *reliable* when mean
Spearman ≥ 0.8 and mean regret ≤ 5 points (the paper's rule). Rules: ``benchmarks/prereg.md``
(Fig. 15 campus section); trials whose full-data QoM ties carry no order and are left out of
the Spearman mean (kept for regret), as pre-registered.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.campus_setup import (
    L_K,
    CampusConfig,
    Say,
    campus_trial,
    candidates_of,
    header_line,
    run_seeds,
)
from benchmarks.e2e import Env
from benchmarks.gae_pilot_ratio import REGRET_MAX_POINTS, SPEARMAN_MIN, spearman
from benchmarks.stats import bootstrap_interval

RATIOS = (0.01, 0.02, 0.05, 0.10, 0.20)
SAMPLINGS = ("random", "keyframe", "keyframe_pair")
DRAWS = 3  # random draws per ratio and trial (the key-frame samplers are deterministic)
FIG15_BLOCK = range(7260, 7280)


def _pick(cands: Sequence[str], qoms: dict[str, float]) -> str:
    """GAE's one-upload choice: the highest QoM (first candidate on ties)."""
    return max(cands, key=lambda u: (qoms[u], -list(cands).index(u)))


def fig15_seed(env: Env, seed: int, config: CampusConfig, say: Say) -> dict[str, Any]:
    """One trial: the full-data reference and every (sampling, ratio, draw) exam on it."""
    with campus_trial(env, seed, config, say=say) as trial:
        cands = candidates_of(trial).ids
        down = {u: trial.ask([*trial.m0, u])[0] for u in cands}
        best = max(down.values())
        full = trial.reexam(ratio=1.0, sampling="random")["qoms"]
        ref = [full[u] for u in cands]
        exams = []
        for rho in RATIOS:
            for sampling in SAMPLINGS:
                for draw in range(DRAWS if sampling == "random" else 1):
                    q = trial.reexam(ratio=rho, sampling=sampling)["qoms"]
                    pick = _pick(cands, q)
                    exams.append(
                        {
                            "sampling": sampling,
                            "ratio": rho,
                            "draw": draw,
                            "qoms": {u: q[u] for u in cands},
                            "spearman": spearman([q[u] for u in cands], ref),
                            "pick": pick,
                            "regret_points": 100.0 * (best - down[pick]),
                        }
                    )
            say(f"campus fig15 seed {seed}: ρ = {rho:.0%} done")
        return {
            "seed": seed,
            "m0": list(trial.m0),
            "candidates": cands,
            "downstream": down,
            "full_qoms": {u: full[u] for u in cands},
            "reference_ties": len(set(ref)) < 2,
            "full_pick_regret_points": 100.0 * (best - down[_pick(cands, full)]),
            "exams": exams,
            "timings_s": dict(trial.timings_s),
        }


def summarise(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (sampling, ratio): mean Spearman and regret with 95 % intervals, n, reliability."""
    out = []
    for sampling in SAMPLINGS:
        for rho in RATIOS:
            sel = [(r, e) for r in runs for e in r["exams"]
                   if e["sampling"] == sampling and e["ratio"] == rho]  # fmt: skip
            sp = bootstrap_interval([e["spearman"] for r, e in sel if not r["reference_ties"]])
            rg = bootstrap_interval([e["regret_points"] for _, e in sel])
            ok = bool(sp.n and rg.n and sp.mean >= SPEARMAN_MIN and rg.mean <= REGRET_MAX_POINTS)
            out.append({"sampling": sampling, "ratio": rho, "spearman": sp, "regret": rg,
                        "reliable": ok})  # fmt: skip
    return out


def fig15_md(
    runs: Sequence[dict[str, Any]], config: CampusConfig, timings: dict[str, float]
) -> str:
    """The ratio table (mean [interval], n), the smallest reliable ratio of each sampler."""
    rows = summarise(runs) if runs else []
    tied = sum(r["reference_ties"] for r in runs)
    lines = [
        "# Fig. 15 (campus, paper §VI): pilot ratio",
        "",
        header_line(
            config,
            timings,
            "laqa bench --figure 15",
            [f"L_k = {L_K}", f"{DRAWS} random draws per ratio and trial"],
        )
        + f" n = {len(runs)} trials ({tied} with a tied full-data reference, left out of "
        "Spearman). Reliable: mean "
        f"Spearman ≥ {SPEARMAN_MIN} and mean regret ≤ {REGRET_MAX_POINTS:.0f} points.",
        "",
    ]
    if not runs:
        return "\n".join(lines)
    full = bootstrap_interval([r["full_pick_regret_points"] for r in runs])
    lines += [
        f"Full-data pick's own regret: {full.num('{:.1f}')} points (n = {full.n}).",
        "",
        "| sampling | ρ | Spearman | n | regret (points) | n | reliable |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sp, rg = r["spearman"], r["regret"]
        lines.append(
            f"| {r['sampling']} | {r['ratio']:.0%} | {sp.num('{:.2f}')} | {sp.n} | "
            f"{rg.num('{:.1f}')} | {rg.n} | {'yes' if r['reliable'] else 'no'} |"
        )
    lines.append("")
    for s in SAMPLINGS:
        ok = [r["ratio"] for r in rows if r["sampling"] == s and r["reliable"]]
        lines.append(f"- Smallest reliable ratio ({s}): {f'{min(ok):.0%}' if ok else 'none'}.")
    return "\n".join(lines)


def _plot(rows: Sequence[dict[str, Any]], n: int, path: Path) -> None:
    """Spearman and regret against ρ, one line per sampler, 95 % intervals as whiskers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (s, marker) in enumerate(zip(SAMPLINGS, "osD", strict=True)):
        sel = [r for r in rows if r["sampling"] == s]
        xs = np.array([100 * r["ratio"] for r in sel]) * (1 + 0.04 * (k - 1))  # dodge
        for a, key in ((ax[0], "spearman"), (ax[1], "regret")):
            iv = [r[key] for r in sel]
            m = np.array([i.mean for i in iv])
            err = np.array([[i.mean - i.low for i in iv], [i.high - i.mean for i in iv]])
            a.errorbar(xs, m, yerr=err, marker=marker, capsize=3, label=f"{s} (n/point {iv[0].n})")
    ax[0].axhline(SPEARMAN_MIN, ls="--", c="grey")
    ax[1].axhline(REGRET_MAX_POINTS, ls="--", c="grey")
    ax[0].set(xscale="log", xlabel="pilot ratio ρ (%)", ylabel="Spearman vs full-data QoM")
    ax[1].set(xscale="log", xlabel="pilot ratio ρ (%)", ylabel="downstream regret (points)")
    for a, key in ((ax[0], "spearman"), (ax[1], "regret")):
        # fixed limits: a panel with no finite point (every trial tied) has no data range
        a.set_xlim(80 * min(RATIOS), 125 * max(RATIOS))
        if not any(np.isfinite(r[key].mean) for r in rows):
            a.text(0.5, 0.5, "undefined: every trial's full-data\nreference is tied",
                   transform=a.transAxes, ha="center", va="center")  # fmt: skip
        a.legend(fontsize=8)
    fig.suptitle(f"Fig. 15 on the campus: n = {n} trials, mean and 95 % bootstrap interval")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _write(
    out_dir: Path, runs: list[dict[str, Any]], config: CampusConfig, timings: dict[str, float]
) -> dict[str, Any]:
    md = fig15_md(runs, config, timings)
    files = {k: str(out_dir / f"fig15.{k}") for k in ("md", "json", "png")}
    Path(files["md"]).write_text(md + "\n")
    raw = {"config": config.__dict__, "timings": timings, "runs": runs}
    Path(files["json"]).write_text(json.dumps(raw, indent=1, default=str))
    if runs:
        _plot(summarise(runs), len(runs), Path(files["png"]))
    return {"markdown": md, "files": files, "timings_s": timings}


def run_fig15(out_dir: Path, config: CampusConfig, *, say: Say = print) -> dict[str, Any]:
    """Fig. 15 over ``config.seeds`` trials; writes ``fig15.md`` / ``.json`` / ``.png``."""
    return run_seeds(
        out_dir, config, fig15_seed, _write, lambda seed, _r, _s: f"fig15 seed {seed} done", say
    )
