"""GAE throughput: one whole exam round, K = 10 candidates, L_k = 10, M0 of 5 × 1050 frames.

The extractive pipeline end to end (pilot read-out, exam writing, M0 answering through the
deployed QA agent over Milvus, scoring, records written to SQL), timed by wall clock for
N_inf ∈ {1, 2, 4} concurrent answering slots (``settings.llm_concurrency``). Target: ≤ 10 s on
2 cores. Also printed: N_ret, time per retrieval round, and the eq. (gae-computation) model.

    python -m benchmarks.gae_throughput [--frames 1050] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import time

from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from benchmarks.gae_common import RESULTS, ingest, load_average, run_one_exam, start_stack

TARGET_S = 10.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1050, help="frames per UAV")
    ap.add_argument("--n-inf", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    console = Console()
    from simulator.generate import generate_scenario

    sc = generate_scenario("town04", seed=args.seed, n_uavs=10, frames_per_uav=args.frames)
    uavs = [u.id for u in sc.uavs]
    m0 = uavs[:5]
    stack = start_stack()
    rows = []
    try:
        with Progress(console=console) as prog:
            ingest(
                stack,
                [f for f in sc.frames if f.uav_id in m0],
                target="global",
                round_id=0,
                progress=prog,
                label="M0 (5 UAVs)",
            )
            # each candidate sends 10 % of its frames as pilots (every 10th frame)
            pilots = [f for f in sc.frames if f.index % 10 == 0]
            ingest(stack, pilots, target="candidate", round_id=1, progress=prog, label="pilots")
            m0_rows = stack.store.count("global")
            for n_inf in args.n_inf:
                stack.settings.llm_concurrency = n_inf
                t0 = time.perf_counter()
                summary = run_one_exam(
                    stack, round_id=1, uav_ids=uavs, questions_per_uav=10, seed=args.seed
                )
                wall = time.perf_counter() - t0
                ov = summary["overheads"]
                q = sum(u["questions"] for u in summary["uavs"])
                rows.append({"n_inf": n_inf, "wall_s": wall, "questions": q, **ov})
    finally:
        stack.close()
    table = Table(title=f"GAE exam round: K=10, L_k=10, M0 = {m0_rows} frames (extractive)")
    for col in (
        "N_inf",
        "questions",
        "wall s",
        "vs target",
        "speed-up",
        "N_ret",
        "N_LLM",
        "T_0 ms/round",
        "T_gen ms",
        "T_Comp model s",
    ):
        table.add_column(col)
    base = rows[0]["wall_s"]
    for r in rows:
        table.add_row(
            str(r["n_inf"]),
            str(r["questions"]),
            f"{r['wall_s']:.2f}",
            f"{r['wall_s'] / TARGET_S:.2f}×",
            f"{base / r['wall_s']:.2f}×",
            str(r["n_ret"]),
            str(r["n_llm"]),
            f"{1000 * r['t0_s']:.1f}",
            f"{1000 * r['t_gen_s']:.1f}",
            f"{r['t_comp_model_s']:.2f}",
        )
    console.print(table)
    console.print(f"load average {load_average()}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "gae_throughput.json").write_text(
        json.dumps({"m0_rows": m0_rows, "rows": rows, "load_average": load_average()}, indent=2)
    )


if __name__ == "__main__":
    main()
