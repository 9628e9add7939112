"""Run the end-to-end benchmark and write its Markdown tables and PNG figures.

``run(out_dir, seeds=..., quick=...)`` is what ``laqa bench`` and ``benchmarks/e2e_tables.py``
call. Every number is measured in the same run; the paper's values are printed beside them for
reference, never used.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.benchmark.e2e import (
    Env,
    evaluate_methods,
    mu_region,
    psum_sweep,
    receiver_sweep,
    run_trial,
    two_timescale,
)
from services.demo.evaluation import METHODS, PAPER_TOWN04, PAPER_TOWN05, MethodResult, mean_std

TOWN05_METHODS = (
    ("Remember", "remember"),
    ("FairCen", "faircen"),
    ("ComCen", "comcen"),
    ("SenCen", "sencen"),
    ("SemCom", "semcom"),
    ("MemCen", "pso"),
)
P_SUMS_W = (0.1, 0.2, 0.3, 0.4)
DEADLINES_S = (250.0, 300.0, 350.0, 400.0)
MUS = tuple(np.round(np.linspace(0.0, 1.0, 11), 2))
FW_WORKLOADS = (1000, 1500, 2000)

Say = Callable[[str], None]


@dataclass
class Config:
    seeds: int = 20
    quick: bool = False
    town04_frames: int | None = None  # default: the preset's 1050
    town05_frames: int | None = None  # FW frames (MR = half); default 2000 / 1000
    town05_seeds: int | None = None  # default: ``seeds``
    first_seed: int = 0  # seeds are first_seed, first_seed + 1, ... (to extend a run)
    tables: Sequence[str] = ("III", "V", "VI", "8", "10")

    @classmethod
    def make(
        cls,
        *,
        seeds: int | None,
        quick: bool,
        tables: Sequence[str] | None,
        town05_seeds: int | None = None,
        first_seed: int = 0,
    ) -> Config:
        c = cls(quick=quick, first_seed=first_seed)
        if quick:  # fewer seeds only: shorter flights would make every upload feasible
            c.seeds = 2
        if seeds is not None:
            c.seeds = seeds
        c.town05_seeds = town05_seeds
        if tables:
            c.tables = tuple(tables)
        return c


@dataclass
class Collected:
    table3: list[list[MethodResult]] = field(default_factory=list)
    region: list[list[dict[str, float]]] = field(default_factory=list)
    psum: list[dict[float, list[MethodResult]]] = field(default_factory=list)
    receivers: list[dict[str, dict[float, dict[str, float]]]] = field(default_factory=list)
    table5: list[list[MethodResult]] = field(default_factory=list)
    table6: dict[int, list[list[MethodResult]]] = field(default_factory=dict)
    fw_in_memcen: list[int] = field(default_factory=list)
    ceiling3: list[float] = field(default_factory=list)  # every UAV uploaded (Town04)
    ceiling5: list[float] = field(default_factory=list)  # every UAV uploaded (Town05)
    timings: dict[str, float] = field(default_factory=dict)


def _pct(values: Sequence[float | None]) -> str:
    m, s = mean_std([100 * v for v in values if v is not None])
    return f"{m:.1f} ± {s:.1f} %"


def _ms(values: Sequence[float], fmt: str = "{:.2f}") -> str:
    m, s = mean_std(values)
    return f"{fmt.format(m)} ± {fmt.format(s)}"


def method_table(
    runs: list[list[MethodResult]], *, paper: dict[str, float], score_col: str = "sum GAE score"
) -> str:
    """Markdown: one row per method, mean ± std over runs."""
    names = [m.name for m in runs[0]]
    lines = [
        f"| method | QA accuracy | paper | {score_col} | sum QoM | UAVs | sum rate (Mbps) |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(names):
        rows = [r[i] for r in runs]
        paper_v = paper.get(name)
        lines.append(
            f"| {name} | {_pct([r.qa_accuracy for r in rows])} | "
            f"{'–' if paper_v is None else f'{paper_v:.1f} %'} | "
            f"{_ms([r.sum_score for r in rows], '{:.1f}')} | "
            f"{_ms([r.sum_qom for r in rows], '{:.3f}')} | "
            f"{_ms([len(r.selected) for r in rows])} | "
            f"{_ms([r.sum_rate_bps / 1e6 for r in rows])} |"
        )
    return "\n".join(lines)


def verdict(runs: list[list[MethodResult]], *, target_pct: float) -> str:
    """Whether MemCen meets the paper's accuracy and beats every baseline (mean over runs)."""
    names = [m.name for m in runs[0]]
    mean = {n: float(np.mean([r[i].qa_accuracy or 0.0 for r in runs])) for i, n in enumerate(names)}
    best_other = max(v for n, v in mean.items() if n != "MemCen")
    mc = mean["MemCen"]
    return (
        f"MemCen {100 * mc:.1f} % (target ≥ {target_pct:.1f} %: "
        f"{'met' if 100 * mc >= target_pct else 'NOT met'}); best baseline "
        f"{100 * best_other:.1f} % ({'MemCen above' if mc > best_other else 'MemCen NOT above'})"
    )


