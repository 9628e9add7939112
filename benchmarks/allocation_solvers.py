"""Allocation solvers on the paper's Town04 channel (§V): quality against `exact`, and speed.

Prints Markdown tables and writes them to benchmarks/results/allocation_solvers.md:

1. Table II of the paper for every registered solver (sum GAE score, UAVs, sum rate, time),
   plus the fraction of the exact optimum (Σ η·QoM / exact's) and the feasibility rate, for
   K = 5, 10, 15, 20 and two weight models: η, QoM ~ U[0, 1] ("uniform") and QoM on the grid
   k/10 with η = 1 ("grid", like 10-question GAE scores).
2. Median solve times: PSO at K = 10 / 100 / 200 (targets ≤ 10 / 200 / 500 ms) and the
   water-filling law at K = 10⁵ (target ≤ 50 ms).

Run: ``python -m benchmarks.allocation_solvers [--instances 20] [--receiver mrc|irc]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from services.allocation.problem import evaluate
from services.allocation.solvers import available_solvers, solve
from services.allocation.town04 import town04_instance
from services.allocation.waterfilling import capped_water_filling

RESULTS = Path(__file__).resolve().parent / "results"
SKIP = {"tradeoff", "auto"}  # problem Q, not P1; auto: benchmarks/allocation_scaling.py
# Table II's water-filling is the closed form (it would hand interference-limited instances to
# auto otherwise); every other solver runs with its defaults.
OPTIONS = {"waterfilling": {"strict_closed_form": True}}


def quality_table(
    ks: list[int], n_inst: int, qom: str, receiver: str, progress: Progress, seed: int
) -> tuple[str, dict]:
    solvers = [s for s in available_solvers() if s not in SKIP]
    rows: dict[tuple[str, int], dict[str, list[float]]] = {}
    errors: dict[str, str] = {}
    task = progress.add_task(f"quality {qom}/{receiver}", total=len(ks) * n_inst)
    for k in ks:
        rng = np.random.default_rng(seed + k)
        for _ in range(n_inst):
            inst = town04_instance(k, rng, qom=qom, receiver=receiver)
            opt = solve(inst, "exact").objective
            for name in solvers:
                if name in errors:
                    continue
                try:
                    d = solve(inst, name, **OPTIONS.get(name, {}))
                except Exception as exc:  # a solver that cannot run here (e.g. no weights)
                    errors[name] = f"{type(exc).__name__}: {exc}"[:120]
                    continue
                _, rate = evaluate(inst, d.power_w)
                # count only uploads that complete (FairCen/Greedy may select more)
                done = np.zeros(k, dtype=bool)
                done[d.diagnostics["delivered"]] = True
                done &= d.selected
                metrics = ("gae", "n", "rate", "t", "frac", "ok")
                r = rows.setdefault((name, k), {m: [] for m in metrics})
                r["gae"].append(float(inst.gae_score[done].sum()))
                r["n"].append(float(d.selected.sum()))
                r["rate"].append(float(rate.sum()) / 1e6)
                r["t"].append(d.solve_time_s)
                value = float(inst.weights[done].sum())
                r["frac"].append(value / opt if opt > 0 else 1.0)
                r["ok"].append(float(d.feasible))
            progress.advance(task)
    lines = [
        f"### Table II: {qom} weights, {receiver.upper()}, {n_inst} instances per K",
        "",
        "Sum GAE score and fraction of exact count completed uploads only; UAVs counts the "
        "selected ones (FairCen selects all, Greedy those given power).",
        "",
        "| solver | K | sum GAE score | UAVs | sum rate (Mbit/s) | time (ms, median) "
        "| fraction of exact (mean / min) | feasible |",
        "|---|---|---|---|---|---|---|---|",
    ]
    summary = {}
    for name in solvers:
        for k in ks:
            r = rows.get((name, k))
            if r is None:
                continue
            ms = lambda a: f"{np.mean(a):.2f} ± {np.std(a):.2f}"  # noqa: E731
            lines.append(
                f"| {name} | {k} | {ms(r['gae'])} | {ms(r['n'])} | {ms(r['rate'])} | "
                f"{np.median(r['t']) * 1e3:.2f} | {np.mean(r['frac']):.4f} / "
                f"{np.min(r['frac']):.3f} | {np.mean(r['ok']) * 100:.0f} % |"
            )
            summary[(name, k)] = float(np.mean(r["frac"]))
    for name, err in errors.items():
        lines.append(f"\n`{name}` not run: {err}")
    return "\n".join(lines), summary


def speed_table(progress: Progress, seed: int, n_inst: int) -> str:
    lines = [
        "### Speed (median wall time on this machine)",
        "",
        "CPU time (all threads of this process) is shown too: on a loaded machine it is the "
        "better estimate of the wall time on an idle one.",
        "",
        "| what | K | median wall (ms) | median CPU (ms) | target (ms) | runs |",
        "|---|---|---|---|---|---|",
    ]
    rng = np.random.default_rng(seed)
    targets = {10: 10, 100: 200, 200: 500}
    task = progress.add_task("speed", total=sum(max(5, n_inst // (1 + k // 50)) for k in targets))
    for k, target in targets.items():
        runs = max(5, n_inst // (1 + k // 50))
        times, cpu = [], []
        for _ in range(runs):
            inst = town04_instance(k, rng)
            c0 = time.process_time()
            times.append(solve(inst, "pso").solve_time_s)
            cpu.append(time.process_time() - c0)
            progress.advance(task)
        lines.append(
            f"| pso | {k} | {np.median(times) * 1e3:.1f} | {np.median(cpu) * 1e3:.1f} | "
            f"{target} | {runs} |"
        )
    k = 100_000
    a, lam = rng.uniform(0, 1, k), rng.uniform(0.1, 0.5, k)
    h = 10 ** rng.uniform(-10, -7.5, k)
    times, cpu = [], []
    for _ in range(20):
        t0, c0 = time.perf_counter(), time.process_time()
        capped_water_filling(a, lam, h, noise_power_w=1e-10, p_max_w=0.1, p_sum_w=0.3)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    lines.append(
        f"| water-filling law | {k} | {np.median(times) * 1e3:.1f} | "
        f"{np.median(cpu) * 1e3:.1f} | 50 | 20 |"
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=20)
    ap.add_argument("--ks", type=int, nargs="+", default=[5, 10, 15, 20])
    ap.add_argument("--receiver", choices=["mrc", "irc"], default="mrc")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--speed-only", action="store_true", help="Skip the quality tables.")
    args = ap.parse_args()
    console = Console(stderr=True)
    load = os.getloadavg()
    parts = [
        "## Allocation solvers (benchmarks/allocation_solvers.py)",
        "",
        f"Machine: {os.cpu_count()} cores, load average at start {load[0]:.2f} / {load[1]:.2f}. "
        f"Town04 parameters (§V), receiver {args.receiver.upper()}, seed {args.seed}.",
        "",
    ]
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    ) as progress:
        for qom in () if args.speed_only else ("uniform", "grid"):
            table, _ = quality_table(
                args.ks, args.instances, qom, args.receiver, progress, args.seed
            )
            parts += [table, ""]
        parts.append(speed_table(progress, args.seed, args.instances))
    text = "\n".join(parts) + "\n"
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "speed" if args.speed_only else args.receiver
    out = RESULTS / f"allocation_solvers_{suffix}.md"
    out.write_text(text)
    console.print(f"written {out}")


if __name__ == "__main__":
    main()
