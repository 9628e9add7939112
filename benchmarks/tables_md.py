"""The Markdown sections and the JSON record that :func:`benchmarks.tables.write` writes.

One function per section of ``e2e_tables.md``: each returns its lines (none when its table
did not run) and adds the PNG it draws to ``files``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from benchmarks.figures import pareto, plot_methods, plot_receivers
from benchmarks.report import method_table, scene_rows, verdict
from benchmarks.stats import bootstrap_interval
from benchmarks.town05 import NO_PLAN
from benchmarks.town05_diag import table5_diagnosis
from demo.evaluation import PAPER_TOWN04, PAPER_TOWN05, mean_std

if TYPE_CHECKING:
    from benchmarks.tables import Collected, Config


def _pct(values: Sequence[float | None]) -> str:
    """An accuracy column: mean [95 % bootstrap interval] (n)."""
    iv = bootstrap_interval(values)
    return f"{iv.pct()} (n = {iv.n})"


def _ms(values: Sequence[float], fmt: str = "{:.2f}") -> str:
    m, s = mean_std(values)
    return f"{fmt.format(m)} ± {fmt.format(s)}"


def _ceiling_line(values: Sequence[float]) -> str:
    """The accuracy with every UAV's memory (not a feasible decision): what QA itself allows."""
    if not values:
        return ""
    return (
        f"Every UAV uploaded (QA ceiling of this pipeline, not a feasible decision): {_pct(values)}"
    )


def _scene_rows(c: Collected, names: Sequence[str]) -> list[str]:
    """Table V's memories scored on the scene-wide questions (robustness to the question set)."""
    rows = [d for d in c.table5_details if d and all("scene_accuracy" in r for r in d)]
    if not rows:
        return []
    out = [
        "The same completed sets scored on the scenario's scene-wide questions (every object "
        "a UAV saw, most of them in the urban core that the rescue prior weights least):",
        "",
    ]
    out += scene_rows(rows, names)
    if c.ceiling5_scene:
        out += ["", "Every UAV uploaded, scene-wide questions: " + _pct(c.ceiling5_scene)]
    return [*out, ""]


def _town04_done(c: Collected) -> int:
    """Town04 trials finished: Table III's, or Fig. 8's / Fig. 10's when III is not run."""
    return max(len(c.table3), len(c.region), len(c.receivers))


def header_md(c: Collected, config: Config) -> list[str]:
    """The title and the run's provenance: command, seeds done, commit, wall time, load."""
    md = [
        "# LAQA end-to-end benchmark",
        "",
        (f"Command: `{config.command}`. " if config.command else "")
        + "Seeds completed: Town04 "
        + (
            f"{_town04_done(c)} of {config.seeds}"
            if {"III", "8", "10"} & set(config.tables)
            else "not run"
        )
        + ", Town05 "
        + (
            f"{len(c.table5)} of "
            f"{config.seeds if config.town05_seeds is None else config.town05_seeds}"
            if {"V", "VI"} & set(config.tables)
            else "not run"
        )
        + f", "
        f"quick: {config.quick}; perception: {config.perception}; git commit "
        f"{config.git_commit or 'unknown'}; confirmatory (prereg.md): {config.confirm}; wall "
        f"time {c.timings.get('total', 0):.0f} s (town04 {c.timings.get('town04', 0):.0f} s, "
        f"town05 {c.timings.get('town05', 0):.0f} s) on {os.cpu_count()} cores, 1-min load "
        f"average {c.timings.get('load_avg_1min_start', 0):.1f} at start, "
        f"{c.timings.get('load_avg_1min_end', 0):.1f} at end. Method tables: mean [95 % "
        "bootstrap interval] over trials; other sections mean ± std over seeds.",
        "",
    ]
    return md


