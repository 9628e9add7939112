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

from benchmarks.e2e import (
    Env,
    evaluate_methods,
    mu_region,
    psum_sweep,
    receiver_sweep,
    run_trial,
)
from benchmarks.figures import plot_region
from benchmarks.prereg import SeedBlockRefused, check_seed_block, git_commit
from benchmarks.report import paired_tests
from benchmarks.tables_md import _town04_done as _town04_done
from benchmarks.tables_md import (
    header_md,
    psum_md,
    raw_results,
    receivers_md,
    region_md,
    table3_md,
    table5_md,
    table6_md,
)
from benchmarks.town05 import CHECK_BACKOFF_DB, FORECAST_SIGMA_DB, NO_PLAN, two_timescale
from benchmarks.town05_diag import uav_values
from demo.evaluation import METHODS, MethodResult

TOWN05_METHODS = (
    ("Remember", "remember"),
    ("FairCen", "faircen"),
    ("ComCen", "comcen"),
    ("SenCen", "sencen"),
    ("SemCom", "semcom"),
    (NO_PLAN, "pso"),
    ("MemCen", "pso"),
)
P_SUMS_W = (0.1, 0.2, 0.3, 0.4)
PAPER_DEADLINES_S = (250.0, 300.0, 350.0, 400.0)
DEADLINES_S = (25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 60.0, *PAPER_DEADLINES_S)
"""Fig. 10's T grid: the paper's 250–400 s plus the short deadlines where this channel is
interference-limited. With N = 256 i.i.d. Rayleigh antennas, MRC leaks I_kj ≈ g_j into stream
k against H_k ≈ N g_k, so after power control the interference is ≈ (K − 1)·γ/N times the
noise: it dominates only for SINR targets γ ≳ N/(K − 1) ≈ 28, i.e. 1.68-Gbit Town04 uploads
in T ≲ 35–50 s. At 250–400 s (γ ≈ 0.3–0.6) both receivers carry all ten uploads."""
MUS = tuple(np.round(np.linspace(0.0, 1.0, 21), 2))
QUICK_SEEDS = 3  # --quick: Town04 seeds (Table III, Fig. 8, Fig. 10)
QUICK_TOWN05_SEEDS = 2  # --quick: Table V seeds (the first also gives Table VI's rows)
QUICK_TABLE6_SEEDS = 1
"""``--quick`` on a cold caption cache: a Town05 trial embeds ≈ 11k distinct captions (≈ 75 %
of its CPU time, py-spy on seed 0) against ≈ 1.9k for Town04, so Town05 sets quick's cost.
Full flights either way: shorter ones make every upload feasible."""
TOWN04_PILOTS = 10  # §V-C: "L_k = 10 questions from 10 random images" per UAV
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
    name: str | None = None  # output stem; default e2e_tables, or e2e_tables_town05 without III
    diagnose: bool = True  # Table V: per-UAV true marginal value (one extra QA set per UAV)
    table6_seeds: int | None = None  # Table VI's 1000/1500 rows; default: Town05 seeds
    # Town05's exam: None = L_k = 10 per UAV; L = the paper's split L_k ≈ L·η_k (eq. gae)
    town05_total_questions: int | None = None
    # Town05's fast timescale: pace each upload by the planned channel, or evenly ("flat")
    town05_pacing: str = "planned"
    town05_fill: bool = True  # MemCen's planned check adds UAVs without value that still fit
    command: str = ""  # the command line, written into the header
    perception: str = "vlm"  # the simulator's caption model: "vlm" or "clean"
    confirm: bool = False  # allowed to run seeds of the pre-registered block (prereg.md)
    forecast_sigma_db: float = FORECAST_SIGMA_DB  # Town05's forecast error (every method)
    check_backoff_db: float = CHECK_BACKOFF_DB  # MemCen's check: the forecast this much weaker
    git_commit: str = ""  # filled by run(): the commit the run measured

    @property
    def stem(self) -> str:
        """Output file stem: ``e2e_tables`` (Town04's Table III run) unless named."""
        if self.name:
            return self.name
        return "e2e_tables" if "III" in self.tables else "e2e_tables_town05"

    @classmethod
    def make(
        cls,
        *,
        seeds: int | None,
        quick: bool,
        tables: Sequence[str] | None,
        town05_seeds: int | None = None,
        first_seed: int = 0,
        name: str | None = None,
        diagnose: bool = True,
        table6_seeds: int | None = None,
        town05_total_questions: int | None = None,
        town05_pacing: str = "planned",
        town05_fill: bool = True,
        perception: str = "vlm",
        confirm: bool = False,
        forecast_sigma_db: float = FORECAST_SIGMA_DB,
    ) -> Config:
        c = cls(
            perception=perception,
            confirm=confirm,
            forecast_sigma_db=forecast_sigma_db,
            quick=quick,
            first_seed=first_seed,
            name=name,
            diagnose=diagnose,
            table6_seeds=table6_seeds,
            town05_total_questions=town05_total_questions,
            town05_pacing=town05_pacing,
            town05_fill=town05_fill,
        )
        if quick:  # fewer seeds only: shorter flights would make every upload feasible
            c.seeds = QUICK_SEEDS
            c.town05_seeds = QUICK_TOWN05_SEEDS
            c.table6_seeds = QUICK_TABLE6_SEEDS if table6_seeds is None else table6_seeds
        if seeds is not None:
            c.seeds = seeds
        if town05_seeds is not None or not quick:
            c.town05_seeds = town05_seeds
        if tables:
            c.tables = tuple(tables)
        return c


