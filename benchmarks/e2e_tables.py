"""End-to-end tables of the paper (III, V, VI) and Fig. 8 / Fig. 10, in process.

    python -m benchmarks.e2e_tables [--seeds N] [--quick] [--tables III V VI 8 10]

Same as ``laqa bench``; writes benchmarks/results/e2e_tables.md, e2e_results.json and PNGs.
Without Table III (e.g. ``--tables V VI 8 10``) the Town04 trials run Fig. 8 / Fig. 10 only
and the results go to e2e_tables_town05.md / .json (``--name`` overrides the stem), so a
Town05 run never overwrites the Town04 tables.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


def main() -> None:
    from benchmarks.tables import Config, run

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--town05-seeds", type=int, default=None, help="default: --seeds")
    p.add_argument("--first-seed", type=int, default=0, help="extend a run: seeds start here")
    p.add_argument(
        "--merge", type=Path, nargs="+", default=None, help="e2e_results.json files to combine"
    )
    p.add_argument("--quick", action="store_true")
    p.add_argument("--table", action="append", default=None, help="repeatable: III, V, ...")
    p.add_argument("--tables", nargs="+", default=None, help="several at once: V VI 8 10")
    p.add_argument("--name", default=None, help="output stem (default: see above)")
    p.add_argument(
        "--table6-seeds",
        type=int,
        default=None,
        help="seeds for Table VI's 1000/1500-frame rows (default: --town05-seeds)",
    )
    p.add_argument(
        "--no-diagnose",
        action="store_true",
        help="skip Table V's per-UAV marginal values (one QA set per UAV and seed)",
    )
    p.add_argument(
        "--town05-total-questions",
        type=int,
        default=None,
        help="Town05 exam budget L split as L_k ≈ L·η_k (default: 10 questions per UAV)",
    )
    p.add_argument(
        "--town05-pacing",
        choices=("planned", "flat"),
        default="planned",
        help="Town05 fast timescale: pace uploads by the planned channel (default) or evenly",
    )
    p.add_argument(
        "--town05-no-fill",
        action="store_true",
        help="MemCen's planned check adds no UAVs without value to its set",
    )
    p.add_argument(
        "--perception",
        choices=("vlm", "clean"),
        default="vlm",
        help="the simulator's caption model (default: VLM-like errors)",
    )
    p.add_argument(
        "--confirm",
        action="store_true",
        help="allow the pre-registered confirmatory seeds (benchmarks/prereg.md)",
    )
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    a = p.parse_args()
    if a.merge:
        from benchmarks.merge_runs import merge

        print(merge(a.out, a.merge, name=a.name)["markdown"])
        return
    tables = (a.table or []) + (a.tables or []) or None
    config = Config.make(
        seeds=a.seeds,
        quick=a.quick,
        tables=tables,
        town05_seeds=a.town05_seeds,
        first_seed=a.first_seed,
        name=a.name,
        diagnose=not a.no_diagnose,
        table6_seeds=a.table6_seeds,
        town05_total_questions=a.town05_total_questions,
        town05_pacing=a.town05_pacing,
        town05_fill=not a.town05_no_fill,
        perception=a.perception,
        confirm=a.confirm,
    )
    config.command = "python -m benchmarks.e2e_tables " + " ".join(sys.argv[1:])
    from benchmarks.tables import SeedBlockRefused

    try:
        result = run(a.out, config, say=lambda m: print(m, flush=True))
    except SeedBlockRefused as e:
        p.error(str(e))
    print(result["markdown"])


if __name__ == "__main__":
    main()
