"""L2M trained at K = 10 only, tested without fine-tuning at K = 5, 10, 15, 20 (paper §V-B).

For each of three model seeds: draw the training set, label it with PSO, fit, then decode fresh
Town04 instances at every K and compare with the exact branch-and-bound optimum. Prints Markdown
tables (mean % of the optimum, selected-UAV count vs the optimum's, feasibility rate, time per
instance) and saves them with a JSON copy and a PNG under benchmarks/results/.

The paper reports 100 / 99.8 / 98.9 / 97.5 % of the optimum at K = 5 / 10 / 15 / 20. PSO (the
teacher) and a greedy-by-weight fill are measured on the same instances for context.

    python -m benchmarks.l2m_generalisation                 # full run (3 seeds × 4000 instances)
    python -m benchmarks.l2m_generalisation --train-instances 500 --test-instances 10  # quick
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from services.allocation.learned.instances import random_instances
from services.allocation.learned.l2m import (
    L2MSolver,
    decode,
    decoder_orders,
    greedy_admit,
    shipped_model,
)
from services.allocation.learned.training import train_l2m
from services.allocation.solvers import solve

RESULTS = Path(__file__).resolve().parent / "results"
PAPER = {5: 100.0, 10: 99.8, 15: 98.93, 20: 97.46}
DECODERS = ("best", "expected", "proba")


def _parse_args() -> argparse.Namespace:
    """The command line: training size, seeds, test K values and where to save."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-instances", type=int, default=4000)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--ks", type=int, nargs="+", default=[5, 10, 15, 20])
    ap.add_argument("--test-instances", type=int, default=50)
    ap.add_argument("--test-seed", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=RESULTS / "l2m_generalisation")
    return ap.parse_args()


def _reference_runs(
    tests: dict[int, list], bar: Progress, n_test: int
) -> dict[int, dict[str, list[float]]]:
    """Exact optimum, PSO and greedy-by-weight on every test instance, the yardsticks."""
    t_ref = bar.add_task("exact / pso / greedy", total=n_test, info="")
    ref: dict[int, dict[str, list[float]]] = {}
    for k, instances in tests.items():
        r = ref[k] = {"opt": [], "opt_n": [], "pso": [], "pso_t": [], "greedy": []}
        for inst in instances:
            ex = solve(inst, "exact")
            ps = solve(inst, "pso")
            gsel, _ = greedy_admit(inst, np.argsort(-inst.weights, kind="stable"))
            r["opt"].append(ex.objective)
            r["opt_n"].append(int(ex.selected.sum()))
            r["pso"].append(ps.objective)
            r["pso_t"].append(ps.solve_time_s)
            r["greedy"].append(float(inst.weights[gsel].sum()))
            bar.advance(t_ref)
    return ref


def _train_and_evaluate(
    args: argparse.Namespace,
    tests: dict[int, list],
    ref: dict[int, dict[str, list[float]]],
    bar: Progress,
    n_test: int,
) -> tuple[dict[str, dict[int, dict[str, list[float]]]], bool | None]:
    """Train one model per seed at K = 10 and decode every test instance with each decoder."""
    rows: dict[str, dict[int, dict[str, list[float]]]] = {d: {} for d in DECODERS}
    reproduced: bool | None = None
    t_label = bar.add_task("labels (pso)", total=args.train_instances, info="")
    t_epoch = bar.add_task("epochs", total=args.epochs, info="")
    t_eval = bar.add_task("evaluate", total=n_test * len(args.seeds), info="")
    for seed in args.seeds:
        bar.reset(t_label, info=f"seed {seed}")
        bar.reset(t_epoch, info=f"seed {seed}")
        res = train_l2m(
            n_instances=args.train_instances,
            k=10,
            seed=seed,
            n_validation=0,
            estimator={"epochs": args.epochs},
            on_label=lambda d, t: bar.update(t_label, completed=d),
            on_epoch=lambda d, t, loss: bar.update(t_epoch, completed=d, info=f"{loss:.4f}"),
        )
        model: L2MSolver = res.model
        if seed == 0 and args.train_instances == 4000 and args.epochs == 60:
            reproduced = _same_weights(model, shipped_model())
        for k, instances in tests.items():
            for dec_name in DECODERS:
                rows[dec_name].setdefault(k, {"ratio": [], "n": [], "feasible": [], "t": []})
            for n, inst in enumerate(instances):
                proba = model.predict_proba(inst)
                for dec_name in DECODERS:
                    orders = decoder_orders(proba, inst.weights, dec_name)
                    d = decode(inst, proba, orders=orders)
                    opt = ref[k]["opt"][n]
                    row = rows[dec_name][k]
                    row["ratio"].append(100.0 * (d.objective / opt if opt > 0 else 1.0))
                    row["n"].append(int(d.selected.sum()))
                    row["feasible"].append(float(d.feasible))
                # public single-instance path (features, numpy MLP, decoder, Decision),
                # best of 3 calls so other processes on the machine distort it less
                rows["best"][k]["t"].append(min(_timed(model.predict, inst) for _ in range(3)))
                bar.advance(t_eval)
    return rows, reproduced


