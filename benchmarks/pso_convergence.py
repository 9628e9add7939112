"""PSO convergence as in the paper's Fig. 7, and the sensitivity to the penalty β.

K = 10, P_sum = 200 mW, Town04 channel, 10 channel realisations per setting, start at x = 0.5,
p = P_sum / K. Fig. 7(a–d): ‖Δx‖, ‖Δp‖, zero-one residual Σx(1−x) and the normalised
objective gap |f_n − f_final| / |f_final| of P2 per iteration (N = 256); (e) the gap for
N ∈ {128, 256, 512}. β sweep: final mean zero-one residual and fraction of the exact optimum
after rounding, for β ∈ {0.01, 0.05, 0.1, 0.5, 1, 2, 5}.

Writes benchmarks/results/pso_convergence.png, pso_beta.png and pso_convergence.md.
Run: ``python -m benchmarks.pso_convergence [--runs 10] [--iterations 12]``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn  # noqa: E402

from services.allocation.pso import relaxed_pso, round_relaxed  # noqa: E402
from services.allocation.solvers import solve  # noqa: E402
from services.allocation.town04 import town04_instance  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
BETAS = [0.01, 0.05, 0.1, 0.5, 1.0, 2.0, 5.0]


def traces(n_antennas: int, runs: int, iters: int, seed: int, beta: float = 0.5) -> dict:
    out: dict[str, np.ndarray] = {}
    rows: dict[str, list[np.ndarray]] = {"dx": [], "dp": [], "zero_one": [], "gap": []}
    rng = np.random.default_rng(seed)
    for _ in range(runs):
        inst = town04_instance(10, rng, n_antennas=n_antennas, p_sum_w=0.2)
        _, _, diag = relaxed_pso(inst, beta=beta, max_iter=iters, tol=0.0)
        tr = diag["trace"]
        obj = np.array(tr["objective"])
        gap = np.abs(obj - obj[-1]) / max(abs(obj[-1]), 1e-12)
        for key, vals in (("dx", tr["dx"]), ("dp", tr["dp"]), ("zero_one", tr["zero_one"])):
            rows[key].append(np.pad(np.array(vals), (0, iters - len(vals)), constant_values=np.nan))
        rows["gap"].append(np.pad(gap, (0, iters - gap.size), constant_values=np.nan))
    for key, vals in rows.items():
        out[key] = np.nanmean(np.vstack(vals), axis=0)
    return out


def beta_sweep(runs: int, seed: int) -> list[tuple[float, float, float]]:
    res = []
    for beta in BETAS:
        rng = np.random.default_rng(seed)
        z, frac = [], []
        for _ in range(runs):
            inst = town04_instance(10, rng, p_sum_w=0.2)
            x, _, _ = relaxed_pso(inst, beta=beta)
            mask, _ = round_relaxed(inst, x)
            opt = solve(inst, "exact").objective
            z.append(float(np.sum(x * (1 - x))))
            frac.append(float(inst.weights[mask].sum()) / opt if opt > 0 else 1.0)
        res.append((beta, float(np.mean(z)), float(np.mean(frac))))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    console = Console(stderr=True)
    per_n = {}
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console
    ) as progress:
        task = progress.add_task("convergence / β sweep", total=4)
        for n in (128, 256, 512):
            per_n[n] = traces(n, args.runs, args.iterations, args.seed)
            progress.advance(task)
        betas = beta_sweep(args.runs, args.seed)
        progress.advance(task)
    it = np.arange(1, args.iterations + 1)
    fig, ax = plt.subplots(1, 5, figsize=(20, 3.6))
    t = per_n[256]
    for a, key, title in zip(
        ax[:4],
        ("dx", "dp", "zero_one", "gap"),
        ("‖Δx‖", "‖Δp‖ (W)", "zero-one residual Σx(1−x)", "objective gap"),
        strict=True,
    ):
        a.semilogy(it, np.maximum(t[key], 1e-16), marker="o")
        a.set_title(title + " (N = 256)")
        a.set_xlabel("iteration n")
        a.grid(True, which="both", alpha=0.3)
    for n, tr in per_n.items():
        ax[4].semilogy(it, np.maximum(tr["gap"], 1e-16), marker="o", label=f"N = {n}")
    ax[4].set_title("objective gap, different N")
    ax[4].set_xlabel("iteration n")
    ax[4].legend()
    ax[4].grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "pso_convergence.png", dpi=120)
    fig2, ax2 = plt.subplots(1, 2, figsize=(9, 3.6))
    ax2[0].semilogx([b for b, _, _ in betas], [z for _, z, _ in betas], marker="o")
    ax2[0].axhline(0.1, color="grey", ls="--", label="near-binary 0.1")
    ax2[0].set_xlabel("β")
    ax2[0].set_ylabel("final mean Σx(1−x)")
    ax2[0].legend()
    ax2[1].semilogx([b for b, _, _ in betas], [f for _, _, f in betas], marker="o")
    ax2[1].set_xlabel("β")
    ax2[1].set_ylabel("fraction of exact optimum")
    for a in ax2:
        a.grid(True, which="both", alpha=0.3)
    fig2.tight_layout()
    fig2.savefig(RESULTS / "pso_beta.png", dpi=120)
    lines = [
        "## PSO convergence (benchmarks/pso_convergence.py)",
        "",
        f"K = 10, P_sum = 200 mW, {args.runs} realisations, load average "
        f"{os.getloadavg()[0]:.2f}. Means per iteration:",
        "",
        "| N | n | ‖Δx‖ | ‖Δp‖ (W) | Σx(1−x) | objective gap |",
        "|---|---|---|---|---|---|",
    ]
    for n, tr in per_n.items():
        for i in range(min(8, args.iterations)):
            lines.append(
                f"| {n} | {i + 1} | {tr['dx'][i]:.2e} | {tr['dp'][i]:.2e} | "
                f"{tr['zero_one'][i]:.3f} | {tr['gap'][i]:.2e} |"
            )
    lines += ["", "| β | final mean Σx(1−x) | fraction of exact |", "|---|---|---|"]
    lines += [f"| {b} | {z:.3f} | {f:.4f} |" for b, z, f in betas]
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / "pso_convergence.md").write_text(text)
    console.print(f"written {RESULTS / 'pso_convergence.png'}, {RESULTS / 'pso_beta.png'}")


if __name__ == "__main__":
    main()
