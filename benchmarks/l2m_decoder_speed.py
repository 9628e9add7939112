"""Set-L2M's decoder before and after a speed-up: the same decisions, and the time of each.

Why: the ``ensemble`` decoder must reach ≤ 1 ms at K = 10 without changing any decision. The
reference is the decoder at a git commit (default ``fd2d9a7``, before the speed-up), loaded from
``git show`` as private modules beside the current code, so both run in one process:

- ``--check``: every decoder's decision on every instance of the held-out blocks (default 8000
  and 8100, K = 10 and 14, 20 per family: `benchmarks.l2m_families.evaluate`'s instances,
  including those it skips for a zero optimum) must select the same set, with powers equal to
  1e-9 (relative) and the same ``order_used`` and ``proven_optimal``.
- timing: `benchmarks.l2m_families.solve_ms`'s protocol (paper Town04, median over instances of
  the best of 3), with the reference, the current ``ensemble``, ``refine`` and the paper's
  ``l2m`` taking turns on each instance, so load hits them alike.

Run: ``python -m benchmarks.l2m_decoder_speed [--check] [--n 30] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from benchmarks.l2m_families import HELD_OUT, SEEN
from services.allocation import solvers as registry
from services.allocation.options import SetL2MOptions
from services.allocation.problem import Instance
from services.allocation.town04 import town04_instance

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"
REFERENCE = "fd2d9a7"
DECODERS = ("ensemble", "refine", "best")


def _module_at(commit: str, path: str, name: str, replace: dict[str, str]) -> types.ModuleType:
    """Module ``path`` as it was at ``commit``, imported under ``name`` (imports rewritten)."""
    src = subprocess.run(
        ["git", "show", f"{commit}:{path}"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    for old, new in replace.items():
        src = src.replace(old, new)
    spec = importlib.util.spec_from_loader(name, loader=None)
    assert spec is not None
    mod = importlib.util.module_from_spec(spec)
    mod.__file__ = str(ROOT / path)  # the shipped weights are found beside it
    sys.modules[name] = mod
    exec(compile(src, f"{commit}:{path}", "exec"), mod.__dict__)  # noqa: S102 - our own history
    return mod


def reference_solver(commit: str = REFERENCE) -> registry.Solver:
    """The ``l2m_set`` solver of ``commit`` (its set_l2m and l2m modules), not registered."""
    registry.load_solvers()
    saved = dict(registry.SOLVERS)
    try:
        tag = commit[:7]
        _module_at(commit, "services/allocation/learned/l2m.py", f"_ref_l2m_{tag}", {})
        ref = _module_at(
            commit,
            "services/allocation/learned/set_l2m.py",
            f"_ref_set_l2m_{tag}",
            {"services.allocation.learned.l2m import": f"_ref_l2m_{tag} import"},
        )
        solver = ref.SetL2M()
    finally:
        registry.SOLVERS.clear()
        registry.SOLVERS.update(saved)
    solver.prepare()
    return solver


def block_instances(seed: int, k: int, n: int) -> list[tuple[str, Instance]]:
    """(family, instance) of `l2m_families.evaluate`'s block ``seed`` at K = ``k``."""
    out = []
    for fi, (name, build) in enumerate({**HELD_OUT, **SEEN}.items()):
        rng = np.random.default_rng([seed, k, fi])
        out += [(name, build(k, rng)) for _ in range(n)]
    return out


def check(blocks: tuple[int, ...], ks: tuple[int, ...], n: int, ref: registry.Solver) -> str:
    """Compare every decision of the reference and the current decoder; one summary line."""
    new = registry.get_solver("l2m_set")
    new.prepare()
    count, worst, worst_x = 0, 0.0, 0.0
    for seed in blocks:
        for k in ks:
            for fam, inst in block_instances(seed, k, n):
                for dec in DECODERS:
                    opts = SetL2MOptions(decoder=dec)
                    a, b = ref.solve(inst, opts), new.solve(inst, opts)
                    where = f"block {seed}, K = {k}, {fam}, decoder {dec}"
                    if not np.array_equal(a.selected, b.selected):
                        raise AssertionError(f"{where}: selected sets differ")
                    scale = np.maximum(np.abs(a.power_w), 1e-300)
                    rel = float(np.max(np.abs(a.power_w - b.power_w) / scale, initial=0.0))
                    if rel > 1e-9:
                        raise AssertionError(f"{where}: powers differ by {rel:.2e} (relative)")
                    for key in ("order_used", "proven_optimal", "refined_without"):
                        if a.diagnostics.get(key) != b.diagnostics.get(key):
                            raise AssertionError(f"{where}: diagnostics[{key!r}] differ")
                    worst = max(worst, rel)
                    worst_x = max(worst_x, float(np.max(np.abs(a.x - b.x), initial=0.0)))
                    count += 1
    return (
        f"{count} decisions (blocks {', '.join(map(str, blocks))}; K = "
        f"{', '.join(map(str, ks))}; {n} per family; decoders {', '.join(DECODERS)}): every "
        f"selected set, order_used, proven_optimal and refined_without identical; largest "
        f"relative power difference {worst:.1e}; largest difference of the network's "
        f"probabilities (x) {worst_x:.1e}."
    )


def timing(k: int, n: int, ref: registry.Solver) -> dict[str, float]:
    """Median ms (best of 3 per instance) of each contestant, taking turns on each instance."""
    rng = np.random.default_rng([99, k])  # solve_ms's instances
    contest = {
        f"ensemble @ {REFERENCE}": (ref, SetL2MOptions()),
        "ensemble (now)": (registry.get_solver("l2m_set"), SetL2MOptions()),
        "refine (now)": (registry.get_solver("l2m_set"), SetL2MOptions(decoder="refine")),
        "l2m (paper)": (registry.get_solver("l2m"), registry.parse_options("l2m", None)),
    }
    warm = town04_instance(k, rng)
    for solver, opts in contest.values():
        solver.prepare()
        solver.solve(warm, opts)
    ts: dict[str, list[float]] = {label: [] for label in contest}
    for _ in range(n):
        inst = town04_instance(k, rng)
        for label, (solver, opts) in contest.items():
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                solver.solve(inst, opts)
                best = min(best, time.perf_counter() - t0)
            ts[label].append(best)
    return {label: 1e3 * float(np.median(v)) for label, v in ts.items()}


def _load() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="Compare every decision first.")
    ap.add_argument("--blocks", type=int, nargs="+", default=[8000, 8100])
    ap.add_argument("--n", type=int, default=30, help="Timed instances per round.")
    ap.add_argument("--rounds", type=int, default=2, help="Timing rounds.")
    ap.add_argument("--reference", default=REFERENCE)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    ref = reference_solver(args.reference)
    lines = [f"# Set-L2M decoder: reference {args.reference} against the working tree", ""]
    if args.check:
        lines += ["Decisions: " + check(tuple(args.blocks), (10, 14), 20, ref), ""]
    lines += [
        "Solve time at K = 10 (paper Town04, median of "
        f"{args.n}, best of 3, contestants taking turns; load 1/5/15 min before → after):",
        "",
    ]
    for r in range(args.rounds):
        l0 = _load()
        ms = timing(10, args.n, ref)
        paper = ms["l2m (paper)"]
        cells = "; ".join(f"{lab} {v:.3f} ms ({v / paper:.2f}× l2m)" for lab, v in ms.items())
        lines.append(f"- round {r + 1}: {cells}; load {l0} → {_load()}.")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