def _k_row(
    k: int, rows: dict, ref: dict[int, dict[str, list[float]]], per_seed: int
) -> tuple[str, dict[str, object]]:
    """One K's line of the main table and its JSON summary."""
    row = rows["best"][k]
    ratios = np.asarray(row["ratio"]).reshape(per_seed, -1)
    seed_means = ratios.mean(axis=1)
    opt = np.asarray(ref[k]["opt"])
    safe = np.where(opt > 0, opt, 1.0)
    pso_pct = float(np.mean(np.where(opt > 0, np.asarray(ref[k]["pso"]) / safe, 1.0)) * 100)
    greedy_pct = float(np.mean(np.where(opt > 0, np.asarray(ref[k]["greedy"]) / safe, 1.0)) * 100)
    sd = float(seed_means.std(ddof=1)) if per_seed > 1 else 0.0
    t_ms = statistics.median(row["t"]) * 1e3
    pso_ms = statistics.median(ref[k]["pso_t"]) * 1e3
    line = (
        f"| {k} | {seed_means.mean():.2f} ± {sd:.2f} | {ratios.min():.1f} "
        f"| {PAPER.get(k, '-')} "
        f"| {np.mean(row['n']):.2f} / {np.mean(ref[k]['opt_n']):.2f} "
        f"| {100 * np.mean(row['feasible']):.0f} % | {t_ms:.3f} | {pso_pct:.2f} "
        f"| {pso_ms:.1f} | {greedy_pct:.2f} |"
    )
    summary = {
        "l2m_mean_pct": float(seed_means.mean()),
        "l2m_seed_means_pct": seed_means.tolist(),
        "l2m_min_pct": float(ratios.min()),
        "l2m_uavs": float(np.mean(row["n"])),
        "opt_uavs": float(np.mean(ref[k]["opt_n"])),
        "feasible_rate": float(np.mean(row["feasible"])),
        "l2m_ms_median": t_ms,
        "pso_pct": pso_pct,
        "pso_ms_median": pso_ms,
        "greedy_pct": greedy_pct,
        "decoders": {d: float(np.mean(rows[d][k]["ratio"])) for d in DECODERS},
    }
    return line, summary


def _tables(
    args: argparse.Namespace,
    rows: dict,
    ref: dict[int, dict[str, list[float]]],
    reproduced: bool | None,
    load_before: tuple[float, float, float],
    load_after: tuple[float, float, float],
) -> tuple[list[str], dict[str, object]]:
    """The Markdown report's lines and the JSON summary of the whole run."""
    per_seed = len(args.seeds)
    lines = [
        "# L2M generalisation: trained at K = 10 on PSO labels, tested at other K",
        "",
        f"Training: {args.train_instances} Town04 instances per seed, {args.epochs} epochs, "
        f"seeds {args.seeds}; test: {args.test_instances} fresh instances per K (seed "
        f"{args.test_seed}), ratios against the exact branch-and-bound optimum. "
        f"Machine load (1-min average) {load_before[0]:.1f} before, {load_after[0]:.1f} after "
        f"on {os.cpu_count()} cores."
        + (
            ""
            if reproduced is None
            else " Seed 0 reproduces the shipped weights bit for bit: "
            + ("yes." if reproduced else "NO.")
        ),
        "",
        "| K | L2M % of optimum (mean ± sd over seeds) | min % | paper % | UAVs L2M / optimum | "
        "feasible | L2M ms/instance (median, best of 3) | PSO % | PSO ms (median) "
        "| greedy-by-weight % |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary: dict[str, object] = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "reproduces_shipped": reproduced,
        "load_avg_1min": [load_before[0], load_after[0]],
    }
    for k in args.ks:
        line, summary[f"k{k}"] = _k_row(k, rows, ref, per_seed)
        lines.append(line)
    lines += [
        "",
        "Decoder variants (mean % of optimum over seeds): `proba` admits by predicted "
        "probability (the paper's decoder), `expected` by probability × weight, `best` "
        "decodes both and keeps the better (the shipped default).",
        "",
        "| K | " + " | ".join(DECODERS) + " |",
        "|---|" + "---|" * len(DECODERS),
    ]
    for k in args.ks:
        vals = " | ".join(f"{np.mean(rows[d][k]['ratio']):.2f}" for d in DECODERS)
        lines.append(f"| {k} | {vals} |")
    return lines, summary


def main() -> None:
    args = _parse_args()
    console = Console(stderr=True)
    load_before = os.getloadavg()

    tests = {k: random_instances(args.test_seed, k, args.test_instances) for k in args.ks}
    n_test = sum(len(v) for v in tests.values())
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        ref = _reference_runs(tests, bar, n_test)
        rows, reproduced = _train_and_evaluate(args, tests, ref, bar, n_test)

    load_after = os.getloadavg()
    lines, summary = _tables(args, rows, ref, reproduced, load_before, load_after)
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    _plot(args, rows, ref, args.out.with_suffix(".png"))
    console.print(f"saved {args.out.with_suffix('.md')}, .json and .png")


def _same_weights(a: L2MSolver, b: L2MSolver) -> bool:
    return all(
        np.array_equal(wa, wb) and np.array_equal(ba, bb)
        for (wa, ba), (wb, bb) in zip(a.numpy_layers_, b.numpy_layers_, strict=True)
    )


def _timed(fn, arg) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    fn(arg)
    return time.perf_counter() - t0


def _plot(args: argparse.Namespace, rows: dict, ref: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = args.ks
    fig, ax = plt.subplots(figsize=(6, 4))
    for d in DECODERS:
        ax.plot(ks, [np.mean(rows[d][k]["ratio"]) for k in ks], marker="o", label=f"L2M ({d})")
    pso = []
    for k in ks:
        opt = np.asarray(ref[k]["opt"])
        pso.append(
            100
            * np.mean(np.where(opt > 0, np.asarray(ref[k]["pso"]) / np.where(opt > 0, opt, 1), 1))
        )
    ax.plot(ks, pso, marker="s", linestyle="--", label="PSO (teacher)")
    ax.plot(ks, [PAPER.get(k, np.nan) for k in ks], marker="x", linestyle=":", label="paper L2M")
    ax.set_xlabel("K (UAVs), model trained at K = 10")
    ax.set_ylabel("% of exact optimum")
    ax.set_xticks(ks)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