def table3_md(
    c: Collected, config: Config, tests: dict[str, Any], out_dir: Path, files: dict[str, str]
) -> list[str]:
    """Table III: Town04's method table, verdict, QA ceiling and PNG."""
    if not c.table3:
        return []
    md: list[str] = []
    md += [
        "## Table III — Town04, K = 10, P_sum = 300 mW",
        "",
        "Protocol (paper §V-A/C, `benchmarks/prereg.md`): M0 = 5 random UAVs per trial, "
        "L_k = 10 exam questions from 10 random pilot images per UAV, every method on the "
        f"same exam and channel; captions: `{config.perception}` perception.",
        "",
        method_table(c.table3, paper=PAPER_TOWN04, tests=tests.get("III")),
        "",
        verdict(c.table3, target_pct=PAPER_TOWN04["MemCen"], tests=tests.get("III")),
        "",
        _ceiling_line(c.ceiling3),
        "",
    ]
    files["table3_png"] = str(
        plot_methods(c.table3, "Town04 QA accuracy", out_dir / "table3_town04.png")
    )
    return md


def region_md(c: Collected, mus: Sequence[float]) -> list[str]:
    """Fig. 8(a): the μ table, the boundary vertices and the Pareto points per seed."""
    if not c.region:
        return []
    md: list[str] = []
    md += [
        "## Fig. 8(a) — accuracy–rate region of problem Q over μ (Town04, P_sum = 300 mW)",
        "",
        "Q maximises μΨ̄ + (1 − μ)R̄, a weighted sum, so every μ lands on a vertex of the "
        "convex hull of the candidate operating points; the old 11-value μ grid showed two "
        "of them (ComCen's point for μ ≤ 0.4, MemCen's for μ ≥ 0.5). Now the whole candidate "
        "family gets a QA accuracy (grey dots in the PNG: the region), the boundary is read "
        "off a 1001-value μ grid (each distinct vertex with the μ-interval it wins), and the "
        "table uses 21 μ values. Channel, budget and exam are Table III's (the paper's "
        "Fig. 8(a) is the same ten-UAV Town04 scenario). How many vertices there are is "
        "set by Σ η·QoM: when GAE gives QoM > 0 to one or two UAVs, Ψ takes few values.",
        "",
        "| μ | QA accuracy | sum rate (Mbps) | UAVs | Ψ = Σ η·QoM |",
        "|---|---|---|---|---|",
    ]
    for j, mu in enumerate(mus):
        pts = [r["points"][j] for r in c.region if j < len(r["points"])]
        md.append(
            f"| {mu:.2f} | {_pct([p['qa_accuracy'] for p in pts])} | "
            f"{_ms([p['sum_rate_bps'] / 1e6 for p in pts])} | "
            f"{_ms([p['uavs'] for p in pts])} | {_ms([p['psi'] for p in pts], '{:.3f}')} |"
        )
    nb = [len(r.get("boundary", [])) for r in c.region]
    nc = [len(r.get("candidates", [])) for r in c.region]
    npar = [len(pareto(r.get("candidates", []))) for r in c.region]
    md += [
        "",
        f"Boundary vertices per seed (1001-value μ grid): {_ms(nb, '{:.1f}')} "
        f"(min {min(nb) if nb else 0}, max {max(nb) if nb else 0}); candidate points per "
        f"seed: {_ms(nc, '{:.1f}')}; of these not dominated in (Ψ, sum rate): "
        f"{_ms(npar, '{:.1f}')}. With Ψ̄ and R̄ normalised to the two endpoints, A scores μ "
        "and R scores 1 − μ, so they swap at μ = 0.5 unless some candidate lies above the "
        "A–R line (Ψ̄ + R̄ > 1); Pareto points below it are real trade-offs a weighted sum "
        "cannot reach (the region is not convex there).",
        "",
        "| seed | boundary: μ-interval → QA accuracy / sum rate (Mbps) / UAVs | Pareto "
        "(Ψ, rate) points: QA accuracy / sum rate (Mbps) / UAVs |",
        "|---|---|---|",
    ]
    for i, r in enumerate(c.region):
        cells = "; ".join(
            f"[{b['mu_min']:.3f}, {b['mu_max']:.3f}] → {100 * b['qa_accuracy']:.0f} % / "
            f"{b['sum_rate_bps'] / 1e6:.1f} / {b['uavs']}"
            for b in r.get("boundary", [])
        )
        par = "; ".join(
            f"{100 * p['qa_accuracy']:.0f} % / {p['sum_rate_bps'] / 1e6:.1f} / {p['uavs']}"
            for p in pareto(r.get("candidates", []))
        )
        md.append(f"| {r.get('seed', i)} | {cells} | {par} |")
    md.append("")
    return md


