"""PSO quality on instance families nobody tuned it on, and its time at fleet scale.

Families: the 12 of ``allocation_scaling`` with the deadline cut to 120 s or 60 s (higher SINR
targets: interference-limited, where the published PSO's worst case was 0.90) and a fresh
seed. Quality is the objective over the exact optimum (K ≤ 16); time is the median wall time
of one solve at K = 1000. Rules fixed before the run: every family, every seed, no retries.

Run: ``python -m benchmarks.pso_untuned [--k 14] [--seeds 3] [--big 1000]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from benchmarks.allocation_scaling import FAMILIES, make_instance
from services.allocation.solvers import run

SOLVERS: dict[str, tuple[str, dict]] = {
    "pso (paper)": ("pso", {}),
    "pso_warm": ("pso_warm", {}),
    "pso_warm, greedy start": ("pso_warm", {"warm_exact_below": 0}),
    "auto, no exact": ("auto", {"exact_below": 0}),
}
"""Labels → (solver, options); the greedy-start rows show what PSO adds without auto's exact
branch-and-bound (which alone reaches the optimum at these K)."""
DEADLINES_S = (120.0, 60.0)


def _untuned(fam: tuple, k: int, seed: int, deadline_s: float):
    rng = np.random.default_rng([31337, seed, k, FAMILIES.index(fam), int(deadline_s)])
    return dataclasses.replace(make_instance(*fam, k, rng), deadline_s=deadline_s)


def quality(k: int, seeds: int, first_seed: int = 0) -> dict[str, np.ndarray]:
    """Objective / exact optimum per solver, over families × deadlines × seeds (opt > 0)."""
    out: dict[str, list[float]] = {s: [] for s in SOLVERS}
    for fam in FAMILIES:
        for t in DEADLINES_S:
            for seed in range(first_seed, first_seed + seeds):
                inst = _untuned(fam, k, seed, t)
                opt = run(inst, "exact", {"max_uavs": k}).objective
                if opt <= 0:
                    continue
                for label, (s, opts) in SOLVERS.items():
                    d = run(inst, s, opts)
                    assert d.feasible, (s, fam)
                    out[label].append(d.objective / opt)
    return {s: np.array(v) for s, v in out.items()}


def timing(k: int) -> dict[str, list[float]]:
    """Wall time of pso_warm and auto at K = `k`, one instance per geometry (tight, uniform)."""
    out: dict[str, list[float]] = {"pso_warm": [], "auto": []}
    for geometry in ("town04", "clustered", "strong_one"):
        inst = _untuned((geometry, "tight", "uniform"), k, 0, 600.0)
        for s in out:
            t0 = time.perf_counter()
            run(inst, s, {})
            out[s].append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=14)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--big", type=int, default=1000)
    ap.add_argument("--first-seed", type=int, default=100, help="Seeds 0–1 were developed on.")
    args = ap.parse_args()
    with open("/proc/loadavg") as f:
        print(f"load before: {f.read().strip()}")
    q = quality(args.k, args.seeds, args.first_seed)
    print(f"\n| solver | n | mean / optimum (95 % CI) | worst | K = {args.k} |")
    print("|---|---|---|---|---|")
    for s, r in q.items():
        half = 1.96 * r.std(ddof=1) / np.sqrt(r.size) if r.size > 1 else 0.0
        print(f"| {s} | {r.size} | {r.mean():.4f} ± {half:.4f} | {r.min():.4f} | |")
    if args.big:
        t = timing(args.big)
        print(
            f"\nK = {args.big}: median time "
            + ", ".join(f"{s} {np.median(v):.2f} s (max {max(v):.2f})" for s, v in t.items())
        )
    with open("/proc/loadavg") as f:
        print(f"load after: {f.read().strip()}")


if __name__ == "__main__":
    main()