@dataclass
class Collected:
    table3: list[list[MethodResult]] = field(default_factory=list)
    region: list[dict[str, list[dict[str, Any]]]] = field(default_factory=list)
    psum: list[dict[float, list[MethodResult]]] = field(default_factory=list)
    receivers: list[dict[str, dict[float, dict[str, float]]]] = field(default_factory=list)
    table5: list[list[MethodResult]] = field(default_factory=list)
    table5_details: list[list[dict[str, Any]]] = field(default_factory=list)  # per seed, method
    table5_diag: list[dict[str, Any]] = field(default_factory=list)  # per seed: per-UAV values
    table6: dict[int, list[list[MethodResult]]] = field(default_factory=dict)
    fw_in_memcen: list[int] = field(default_factory=list)
    ceiling3: list[float] = field(default_factory=list)  # every UAV uploaded (Town04)
    ceiling5: list[float] = field(default_factory=list)  # every UAV uploaded (Town05)
    ceiling5_scene: list[float] = field(default_factory=list)  # the same, scene-wide questions
    timings: dict[str, float] = field(default_factory=dict)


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
    check_seed_block(config)
    config.git_commit = git_commit()  # write() prints it; merge_runs joins the parts' commits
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
    fw, jobs05, jobs06 = _town05_jobs(config)
    prog = _Progress(plan(config)["trials"], say)
    say(
        f"bench: {prog.total} trials, seeds from {config.first_seed}, tables "
        f"{', '.join(config.tables)}, perception {config.perception}, commit {config.git_commit}"
    )
    state = _RunState(
        env=env, c=c, config=config, out_dir=out_dir, t_all=t_all, prog=prog, say=say, fw=fw
    )
    try:
        # Table V first (the headline), then Town04's figures, then Table VI's other workloads
        if town05:
            for seed, w in jobs05:
                _town05_job(state, seed, w)
        if town04:
            for seed in range(config.first_seed, config.first_seed + config.seeds):
                _town04_job(state, seed)
        if town05:
            for seed, w in jobs06:
                _town05_job(state, seed, w)
    finally:
        env.stop()
        shutil.rmtree(work, ignore_errors=True)
    c.timings["total"] = time.perf_counter() - t_all
    c.timings["load_avg_1min_end"] = os.getloadavg()[0]
    return write(out_dir, c, config)