def _ceiling_line(values: Sequence[float]) -> str:
    """The accuracy with every UAV's memory (not a feasible decision): what QA itself allows."""
    if not values:
        return ""
    return (
        f"Every UAV uploaded (QA ceiling of this pipeline, not a feasible decision): {_pct(values)}"
    )


def _plot_region(c: Collected, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 4), constrained_layout=True)
    ax = axes[0]
    for pts in c.region:
        ax.plot(
            [p["sum_rate_bps"] / 1e6 for p in pts],
            [100 * p["qa_accuracy"] for p in pts],
            "o-",
            alpha=0.5,
        )
    ax.set_xlabel("sum rate (Mbps)")
    ax.set_ylabel("QA accuracy (%)")
    ax.set_title("(a) accuracy–rate region over μ")
    names = [m.name for m in next(iter(c.psum[0].values()))]
    for k, (key, label) in enumerate(
        [("sum_score", "sum GAE score"), ("uavs", "selected UAVs"), ("rate", "sum rate (Mbps)")]
    ):
        ax = axes[k + 1]
        for i, name in enumerate(names):
            ys = []
            for p in P_SUMS_W:
                vals = []
                for run in c.psum:
                    r = run[p][i]
                    vals.append(
                        r.sum_score
                        if key == "sum_score"
                        else len(r.selected)
                        if key == "uavs"
                        else r.sum_rate_bps / 1e6
                    )
                ys.append(np.mean(vals))
            ax.plot(
                [1000 * p for p in P_SUMS_W],
                ys,
                "o-",
                label=name,
                lw=2.5 if name == "MemCen" else 1.2,
            )
        ax.set_xlabel("P_sum (mW)")
        ax.set_ylabel(label)
        ax.set_title(f"({'bcd'[k]}) {label}")
    axes[1].legend(fontsize=7)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _plot_receivers(c: Collected, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for receiver in ("mrc", "irc"):
        for ax, key, label in (
            (axes[0], "sum_score", "sum GAE score"),
            (axes[1], "data_gbit", "delivered data (Gbit)"),
        ):
            ys = [np.mean([run[receiver][t][key] for run in c.receivers]) for t in DEADLINES_S]
            ax.plot(DEADLINES_S, ys, "o-", label=receiver.upper())
            ax.set_xlabel("T (s)")
            ax.set_ylabel(label)
    axes[0].legend()
    fig.suptitle("MRC vs IRC at σ² = −90 dBm (MemCen)")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _plot_methods(runs: list[list[MethodResult]], title: str, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [m.name for m in runs[0]]
    acc = [[100 * (r[i].qa_accuracy or 0.0) for r in runs] for i in range(len(names))]
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    ax.bar(
        names,
        [np.mean(a) for a in acc],
        yerr=[np.std(a) for a in acc],
        capsize=4,
        color=["tab:green" if n == "MemCen" else "0.6" for n in names],
    )
    ax.set_ylabel("QA accuracy (%)")
    ax.set_title(title)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


class _Progress:
    """Trials done / total, elapsed and an ETA from the mean trial time so far."""

    def __init__(self, total: int, say: Say) -> None:
        self.total, self.done, self.say = total, 0, say
        self.t0 = time.perf_counter()

    def step(self, what: str, trial: Any) -> None:
        self.done += 1
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done)
        stages = ", ".join(f"{k} {v:.0f}s" for k, v in trial.timings_s.items())
        self.say(
            f"[{self.done}/{self.total}] {what} ({stages}); elapsed {el / 60:.1f} min, "
            f"ETA {eta / 60:.1f} min, load {os.getloadavg()[0]:.1f}"
        )


def run(out_dir: Path, config: Config, *, say: Say = print) -> dict[str, Any]:
    """Run the selected tables; write ``e2e_tables.md``, ``e2e_results.json`` and PNGs.

    Progress (one line per trial with its stage times, elapsed time and ETA) goes to ``say``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    import shutil
    import tempfile

    work = Path(tempfile.mkdtemp(prefix="e2e-bench-work-"))  # Milvus data, SQLite files
    env = Env.start(work)
    c = Collected()
    c.timings["load_avg_1min_start"] = os.getloadavg()[0]
    t_all = time.perf_counter()
    town04 = bool({"III", "8", "10"} & set(config.tables))
    town05 = bool({"V", "VI"} & set(config.tables))
    fw = config.town05_frames or 2000
    workloads = [w * fw // 2000 for w in FW_WORKLOADS] if "VI" in config.tables else [fw]
    seeds05 = config.seeds if config.town05_seeds is None else config.town05_seeds
    prog = _Progress(
        (config.seeds if town04 else 0) + (seeds05 * len(workloads) if town05 else 0), say
    )
    try:
        if town04:
            t0 = time.perf_counter()
            for seed in range(config.first_seed, config.first_seed + config.seeds):
                trial = run_trial(
                    env, preset="town04", seed=seed, frames_per_uav=config.town04_frames
                )
                try:
                    t1 = time.perf_counter()
                    c.table3.append(evaluate_methods(trial))
                    c.ceiling3.append(trial.ask(trial.ids)[0])
                    if "8" in config.tables:
                        c.region.append(mu_region(trial, MUS))
                        c.psum.append(psum_sweep(trial, P_SUMS_W))
                    if "10" in config.tables:
                        c.receivers.append(receiver_sweep(trial, DEADLINES_S))
                    trial.timings_s["methods+QA"] = time.perf_counter() - t1
                finally:
                    trial.close()
                c.timings["town04"] = time.perf_counter() - t0
                _checkpoint(out_dir, c, config, t_all)
                prog.step(
                    f"town04 seed {seed}: "
                    + ", ".join(
                        f"{m.name} {100 * (m.qa_accuracy or 0):.0f}%" for m in c.table3[-1]
                    ),
                    trial,
                )
            c.timings["town04"] = time.perf_counter() - t0
        if town05:
            t0 = time.perf_counter()
            for seed in range(config.first_seed, config.first_seed + seeds05):
                for w in workloads:
                    trial = _town05_trial(env, seed, fw_frames=fw, fw_cap=w)
                    try:
                        t1 = time.perf_counter()
                        methods = TOWN05_METHODS if w == fw else (("MemCen", "pso"),)
                        res = two_timescale(trial, methods=methods)
                        if w == fw:
                            c.table5.append(res)
                            c.ceiling5.append(trial.ask(trial.ids)[0])
                            fws = {u.id for u in trial.scenario.uavs if u.platform == "fixed_wing"}
                            c.fw_in_memcen.append(len(set(res[-1].selected) & fws))
                        c.table6.setdefault(w, []).append([r for r in res if r.name == "MemCen"])
                        trial.timings_s["methods+QA"] = time.perf_counter() - t1
                    finally:
                        trial.close()
                    c.timings["town05"] = time.perf_counter() - t0
                    _checkpoint(out_dir, c, config, t_all)
                    prog.step(
                        f"town05 seed {seed} FW {w}: "
                        + ", ".join(f"{m.name} {100 * (m.qa_accuracy or 0):.0f}%" for m in res),
                        trial,
                    )
            c.timings["town05"] = time.perf_counter() - t0
    finally:
        env.stop()
        shutil.rmtree(work, ignore_errors=True)
    c.timings["total"] = time.perf_counter() - t_all
    c.timings["load_avg_1min_end"] = os.getloadavg()[0]
    return write(out_dir, c, config)


def _checkpoint(out_dir: Path, c: Collected, config: Config, t_all: float) -> None:
    """Write the tables so far: a run stopped early still leaves its completed seeds."""
    c.timings["total"] = time.perf_counter() - t_all
    c.timings["load_avg_1min_end"] = os.getloadavg()[0]
    write(out_dir, c, config)


def _town05_trial(env: Env, seed: int, *, fw_frames: int, fw_cap: int) -> Any:
    """A Town05 trial (3 random UAVs in M0, rescue-map η prior), FW frames capped at fw_cap."""
    return run_trial(
        env,
        preset="town05",
        seed=seed,
        frames_per_uav=fw_frames if fw_frames != 2000 else None,
        platform_caps={"fixed_wing": fw_cap} if fw_cap < fw_frames else None,
        m0_size=3,
        eta_prior="rescue",
    )


def write(out_dir: Path, c: Collected, config: Config) -> dict[str, Any]:
    md = [
        "# LAQA end-to-end benchmark",
        "",
        "seeds completed: Town04 "
        + (
            f"{len(c.table3)} of {config.seeds}"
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
        f"quick: {config.quick}; wall time "
        f"{c.timings.get('total', 0):.0f} s (town04 {c.timings.get('town04', 0):.0f} s, "
        f"town05 {c.timings.get('town05', 0):.0f} s) on {os.cpu_count()} cores, 1-min load "
        f"average {c.timings.get('load_avg_1min_start', 0):.1f} at start, "
        f"{c.timings.get('load_avg_1min_end', 0):.1f} at end. Mean ± std over seeds.",
        "",
    ]
    files: dict[str, str] = {}
    if c.table3:
        md += [
            "## Table III — Town04, K = 10, P_sum = 300 mW",
            "",
            method_table(c.table3, paper=PAPER_TOWN04),
            "",
            verdict(c.table3, target_pct=PAPER_TOWN04["MemCen"]),
            "",
            _ceiling_line(c.ceiling3),
            "",
        ]
        files["table3_png"] = str(
            _plot_methods(c.table3, "Town04 QA accuracy", out_dir / "table3_town04.png")
        )
    if c.psum and c.region:
        files["fig8_png"] = str(_plot_region(c, out_dir / "fig8_region_psum.png"))
        md += ["## Fig. 8 — accuracy–rate region over μ and the P_sum sweep", ""]
        md += ["| μ | QA accuracy | sum rate (Mbps) | UAVs |", "|---|---|---|---|"]
        for j, mu in enumerate(MUS):
            md.append(
                f"| {mu:.1f} | {_pct([r[j]['qa_accuracy'] for r in c.region])} | "
                f"{_ms([r[j]['sum_rate_bps'] / 1e6 for r in c.region])} | "
                f"{_ms([r[j]['uavs'] for r in c.region])} |"
            )
        names = [m.name for m in next(iter(c.psum[0].values()))]
        md += ["", "| P_sum (mW) | " + " | ".join(f"{n} score / UAVs / Mbps" for n in names) + " |"]
        md.append("|---|" + "---|" * len(names))
        for p in P_SUMS_W:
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
    if c.receivers:
        files["fig10_png"] = str(_plot_receivers(c, out_dir / "fig10_mrc_irc.png"))
        md += ["## Fig. 10 — MRC vs IRC at σ² = −90 dBm (MemCen)", ""]
        md += ["| T (s) | MRC score | IRC score | MRC data (Gbit) | IRC data (Gbit) |"]
        md.append("|---|---|---|---|---|")
        for t in DEADLINES_S:

            def m(rx: str, key: str, t: float = t) -> str:
                return _ms([run[rx][t][key] for run in c.receivers], "{:.1f}")

            md.append(
                f"| {t:.0f} | {m('mrc', 'sum_score')} | {m('irc', 'sum_score')} | "
                f"{m('mrc', 'data_gbit')} | {m('irc', 'data_gbit')} |"
            )
        md.append("")
    if c.table5:
        md += [
            "## Table V — dynamic Town05 (blockage, 4 fixed-wing + 6 multirotor, two-timescale)",
            "",
            method_table(c.table5, paper=PAPER_TOWN05),
            "",
            verdict(c.table5, target_pct=PAPER_TOWN05["MemCen"])
            + f"; fixed-wing UAVs in MemCen's completed set: {np.mean(c.fw_in_memcen):.2f}",
            "",
            _ceiling_line(c.ceiling5),
            "",
        ]
        files["table5_png"] = str(
            _plot_methods(c.table5, "Town05 QA accuracy", out_dir / "table5_town05.png")
        )
    if c.table6:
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
    text = "\n".join(md)
    (out_dir / "e2e_tables.md").write_text(text + "\n")
    raw = {
        "config": {
            "seeds": config.seeds,
            "town05_seeds": config.town05_seeds,
            "first_seed": config.first_seed,
            "quick": config.quick,
            "tables": list(config.tables),
        },
        "timings_s": c.timings,
        "table3": [[m.as_dict() for m in run] for run in c.table3],
        "table5": [[m.as_dict() for m in run] for run in c.table5],
        "table6": {str(w): [[m.as_dict() for m in run] for run in v] for w, v in c.table6.items()},
        "region": c.region,
        "psum": [
            {str(p): [m.as_dict() for m in rows] for p, rows in run.items()} for run in c.psum
        ],
        "fw_in_memcen": c.fw_in_memcen,
        "ceiling3": c.ceiling3,
        "ceiling5": c.ceiling5,
        "receivers": [
            {rx: {str(t): v for t, v in d.items()} for rx, d in run.items()} for run in c.receivers
        ],
        "files": files,
    }
    (out_dir / "e2e_results.json").write_text(json.dumps(raw, indent=1))
    return {"markdown": text, "files": files, "timings_s": c.timings}


def load(path: Path) -> tuple[Collected, dict[str, Any]]:
    """A run's ``e2e_results.json`` back as :class:`Collected` (and its config dict)."""
    raw = json.loads(Path(path).read_text())

    def runs(rows: list[list[dict[str, Any]]]) -> list[list[MethodResult]]:
        return [[MethodResult(**m) for m in run] for run in rows]

    c = Collected(
        table3=runs(raw.get("table3", [])),
        table5=runs(raw.get("table5", [])),
        table6={int(w): runs(v) for w, v in raw.get("table6", {}).items()},
        region=raw.get("region", []),
        psum=[
            {float(p): [MethodResult(**m) for m in rows] for p, rows in run.items()}
            for run in raw.get("psum", [])
        ],
        receivers=[
            {rx: {float(t): v for t, v in d.items()} for rx, d in run.items()}
            for run in raw.get("receivers", [])
        ],
        fw_in_memcen=raw.get("fw_in_memcen", []),
        ceiling3=raw.get("ceiling3", []),
        ceiling5=raw.get("ceiling5", []),
        timings=raw.get("timings_s", {}),
    )
    return c, raw.get("config", {})


def merge(out_dir: Path, paths: Sequence[Path]) -> dict[str, Any]:
    """Concatenate the seeds of several runs (e.g. one extended with ``first_seed``) and write.

    Sections a run lacks (Fig. 8(b)–(d) from an older results file) are left out rather than
    shown over fewer seeds than the header says.
    """
    parts = [load(p) for p in paths]
    c = Collected()
    for part, _ in parts:
        c.table3 += part.table3
        c.table5 += part.table5
        for w, v in part.table6.items():
            c.table6.setdefault(w, []).extend(v)
        c.region += part.region
        c.psum += part.psum
        c.receivers += part.receivers
        c.fw_in_memcen += part.fw_in_memcen
        c.ceiling3 += part.ceiling3
        c.ceiling5 += part.ceiling5
        for k, v in part.timings.items():
            if k in ("town04", "town05", "total"):
                c.timings[k] = c.timings.get(k, 0.0) + float(v)
    loads = [p.timings.get("load_avg_1min_start", 0.0) for p, _ in parts]
    c.timings["load_avg_1min_start"] = float(np.mean(loads)) if loads else 0.0
    c.timings["load_avg_1min_end"] = float(parts[-1][0].timings.get("load_avg_1min_end", 0.0))
    if len(c.psum) != len(c.table3):
        c.psum = []
    if len(c.ceiling3) != len(c.table3):
        c.ceiling3 = []
    if len(c.ceiling5) != len(c.table5):
        c.ceiling5 = []
    cfg = Config(
        seeds=len(c.table3),
        town05_seeds=len(c.table5),
        tables=tuple(sorted({t for _, k in parts for t in k.get("tables", [])})),
    )
    return write(out_dir, c, cfg)


__all__ = ["Config", "run", "load", "merge", "METHODS"]
