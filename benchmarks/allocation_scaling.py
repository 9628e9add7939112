"""Allocation at fleet scale: time and quality per solver and K, against the exact optimum
(small K) or auto's certified upper bound (large K), with a log-log plot of time vs K.

Instance families: `services.allocation.families` (3 geometries × 2 budgets × 2 weight laws).

Run: ``python -m benchmarks.allocation_scaling [--ks 10,30,100,300,1000] [--instances 3]
[--with-1e4]``. Writes benchmarks/results/allocation_scaling.md and allocation_scaling.png.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from services.allocation.auto import upper_bound
from services.allocation.families import BUDGETS, FAMILIES, GEOMETRIES, make_instance
from services.allocation.problem import Instance
from services.allocation.solvers import run

RESULTS = Path(__file__).resolve().parent / "results"
__all__ = ["FAMILIES", "GEOMETRIES", "BUDGETS", "make_instance"]
"""The families live in services.allocation.families (the learned solvers train on them)."""


def _timed(inst: Instance, solver: str, **opts: object) -> tuple[float, float, dict]:
    t0 = time.perf_counter()
    d = run(inst, solver, opts)
    assert d.feasible or solver == "pso_unchecked", (solver, d.diagnostics)
    return d.objective, time.perf_counter() - t0, d.diagnostics


def _greedy_plain(inst: Instance) -> tuple[float, float]:
    """The 30-line greedy of issue 21 (auto without local search), for the ratio."""
    obj, t, _ = _timed(
        inst,
        "auto",
        exact_below=0,
        local_search=False,
        gap_tolerance=0.0,
        coupling_bound=False,
        multi_start=False,
    )
    return obj, t


def bench(
    ks: list[int], n_inst: int, pso_max_k: int, seed: int, big_time_limit_s: float = 25.0
) -> list[dict]:
    rows = []
    for k in ks:
        for fam in FAMILIES:
            rng = np.random.default_rng([seed, k, FAMILIES.index(fam)])
            for _ in range(n_inst):
                inst = make_instance(*fam, k, rng)
                row: dict = {"k": k, "family": "/".join(fam)}
                limit = {"time_limit_s": big_time_limit_s} if k > 2000 else {}
                obj, row["t_auto"], diag = _timed(inst, "auto", **limit)
                row["auto"] = obj
                row["gap"] = diag["certificate"]["gap"]
                row["stopped"] = diag["certificate"]["stopped_by"]
                row["bound"] = upper_bound(inst)
                row["greedy"], row["t_greedy"] = _greedy_plain(inst)
                if k <= 16:
                    row["opt"], row["t_exact"], _ = _timed(inst, "exact")
                if k <= pso_max_k:
                    row["pso"], row["t_pso"], _ = _timed(inst, "pso")
                rows.append(row)
                print(_fmt_row(row), flush=True)
    return rows


def _fmt_row(r: dict) -> str:
    ref = r.get("opt", r["bound"])
    pso = f" pso {r['pso'] / ref:.4f} {r['t_pso']:.3f}s" if "pso" in r else ""
    return (
        f"K={r['k']:>6} {r['family']:<28} auto {r['auto'] / max(ref, 1e-300):.4f} "
        f"{r['t_auto']:.3f}s gap {r['gap']:.4f} ({r['stopped']}) greedy "
        f"{r['greedy'] / max(ref, 1e-300):.4f}{pso}"
    )


def _ci(x: np.ndarray) -> str:
    if x.size < 2:
        return f"{x.mean():.4f}"
    half = 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    return f"{x.mean():.4f} ± {half:.4f}"


def summary(rows: list[dict]) -> str:
    lines = [
        "| K | n | auto time median (s) | auto gap mean (max) | auto / greedy (min) | "
        "auto / ref (min) | PSO / ref (min) | PSO time median (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k in sorted({r["k"] for r in rows}):
        rs = [r for r in rows if r["k"] == k]
        ref = np.array([r.get("opt", r["bound"]) for r in rs])
        safe = np.where(ref > 0, ref, 1.0)
        auto = np.array([r["auto"] for r in rs])
        greedy = np.array([r["greedy"] for r in rs])
        gap = np.array([r["gap"] for r in rs])
        vs_g = np.where(greedy > 0, auto / np.where(greedy > 0, greedy, 1.0), 1.0)
        pso = [r["pso"] / s for r, s in zip(rs, safe, strict=True) if "pso" in r]
        t_pso = [r["t_pso"] for r in rs if "pso" in r]
        lines.append(
            f"| {k} | {len(rs)} | {np.median([r['t_auto'] for r in rs]):.3f} | "
            f"{_ci(gap)} ({gap.max():.4f}) | {_ci(vs_g)} ({vs_g.min():.4f}) | "
            f"{_ci(auto / safe)} ({(auto / safe).min():.4f}) | "
            + (
                f"{np.mean(pso):.4f} ({np.min(pso):.4f}) | {np.median(t_pso):.3f} |"
                if pso
                else "— | — |"
            )
        )
    lines.append(
        "\nref = the exact optimum for K ≤ 16, else auto's upper bound (the least of the "
        "interference-tightened knapsack and the SINR-coupling cone relaxation; auto / ref = "
        "1 − gap); ± is a 95 % normal interval over the n instances (3 geometries × 2 budgets "
        "× 2 weight laws)."
    )
    return "\n".join(lines) + "\n\n" + family_table(rows)


def family_table(rows: list[dict]) -> str:
    """auto's certified gap per family and K: mean (max) over the instances."""
    ks = sorted({r["k"] for r in rows})
    head = "| family | " + " | ".join(f"K={k} gap mean (max)" for k in ks) + " |"
    lines = [head, "|---" * (len(ks) + 1) + "|"]
    for fam in dict.fromkeys(r["family"] for r in rows):
        cells = []
        for k in ks:
            g = np.array([r["gap"] for r in rows if r["family"] == fam and r["k"] == k])
            cells.append(f"{g.mean():.4f} ({g.max():.4f})" if g.size else "—")
        lines.append(f"| {fam} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (
        ("t_auto", "auto"),
        ("t_greedy", "greedy (no local search)"),
        ("t_pso", "PSO"),
    ):
        ks = sorted({r["k"] for r in rows if key in r})
        if not ks:
            continue
        med = [np.median([r[key] for r in rows if r["k"] == k and key in r]) for k in ks]
        n = [sum(1 for r in rows if r["k"] == k and key in r) for k in ks]
        span = f"{min(n)}" if min(n) == max(n) else f"{min(n)}–{max(n)}"
        ax.loglog(ks, med, marker="o", label=f"{label} (n = {span} per K)")
    ax.set_xlabel("K (candidate UAVs)")
    ax.set_ylabel("median solve time (s)")
    ax.set_title(f"MemCen allocation time vs K ({len(FAMILIES)} families)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="10,30,100,300,1000")
    ap.add_argument("--instances", type=int, default=2, help="Instances per family and K.")
    ap.add_argument("--pso-max-k", type=int, default=100, help="Largest K PSO runs at.")
    ap.add_argument("--with-1e4", action="store_true", help="Add K = 10⁴ (minutes, ~3 GB).")
    ap.add_argument("--seed", type=int, default=2112)
    ap.add_argument(
        "--big-time-limit", type=float, default=25.0, help="auto's time_limit_s above K = 2000."
    )
    args = ap.parse_args()
    ks = [int(x) for x in args.ks.split(",")] + ([10_000] if args.with_1e4 else [])
    load0 = " ".join(f"{v:.1f}" for v in os.getloadavg())
    rows = bench(ks, args.instances, args.pso_max_k, args.seed, args.big_time_limit)
    load1 = " ".join(f"{v:.1f}" for v in os.getloadavg())
    text = summary(rows) + f"\n\nLoad average (1/5/15 min) before → after: {load0} → {load1}."
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "allocation_scaling.md").write_text(
        f"# Allocation scaling (seed {args.seed}, {args.instances} per family and K)\n\n{text}\n"
    )
    plot(rows, RESULTS / "allocation_scaling.png")


if __name__ == "__main__":
    main()