def plan(config: Config) -> dict[str, Any]:
    """What a run will do: Town04 seeds, Table V seeds, Table VI's (seed, FW frames) trials."""
    town04 = bool({"III", "8", "10"} & set(config.tables))
    town05 = bool({"V", "VI"} & set(config.tables))
    _, jobs05, jobs06 = _town05_jobs(config)
    seeds04 = list(range(config.first_seed, config.first_seed + config.seeds)) if town04 else []
    return {
        "town04_seeds": seeds04,
        "table5_seeds": [s for s, _ in jobs05] if town05 else [],
        "table6_trials": jobs06 if town05 else [],
        "trials": len(seeds04) + ((len(jobs05) + len(jobs06)) if town05 else 0),
    }


def _town05_jobs(config: Config) -> tuple[int, list[tuple[int, int]], list[tuple[int, int]]]:
    """FW frames, Table V's (seed, FW workload) jobs and Table VI's other workloads."""
    fw = config.town05_frames or 2000
    workloads = [w * fw // 2000 for w in FW_WORKLOADS] if "VI" in config.tables else [fw]
    seeds05 = config.seeds if config.town05_seeds is None else config.town05_seeds
    seeds6 = seeds05 if config.table6_seeds is None else min(config.table6_seeds, seeds05)
    jobs05 = [(seed, fw) for seed in range(config.first_seed, config.first_seed + seeds05)]
    jobs06 = [
        (seed, w)
        for seed in range(config.first_seed, config.first_seed + seeds6)
        for w in workloads
        if w != fw
    ]
    return fw, jobs05, jobs06


@dataclass
class _RunState:
    """What every trial job of one run shares: the env, the results so far, the progress."""

    env: Env
    c: Collected
    config: Config
    out_dir: Path
    t_all: float
    prog: _Progress
    say: Say
    fw: int


def _town05_job(s: _RunState, seed: int, w: int) -> None:
    """One Town05 trial: Table V's methods at the full workload, MemCen for Table VI's."""
    c, config, fw = s.c, s.config, s.fw
    t0 = time.perf_counter()
    trial = _town05_trial(
        s.env,
        seed,
        fw_frames=fw,
        fw_cap=w,
        total_questions=config.town05_total_questions,
        perception=config.perception,
        progress=s.say,
    )
    try:
        t1 = time.perf_counter()
        methods = TOWN05_METHODS if w == fw else (("MemCen", "pso"),)
        details: list[dict[str, Any]] = []
        res = two_timescale(
            trial,
            methods=methods,
            details=details,
            pacing=config.town05_pacing,
            fill=config.town05_fill,
            forecast_sigma_db=config.forecast_sigma_db,
            backoff_db=config.check_backoff_db,
        )
        if w == fw:  # Table V's rows only: Table VI keeps no details
            for r, d in zip(res, details, strict=True):
                d["scene_accuracy"] = trial.ask(list(trial.m0) + r.selected, "scene")[0]
            c.table5.append(res)
            c.table5_details.append(details)
            c.ceiling5.append(trial.ask(trial.ids)[0])
            c.ceiling5_scene.append(trial.ask(trial.ids, "scene")[0])
            if config.diagnose:
                c.table5_diag.append(uav_values(trial))
            fws = {u.id for u in trial.scenario.uavs if u.platform == "fixed_wing"}
            c.fw_in_memcen.append(len(set(res[-1].selected) & fws))
        if "VI" in config.tables:
            c.table6.setdefault(w, []).append([r for r in res if r.name == "MemCen"])
        trial.timings_s["methods+QA"] = time.perf_counter() - t1
    finally:
        trial.close()
    c.timings["town05"] = c.timings.get("town05", 0.0) + time.perf_counter() - t0
    _checkpoint(s.out_dir, c, config, s.t_all)
    s.prog.step(
        f"town05 seed {seed} FW {w}: "
        + ", ".join(f"{m.name} {100 * (m.qa_accuracy or 0):.0f}%" for m in res),
        trial,
    )


def _town04_job(s: _RunState, seed: int) -> None:
    """One Town04 trial: Table III's methods, Fig. 8's region and sweep, Fig. 10's receivers."""
    c, config = s.c, s.config
    t0 = time.perf_counter()
    trial = run_trial(  # the paper's protocol: 5 random UAVs in M0, 10 random pilots each
        s.env,
        preset="town04",
        seed=seed,
        frames_per_uav=config.town04_frames,
        m0_size=5,
        pilots_per_uav=TOWN04_PILOTS,
        pilot_sampling="random",
        perception=config.perception,
        progress=s.say,
    )
    try:
        t1 = time.perf_counter()
        if "III" in config.tables:
            c.table3.append(evaluate_methods(trial))
            c.ceiling3.append(trial.ask(trial.ids)[0])
        if "8" in config.tables:
            c.region.append({"seed": seed, **mu_region(trial, MUS)})
            c.psum.append(psum_sweep(trial, P_SUMS_W))
        if "10" in config.tables:
            c.receivers.append(receiver_sweep(trial, DEADLINES_S))
        trial.timings_s["methods+QA"] = time.perf_counter() - t1
    finally:
        trial.close()
    c.timings["town04"] = c.timings.get("town04", 0.0) + time.perf_counter() - t0
    _checkpoint(s.out_dir, c, config, s.t_all)
    s.prog.step(
        f"town04 seed {seed}: "
        + (
            ", ".join(f"{m.name} {100 * (m.qa_accuracy or 0):.0f}%" for m in c.table3[-1])
            if "III" in config.tables
            else "Fig. 8 / 10 done"
        ),
        trial,
    )


def _checkpoint(out_dir: Path, c: Collected, config: Config, t_all: float) -> None:
    """Write the tables so far: a run stopped early still leaves its completed seeds."""
    c.timings["total"] = time.perf_counter() - t_all
    c.timings["load_avg_1min_end"] = os.getloadavg()[0]
    write(out_dir, c, config)


def _town05_trial(
    env: Env,
    seed: int,
    *,
    fw_frames: int,
    fw_cap: int,
    total_questions: int | None = None,
    perception: str = "vlm",
    progress: Say | None = None,
) -> Any:
    """A Town05 trial (3 random UAVs in M0, rescue-map η prior), FW frames capped at fw_cap.

    ``total_questions`` L splits the exam as L_k ≈ L·η_k (default: 10 questions per UAV).

    Scored on the rescue mission's questions (the paper's η_k = Pr(q ∈ Q_k) is the rescue
    belief, so the query distribution it models is the rescue targets'); each method's memory
    is also scored on the scenario's scene-wide questions (``details[...]["scene_accuracy"]``).
    """
    return run_trial(
        env,
        preset="town05",
        seed=seed,
        frames_per_uav=fw_frames if fw_frames != 2000 else None,
        platform_caps={"fixed_wing": fw_cap} if fw_cap < fw_frames else None,
        m0_size=3,
        eta_prior="rescue",
        question_set="rescue",
        total_questions=total_questions,
        perception=perception,
        progress=progress,
    )


def write(out_dir: Path, c: Collected, config: Config) -> dict[str, Any]:
    """Write ``<stem>.md``, the results JSON and the PNGs of what ``c`` holds so far."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md = header_md(c, config)
    files: dict[str, str] = {}
    tests = paired_tests({"III": c.table3, "V": c.table5})
    md += table3_md(c, config, tests, out_dir, files)
    md += region_md(c, MUS)
    md += psum_md(c, P_SUMS_W)
    if c.region:
        files["fig8_png"] = str(
            plot_region(c.region, c.psum, P_SUMS_W, out_dir / "fig8_region_psum.png")
        )
    md += receivers_md(c, PAPER_DEADLINES_S, out_dir, files)
    md += table5_md(c, config, tests, out_dir, files)
    md += table6_md(c)
    text = "\n".join(md)
    md_path = out_dir / f"{config.stem}.md"
    md_path.write_text(text + "\n")
    files["tables_md"] = str(md_path)
    raw = raw_results(c, config, tests, files)
    json_name = "e2e_results.json" if config.stem == "e2e_tables" else f"{config.stem}.json"
    (out_dir / json_name).write_text(json.dumps(raw, indent=1))
    return {"markdown": text, "files": files, "timings_s": c.timings}


__all__ = ["Config", "run", "write", "METHODS", "SeedBlockRefused", "check_seed_block"]