def psum_md(c: Collected, p_sums_w: Sequence[float]) -> list[str]:
    """Fig. 8(b)–(d): score, UAVs and sum rate per method over P_sum."""
    if not c.psum:
        return []
    md: list[str] = []
    names = [m.name for m in next(iter(c.psum[0].values()))]
    md += ["## Fig. 8(b)–(d) — the P_sum sweep (Town04, allocation only)", ""]
    md += ["| P_sum (mW) | " + " | ".join(f"{n} score / UAVs / Mbps" for n in names) + " |"]
    md.append("|---|" + "---|" * len(names))
    for p in p_sums_w:
        cells = []
        for i in range(len(names)):
            rows = [run[p][i] for run in c.psum]
            cells.append(
                f"{np.mean([r.sum_score for r in rows]):.1f} / "
                f"{np.mean([len(r.selected) for r in rows]):.1f} / "
                f"{np.mean([r.sum_rate_bps for r in rows]) / 1e6:.1f}"
            )
        md.append(f"| {1000 * p:.0f} | " + " | ".join(cells) + " |")
    md.append("")
    return md


def receivers_md(
    c: Collected, paper_deadlines_s: Sequence[float], out_dir: Path, files: dict[str, str]
) -> list[str]:
    """Fig. 10: MRC vs IRC per deadline T, and its PNG."""
    if not c.receivers:
        return []
    md: list[str] = []
    files["fig10_png"] = str(plot_receivers(c.receivers, out_dir / "fig10_mrc_irc.png"))
    md += [
        "## Fig. 10 — MRC vs IRC at σ² = −90 dBm (MemCen, Town04)",
        "",
        "Same trial, exam and channel vectors for both receivers; only the beamformer "
        "differs. The paper's T = 250–400 s are kept, and shorter deadlines are added "
        "because this channel is interference-limited only there: with N = 256 i.i.d. "
        "Rayleigh antennas MRC leaks I_kj ≈ g_j into stream k against H_k ≈ N·g_k, so "
        "after power control the interference is ≈ (K − 1)·γ/N times the noise. It "
        "dominates only for SINR targets γ ≳ N/(K − 1) ≈ 28, i.e. 1.68-Gbit uploads in "
        "T ≲ 35–50 s; at 250–400 s (γ ≈ 0.3–0.6) both receivers carry all ten uploads "
        "(rows marked *paper*). Delivered data counts uploads that complete.",
        "",
        "| T (s) | MRC score | IRC score | MRC data (Gbit) | IRC data (Gbit) | MRC UAVs | "
        "IRC UAVs |",
        "|---|---|---|---|---|---|---|",
    ]
    ts = sorted({t for run in c.receivers for t in run["mrc"]})
    for t in ts:
        runs = [run for run in c.receivers if t in run["mrc"]]

        def m(rx: str, key: str, t: float = t, runs: list = runs) -> str:
            return _ms([run[rx][t][key] for run in runs], "{:.1f}")

        tag = " *paper*" if t in paper_deadlines_s else ""
        md.append(
            f"| {t:.0f}{tag} | {m('mrc', 'sum_score')} | {m('irc', 'sum_score')} | "
            f"{m('mrc', 'data_gbit')} | {m('irc', 'data_gbit')} | {m('mrc', 'uavs')} | "
            f"{m('irc', 'uavs')} |"
        )
    md.append("")
    return md


