"""Whole-process wall time of ``laqa allocate`` at K = 10, against process start in the same run.

Issue 21's target: ``laqa allocate`` on a K = 10 file in ≤ 0.7 s of wall time, process start
included. Each round runs, one after the other, the reference ``python -c pass`` (interpreter
start alone), then ``laqa allocate --input req.json --json --solver S`` for every solver; the
rounds interleave so that load hits every command alike. Reported per command: the median wall
time and the median CPU time (user + sys of the child), and both as ratios to the reference
measured in the same rounds. The request is one paper Town04 instance (K = 10, seed ``--seed``).
Every response must parse and be feasible.

Run: ``python -m benchmarks.allocation_cli [--rounds 10] [--solvers auto l2m_set]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.load_test import allocation_request
from services.allocation.town04 import town04_instance

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]


def request(k: int, seed: int) -> dict:
    """The request JSON of one paper Town04 instance."""
    return allocation_request(town04_instance(k, np.random.default_rng(seed)))


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """(wall s, child CPU s, stdout) of one whole process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise RuntimeError(f"{cmd}: exit {out.returncode}: {out.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, out.stdout


def laqa_command() -> list[str]:
    """The ``laqa`` console script beside this interpreter, else ``python -m cli.main``."""
    script = Path(sys.executable).with_name("laqa")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "cli.main"]


def measure(path: Path, solvers: list[str], rounds: int) -> dict[str, tuple[list, list]]:
    commands = {"python -c pass (reference)": [sys.executable, "-c", "pass"]}
    for s in solvers:
        commands[f"laqa allocate --solver {s}"] = [
            *laqa_command(),
            *("allocate", "--input", str(path), "--json", "--solver", s),
        ]
    res: dict[str, tuple[list, list]] = {name: ([], []) for name in commands}
    for _ in range(rounds):
        for name, cmd in commands.items():
            wall, cpu, stdout = timed(cmd)
            if name.startswith("laqa"):
                body = json.loads(stdout)
                assert body["feasible"] is True and body["solver"] == name.split()[-1], body
            res[name][0].append(wall)
            res[name][1].append(cpu)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10, help="Runs of each command (≥ 8).")
    ap.add_argument("--solvers", nargs="+", default=["auto", "l2m_set"])
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2100)
    ap.add_argument("--out", type=Path, default=RESULTS / "allocation_cli.md")
    args = ap.parse_args()
    load0 = " ".join(f"{v:.1f}" for v in os.getloadavg())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "req.json"
        path.write_text(json.dumps(request(args.k, args.seed)))
        res = measure(path, args.solvers, args.rounds)
    load1 = " ".join(f"{v:.1f}" for v in os.getloadavg())
    ref_wall, ref_cpu = (float(np.median(v)) for v in next(iter(res.values())))
    lines = [
        f"# `laqa allocate` wall time, K = {args.k} (paper Town04, seed {args.seed})",
        "",
        "| command | n | median wall (s) | × reference | median CPU (s) | × reference |",
        "|---|---|---|---|---|---|",
    ]
    for name, (walls, cpus) in res.items():
        w, c = float(np.median(walls)), float(np.median(cpus))
        lines.append(
            f"| {name} | {len(walls)} | {w:.3f} | {w / ref_wall:.1f} | {c:.3f} "
            f"| {c / ref_cpu:.1f} |"
        )
    lines += [
        "",
        f"Load average (1/5/15 min) before → after: {load0} → {load1} on {os.cpu_count()} cores.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
