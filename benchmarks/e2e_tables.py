"""End-to-end tables of the paper (III, V, VI) and Fig. 8 / Fig. 10, in process.

    python benchmarks/e2e_tables.py [--seeds N] [--quick] [--table III --table V ...]

Same as ``laqa bench``; writes benchmarks/results/e2e_tables.md, e2e_results.json and PNGs.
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
    from services.benchmark.tables import Config, run

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--town05-seeds", type=int, default=None, help="default: --seeds")
    p.add_argument("--first-seed", type=int, default=0, help="extend a run: seeds start here")
    p.add_argument(
        "--merge", type=Path, nargs="+", default=None, help="e2e_results.json files to combine"
    )
    p.add_argument("--quick", action="store_true")
    p.add_argument("--table", action="append", default=None)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    a = p.parse_args()
    if a.merge:
        from services.benchmark.tables import merge

        print(merge(a.out, a.merge)["markdown"])
        return
    config = Config.make(
        seeds=a.seeds,
        quick=a.quick,
        tables=a.table,
        town05_seeds=a.town05_seeds,
        first_seed=a.first_seed,
    )
    result = run(a.out, config, say=lambda m: print(m, flush=True))
    print(result["markdown"])


if __name__ == "__main__":
    main()