def table5_md(
    c: Collected, config: Config, tests: dict[str, Any], out_dir: Path, files: dict[str, str]
) -> list[str]:
    """Table V: Town05's setup, method table, sets completed, diagnosis and PNG."""
    if not c.table5:
        return []
    md: list[str] = []
    md += [
        "## Table V — dynamic Town05 (blockage, 4 fixed-wing + 6 multirotor, two-timescale)",
        "",
        "Setup (paper §V-D): a 200-s mission; the server selects *before flight* from the "
        "GAE QoM and channel statistics, and adapts powers *during flight* on each 1-s CSI "
        "snapshot with the set fixed. So the pilots and the exam come first (T_Pilot by "
        "eq. pilot-overhead on the statistics), and the upload window is the flight: "
        "T − T_Pilot = 200 s, over the snapshots the trajectories give. (The earlier runs "
        "used Town04's T = 600 s: the last snapshot then held for 400 s after the flight "
        "and decided what got through.) Statistics: per link, the gain whose rate at the "
        "pilot power p̄ equals the mean per-snapshot rate over the planned trajectory "
        "(the mean gain overstates a blocked link's throughput by Jensen; it made the "
        "slow-timescale sets supersets of what could finish). Fast timescale, the same for "
        "every method: finished members stop; the others get minimal powers for "
        + (
            "remaining / h, h the member's pacing horizon on the planned channel (the "
            "seconds of link as good as the present one that the rest of the flight holds: "
            "a link blocked late sends its share first, one blocked now waits), "
            if config.town05_pacing == "planned"
            else "remaining / (W − t) (paced evenly), "
        )
        + "then the leftover budget is spent with one common scale "
        "factor (each SINR rises, uploads run ahead while the link is good). A snapshot "
        "that cannot carry the set pauses members it cannot serve alone, then each "
        "method's own lowest-priority ones. An upload short of its payload at the end of "
        "the window is incomplete: not in the memory, not counted in UAVs. MemCen also "
        "checks its deadline constraint before the flight: its set is replayed through "
        "the fast timescale on the per-second gains the planned trajectories predict "
        "(distance and blockage known, fading at its mean; `/allocate` with `planned`): "
        "members that would not finish are dropped and others added back while all still "
        "finish, then an exact search over the UAVs with value keeps the most valuable set "
        "that finishes"
        + (
            ", and UAVs without value (QoM 0) join, highest η first, while all still finish"
            if config.town05_fill
            else ""
        )
        + "; the baselines keep the set their own objective picks.",
        "",
        "Questions: the rescue mission's (10 presence with absent-object negatives, 10 "
        "where, 10 which, 10 when, about the five rescue targets), since the paper's "
        "η_k = Pr(q ∈ Q_k) is the suburban-rescue belief; the same memories scored on the "
        "scene-wide questions (every object a UAV saw) follow the table. "
        "Town: streets span 600 m with the rooftop server at the centre, so links run "
        "about 90–340 m and P_sum, not P_max, limits how many uploads fit (the paper's "
        "regime; generator 1.0's 1.04-km town left most suburban links hopeless).",
        "",
        f"Every method's fast timescale is paced by the same forecast channel (planned "
        f"large-scale gains × a log-normal AR(1) error, σ = {config.forecast_sigma_db:g} dB, "
        "correlation 0.9 per second), which MemCen's pre-flight check also uses, "
        f"{config.check_backoff_db:g} dB weaker; "
        f"'{NO_PLAN}' runs MemCen's solver on the statistics only. Sum rate: the payload of "
        "completed uploads over the window.",
        "",
        method_table(c.table5, paper=PAPER_TOWN05, tests=tests.get("V")),
        "",
        verdict(c.table5, target_pct=PAPER_TOWN05["MemCen"], tests=tests.get("V"))
        + f" Fixed-wing UAVs in MemCen's completed set: {np.mean(c.fw_in_memcen):.2f}.",
        "",
        _ceiling_line(c.ceiling5),
        "",
    ]
    if c.table5_details:
        names = [m.name for m in c.table5[0]]
        md += [
            "Selected before flight → completed (mean over seeds), and T_Pilot:",
            "",
            "| method | selected before flight | completed | incomplete |",
            "|---|---|---|---|",
        ]
        for i, n in enumerate(names):
            rows = [d[i] for d in c.table5_details if i < len(d)]
            slow = [len(r["slow_set"]) for r in rows]
            done = [len(r["complete"]) for r in rows]
            md.append(
                f"| {n} | {_ms(slow)} | {_ms(done)} | "
                f"{_ms([a - b for a, b in zip(slow, done, strict=True)])} |"
            )
        tp = [d[0]["pilot_time_s"] for d in c.table5_details if d]
        md += ["", f"T_Pilot: {_ms(tp, '{:.1f}')} s before the 200-s window.", ""]
        md += _scene_rows(c, names)
    if c.table5_diag:
        md += table5_diagnosis(c)
    files["table5_png"] = str(
        plot_methods(c.table5, "Town05 QA accuracy", out_dir / "table5_town05.png")
    )
    return md


