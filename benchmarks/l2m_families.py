"""Set-L2M (``l2m_set``) on instance families it was not trained on, against the exact optimum.

Training (``laqa train-l2m``, `services.allocation.learned.training.train_l2m_set`) mixes the
``town04`` (N = 64) and ``clustered`` geometries, P_sum log-uniform in [0.02, 5] W, deadlines
U[100, 600] s and both weight laws. The held-out families below change what training never
varied: the geometry (``strong_one``; the paper's N = 256 Town04, with its grid QoM too) or the
deadline (60 s, outside the training range: interference-limited). ``seen`` rows are trained
families on fresh seeds, for contrast. The paper's L2M (``l2m``) and the constructive greedy of
issue 21 run on the same instances.

Rules fixed before the run: seed block ``--seed`` (default 8100), every family, every instance
with a positive optimum, no retries. Blocks so far: 6000 development of the first two decoders;
7000 confirmatory for the first (one drop-one pass over 3 members); 8000 confirmatory for
``refine`` (3 passes over up to 16 members; its worst, 0.706, all in ``clustered`` at T = 60 s);
6000–6003 development of ``ensemble`` (the default since: ``refine`` on the network's two
orders and on the classic w/p⁰ and w orders, best kept); 8100, fixed in this docstring and
committed before it was run, confirmatory for ``ensemble``. Ratios are objective / optimum; ±
is a 95 % normal interval over instances. The solve-time line times every decoder and the
paper's ``l2m`` in the same process, one after the other, so their ratio holds under load.

Run: ``python -m benchmarks.l2m_families [--ks 10 14] [--n 20] [--seed 8100]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.allocation.families import make_instance
from services.allocation.problem import Instance
from services.allocation.solvers import run, solve
from services.allocation.town04 import town04_instance

RESULTS = Path(__file__).resolve().parent / "results"
Builder = Callable[[int, np.random.Generator], Instance]


def _fam(geometry: str, budget: str, weights: str, deadline_s: float) -> Builder:
    return lambda k, rng: make_instance(geometry, budget, weights, k, rng, deadline_s=deadline_s)


HELD_OUT: dict[str, Builder] = {
    **{
        f"strong_one/{b}/{w}/T{int(t)}": _fam("strong_one", b, w, t)
        for b in ("tight", "loose")
        for w in ("uniform", "skewed")
        for t in (600.0, 120.0)
    },
    **{
        f"{g}/{b}/uniform/T60": _fam(g, b, "uniform", 60.0)
        for g in ("town04", "clustered")
        for b in ("tight", "loose")
    },
    "paper_town04": lambda k, rng: town04_instance(k, rng),
    "paper_town04_grid": lambda k, rng: town04_instance(k, rng, qom="grid"),
}
SEEN: dict[str, Builder] = {
    f"seen: {g}/{b}/skewed/T600": _fam(g, b, "skewed", 600.0)
    for g in ("town04", "clustered")
    for b in ("tight", "loose")
}
SOLVERS: dict[str, tuple[str, dict]] = {
    "l2m_set": ("l2m_set", {}),
    "l2m_set, decoder refine": ("l2m_set", {"decoder": "refine"}),
    "l2m_set, decoder best": ("l2m_set", {"decoder": "best"}),
    "l2m (paper)": ("l2m", {}),
    "greedy": (
        "auto",
        {"exact_below": 0, "local_search": False, "coupling_bound": False, "multi_start": False},
    ),
}


def evaluate(k: int, n: int, seed: int) -> dict[str, dict[str, list[float]]]:
    """family → solver → ratios to the optimum (instances with a positive optimum)."""
    out: dict[str, dict[str, list[float]]] = {}
    for fi, (name, build) in enumerate({**HELD_OUT, **SEEN}.items()):
        rng = np.random.default_rng([seed, k, fi])
        rows = out[name] = {s: [] for s in SOLVERS}
        for _ in range(n):
            inst = build(k, rng)
            opt = run(inst, "exact", {"max_uavs": k}).objective
            if opt <= 0:
                continue
            for label, (s, opts) in SOLVERS.items():
                if s == "l2m" and k > 20:
                    continue
                d = run(inst, s, opts)
                assert d.feasible, (label, name)
                rows[label].append(d.objective / opt)
    return out


TIMED = ("l2m_set", "l2m_set, decoder refine", "l2m (paper)")


def solve_ms(k: int, n: int = 30) -> dict[str, float]:
    """Median solve time (ms, best of 3 per instance) per TIMED solver on paper Town04 at K =
    ``k``; the solvers take turns on each instance, so load hits them alike."""
    rng = np.random.default_rng([99, k])
    for label in TIMED:  # weights load outside the timing
        solve(town04_instance(k, rng), SOLVERS[label][0], **SOLVERS[label][1])
    ts: dict[str, list[float]] = {label: [] for label in TIMED}
    for _ in range(n):
        inst = town04_instance(k, rng)
        for label in TIMED:
            s, opts = SOLVERS[label]
            ts[label].append(min(run(inst, s, opts).solve_time_s for _ in range(3)))
    return {label: 1e3 * float(np.median(v)) for label, v in ts.items()}


def _ci(r: np.ndarray) -> str:
    half = 1.96 * r.std(ddof=1) / np.sqrt(r.size) if r.size > 1 else 0.0
    return f"{r.mean():.4f} ± {half:.4f}"


def table(k: int, res: dict[str, dict[str, list[float]]]) -> list[str]:
    """One K's Markdown table: per family mean ± CI (worst) per solver, then held-out totals."""
    head = f"| family (K = {k}) | n | " + " | ".join(f"{s} mean (worst)" for s in SOLVERS)
    lines = [head + " |", "|---|---|" + "---|" * len(SOLVERS)]
    for fam, rows in res.items():
        cells = [f"{_ci(np.array(v))} ({min(v):.4f})" if v else "—" for v in rows.values()]
        lines.append(f"| {fam} | {len(rows['l2m_set'])} | " + " | ".join(cells) + " |")
    for label, names in (("all held-out", HELD_OUT), ("all seen", SEEN)):
        cells = []
        for s in SOLVERS:
            v = np.array([x for f in names for x in res[f][s]])
            cells.append(f"**{_ci(v)} ({v.min():.4f})**" if v.size else "—")
        n_all = sum(len(res[f]["l2m_set"]) for f in names)
        lines.append(f"| **{label}** | {n_all} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", type=int, nargs="+", default=[10, 14])
    ap.add_argument("--n", type=int, default=20, help="Instances per family and K.")
    ap.add_argument("--seed", type=int, default=8100)
    ap.add_argument("--out", type=Path, default=RESULTS / "l2m_families.md")
    args = ap.parse_args()
    load0 = " ".join(f"{v:.1f}" for v in os.getloadavg())
    t0 = time.perf_counter()
    lines = [f"# Set-L2M on held-out families (seed {args.seed}, {args.n} per family and K)", ""]
    for k in args.ks:
        lines += table(k, evaluate(k, args.n, args.seed)) + [""]
    ms = solve_ms(10)
    load1 = " ".join(f"{v:.1f}" for v in os.getloadavg())
    ref = ms["l2m (paper)"]
    times = "; ".join(f"{label} {v:.3f} ms ({v / ref:.2f}× l2m)" for label, v in ms.items())
    lines += [
        f"Solve time at K = 10 (paper Town04, median of 30, best of 3, same run): {times}.",
        f"Load average (1/5/15 min) before → after: {load0} → {load1} on {os.cpu_count()} "
        f"cores; {time.perf_counter() - t0:.0f} s.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
