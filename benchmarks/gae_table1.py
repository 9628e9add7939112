"""Table I of the paper on the simulator's ``gae5`` construction.

K = 5 UAVs, abnormal objects 0–4 in UAVs 1–5, historical memory M0 = M5. For each of ``--seeds``
runs, every UAV sends 10 random pilot frames and writes L_k = 5 questions; M0 sits the exam
through the deployed QA agent. Reported per UAV: mean GAE score (of 5), GAE QA accuracy (M0's
accuracy on the exam, 1 − QoM), the SemCom similarity (mean over pilot captions of the cosine
similarity to their nearest M0 caption), and the downstream QA accuracy of M_k ∪ M0 on the
scenario's own question set. GAE picks argmax score; SemCom picks argmin similarity.

    python benchmarks/gae_table1.py [--seeds 20] [--frames 1050] [--scenario-seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from benchmarks.gae_common import (
    RESULTS,
    downstream_accuracy,
    ingest,
    load_average,
    run_one_exam,
    start_stack,
)


def semcom_similarity(stack, pilot_captions: list[str], memory_version: int = 0) -> float:
    from services.memory.schemas import MemoryFilter

    vecs = stack.embedder.encode(pilot_captions)
    sims = []
    for v in vecs:
        hits = stack.store.search_text(
            "global", v, k=1, filters=MemoryFilter(max_round=memory_version)
        )
        sims.append(hits[0].score if hits else 0.0)
    return float(np.mean(sims)) if sims else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--frames", type=int, default=1050, help="frames per UAV")
    ap.add_argument("--scenario-seed", type=int, default=0)
    ap.add_argument("--questions", type=int, default=5, help="L_k")
    ap.add_argument("--pilots", type=int, default=10, help="pilot images per UAV")
    args = ap.parse_args()
    console = Console()
    from services.db.session import session_scope
    from services.gae.models import ExamRecord
    from services.simulator.generate import generate_scenario

    sc = generate_scenario("gae5", seed=args.scenario_seed, frames_per_uav=args.frames)
    uavs = [u.id for u in sc.uavs]
    m0 = sc.manifest.initial_memory_uavs
    t0 = time.perf_counter()
    stack = start_stack()
    try:
        with Progress(console=console) as prog:
            # M0: UAV 5's memory, round 0. Every UAV's frames: candidates of round 1; UAVs 1–4
            # also join the global memory in round 1 (invisible to the exam, which reads
            # round <= 0) so the downstream QA of M_k ∪ M0 can be asked of them.
            ingest(
                stack,
                [f for f in sc.frames if f.uav_id in m0],
                target="global",
                round_id=0,
                progress=prog,
                label="M0",
            )
            ingest(
                stack,
                [f for f in sc.frames if f.uav_id not in m0],
                target="global",
                round_id=1,
                progress=prog,
                label="M_k (global, round 1)",
            )
            ingest(
                stack, sc.frames, target="candidate", round_id=1, progress=prog, label="candidates"
            )
            t_ingest = time.perf_counter() - t0
            scores = {u: [] for u in uavs}
            accs = {u: [] for u in uavs}
            sims = {u: [] for u in uavs}
            task = prog.add_task("exams", total=args.seeds)
            for seed in range(args.seeds):
                summary = run_one_exam(
                    stack,
                    round_id=1,
                    uav_ids=uavs,
                    questions_per_uav=args.questions,
                    pilot_count=args.pilots,
                    seed=seed,
                )
                for item in summary["uavs"]:
                    scores[item["uav_id"]].append(item["score"])
                    accs[item["uav_id"]].append(1.0 - item["qom"])
                # SemCom on the same pilots: their frames are the exam's pilot set
                from services.gae.service import _pilots, candidate_frames

                with session_scope(stack.engine) as s:
                    for u in uavs:
                        frames = candidate_frames(s, round_id=1, uav_id=u)
                        pil = _pilots(
                            {"pilot_count": args.pilots, "seed": seed, "sampling": "random"},
                            u,
                            frames,
                            stack.embedder,
                        )
                        sims[u].append(semcom_similarity(stack, [p.caption for p in pil]))
                prog.advance(task)
            t_exams = time.perf_counter() - t0 - t_ingest
            task = prog.add_task("downstream QA", total=len(uavs))
            down = {}
            for u in uavs:
                down[u] = downstream_accuracy(stack, sc.questions, sorted({*m0, u}))
                prog.advance(task)
        with session_scope(stack.engine) as s:
            n_records = s.query(ExamRecord).count()
    finally:
        stack.close()

    mean = {u: float(np.mean(scores[u])) for u in uavs}
    gae_pick = max(uavs, key=lambda u: (mean[u], u))
    sem_mean = {u: float(np.mean(sims[u])) for u in uavs}
    sem_pick = min(uavs, key=lambda u: (sem_mean[u], u))
    table = Table(
        title=f"Table I (gae5, M0 = {', '.join(m0)}, {args.seeds} seeds, "
        f"L_k = {args.questions} from {args.pilots} pilots)"
    )
    for col in (
        "UAV",
        "abnormal objects",
        "GAE score",
        "GAE QA acc",
        "SemCom sim",
        "downstream acc M_k ∪ M0",
        "picked by",
    ):
        table.add_column(col)
    abnormal = {u: sum(1 for o in sc.objects if o.abnormal and u in o.seen_by) for u in uavs}
    rows = []
    for u in uavs:
        picked = ", ".join(n for n, p in (("GAE", gae_pick), ("SemCom", sem_pick)) if p == u)
        row = {
            "uav_id": u,
            "abnormal_objects": abnormal[u],
            "gae_score_mean": mean[u],
            "gae_score_std": float(np.std(scores[u])),
            "gae_qa_accuracy": float(np.mean(accs[u])),
            "semcom_similarity": sem_mean[u],
            "downstream_accuracy": down[u],
            "picked_by": picked,
        }
        rows.append(row)
        table.add_row(
            u,
            str(abnormal[u]),
            f"{mean[u]:.2f} ± {row['gae_score_std']:.2f}",
            f"{row['gae_qa_accuracy']:.1%}",
            f"{sem_mean[u]:.3f}",
            f"{down[u]:.1%}",
            picked,
        )
    console.print(table)
    best = max(down.values())
    console.print(
        f"GAE picks {gae_pick} ({down[gae_pick]:.1%} downstream), SemCom picks {sem_pick} "
        f"({down[sem_pick]:.1%}); best downstream {best:.1%}. ingest {t_ingest:.1f} s, "
        f"exams {t_exams:.1f} s for {n_records} questions; load average {load_average()}"
    )
    out = {
        "args": vars(args),
        "m0": m0,
        "rows": rows,
        "gae_pick": gae_pick,
        "semcom_pick": sem_pick,
        "best_downstream": best,
        "ingest_s": t_ingest,
        "exams_s": t_exams,
        "load_average": load_average(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "gae_table1.json").write_text(json.dumps(out, indent=2))
    _plot(rows)


def _plot(rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(len(rows))
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.5))
    ax[0].bar(x, [r["gae_score_mean"] for r in rows], yerr=[r["gae_score_std"] for r in rows])
    ax[0].set_title("GAE score (of L_k)")
    ax[1].bar(x, [r["semcom_similarity"] for r in rows], color="tab:orange")
    ax[1].set_title("SemCom similarity to M0")
    ax[2].bar(x, [100 * r["downstream_accuracy"] for r in rows], color="tab:green")
    ax[2].set_title("downstream QA accuracy of M_k ∪ M0 (%)")
    for a in ax:
        a.set_xticks(x, [r["uav_id"] for r in rows])
    fig.tight_layout()
    fig.savefig(RESULTS / "gae_table1.png", dpi=120)


if __name__ == "__main__":
    main()