def table6_md(c: Collected) -> list[str]:
    """Table VI: MemCen per fixed-wing workload."""
    if not c.table6:
        return []
    md: list[str] = []
    md += ["## Table VI — MemCen vs fixed-wing workload (MR frames fixed)", ""]
    md += [
        "| FW frames | seeds | QA accuracy | sum QoM | UAVs | sum rate (Mbps) |",
        "|---|---|---|---|---|---|",
    ]
    for w in sorted(c.table6):
        rows = [r[0] for r in c.table6[w]]
        md.append(
            f"| {w} | {len(rows)} | {_pct([r.qa_accuracy for r in rows])} | "
            f"{_ms([r.sum_qom for r in rows], '{:.3f}')} | "
            f"{_ms([len(r.selected) for r in rows])} | "
            f"{_ms([r.sum_rate_bps / 1e6 for r in rows])} |"
        )
    md.append("")
    return md


def raw_results(
    c: Collected, config: Config, tests: dict[str, Any], files: dict[str, str]
) -> dict[str, Any]:
    """Everything measured, for ``e2e_results.json`` (and ``merge_runs``)."""
    return {
        "config": {
            "seeds": config.seeds,
            "town05_seeds": config.town05_seeds,
            "first_seed": config.first_seed,
            "quick": config.quick,
            "tables": list(config.tables),
            "table6_seeds": config.table6_seeds,
            "town05_total_questions": config.town05_total_questions,
            "town05_pacing": config.town05_pacing,
            "town05_fill": config.town05_fill,
            "command": config.command,
            "perception": config.perception,
            "confirm": config.confirm,
            "forecast_sigma_db": config.forecast_sigma_db,
            "check_backoff_db": config.check_backoff_db,
            "git_commit": config.git_commit,
        },
        "tests": tests,
        "timings_s": c.timings,
        "table3": [[m.as_dict() for m in run] for run in c.table3],
        "table5": [[m.as_dict() for m in run] for run in c.table5],
        "table5_details": c.table5_details,
        "table5_diag": c.table5_diag,
        "table6": {str(w): [[m.as_dict() for m in run] for run in v] for w, v in c.table6.items()},
        "region": c.region,
        "psum": [
            {str(p): [m.as_dict() for m in rows] for p, rows in run.items()} for run in c.psum
        ],
        "fw_in_memcen": c.fw_in_memcen,
        "ceiling3": c.ceiling3,
        "ceiling5": c.ceiling5,
        "ceiling5_scene": c.ceiling5_scene,
        "receivers": [
            {rx: {str(t): v for t, v in d.items()} for rx, d in run.items()} for run in c.receivers
        ],
        "files": files,
    }
