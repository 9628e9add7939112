"""Does a batch of query vectors cost Milvus Lite less per vector than one search each?

The QA agent's plan depends on the answer: if one search of three vectors cost about one
search of one, asking every planned rephrasing at once would be free; if it costs about three,
only the rounds actually used should be searched. This harness answers it on the memory
``benchmarks/city_scale_ask.py`` builds (``--data``, kept between runs, prefix ``cityask``):
raw pymilvus searches of 1, 2 and 3 stored vectors at k = 5 and k = 200, interleaved, with
the Milvus Lite server's CPU time from ``/proc`` (10 ms ticks: sums over ``--repeat`` calls).

    python -m benchmarks.lite_batch_cost --data /tmp/city-mem --repeat 20 --out r.json
    python -m benchmarks.lite_batch_cost --data /tmp/city-mem --blas-threads 0 1 0 1  # BLAS A/B
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.city_scale import cpu_s, percentile  # noqa: E402
from services.memory.client import connect  # noqa: E402
from services.memory.rows import output_fields  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.memory.store import MemoryStore  # noqa: E402

PREFIX = "cityask"


def measure(data_dir: Path, *, repeat: int, blas_threads: int) -> dict[str, Any]:
    """One server on ``data_dir`` with ``blas_threads``: server CPU and wall of each kind."""
    server = MilvusLiteServer(data_dir=data_dir, port=free_port(), blas_threads=blas_threads)
    server.start(timeout_s=300)
    cells: dict[str, dict[str, list[float]]] = {}
    try:
        store = MemoryStore(connect(uri=server.uri, timeout_s=300.0), dim=384, prefix=PREFIX,
                            timeout_s=300.0)  # fmt: skip
        store.ensure_collections()  # loads the kept collection
        name = store.name("global")
        rows = store.count("global")
        fields = output_fields(store._layout(name), with_id=False)
        got = store.client.query(name, filter="id <= 60", output_fields=["embedding"], limit=60)
        vecs = [list(map(float, r["embedding"])) for r in got]
        pid = server.process.pid  # type: ignore[union-attr]
        plan = [(nq, k) for k in (5, 200) for nq in (1, 2, 3)]
        for nq, k in plan:  # warm-up: the dedup cache of the sealed segments, imports
            store.client.search(name, data=vecs[:nq], anns_field="embedding", limit=k,
                                output_fields=fields)  # fmt: skip
        rng = np.random.default_rng(0)
        for i in range(repeat):
            for nq, k in [plan[j] for j in rng.permutation(len(plan))]:  # interleaved
                data = [vecs[(i * 3 + j) % len(vecs)] for j in range(nq)]
                w0, m0 = time.perf_counter(), cpu_s(pid)
                store.client.search(name, data=data, anns_field="embedding", limit=k,
                                    output_fields=fields)  # fmt: skip
                cell = cells.setdefault(f"nq{nq}_k{k}", {"wall": [], "cpu": []})
                cell["wall"].append((time.perf_counter() - w0) * 1000)
                cell["cpu"].append((cpu_s(pid) - m0) * 1000)
    finally:
        server.stop()
    return {
        "rows": rows,
        "blas_threads": blas_threads,
        "load_avg": os.getloadavg(),
        "cells": {
            key: {
                "server_cpu_ms_per_call": round(sum(c["cpu"]) / len(c["cpu"]), 1),
                "server_cpu_ms_per_vector": round(
                    sum(c["cpu"]) / len(c["cpu"]) / int(key[2 : key.index("_")]), 1
                ),
                "wall_p50_ms": round(percentile(c["wall"], 50), 1),
            }
            for key, c in sorted(cells.items())
        },
    }


def main(argv: list[str] | None = None) -> int:
    """Time raw searches of 1-3 vectors at two k, print server CPU ms per call and per vector."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="city_scale_ask's Milvus Lite dir")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument(
        "--blas-threads", type=int, nargs="+", default=[1],
        help="one server per value, in this order (0: the BLAS default, a thread per core)",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    runs = []
    for n in args.blas_threads:
        runs.append(measure(args.data, repeat=args.repeat, blas_threads=n))
        print(json.dumps(runs[-1], indent=1), flush=True)
    summary = {"repeat": args.repeat, "runs": runs}
    if args.out:
        args.out.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
