"""Time and peak memory of generating the paper-sized Town04 scenario (issue 3).

town04, 10 UAVs x 1050 frames = 10,500 frames with captions, observations, channels (N = 256)
and the 30-question set, written to a temporary directory (no images). Targets: < 30 s wall
time and < 2 GB peak RSS. The generation runs in a child process so its peak RSS is its own,
not this script's; ``--repeat`` reports the best and the median of several runs.

    python -m benchmarks.simulate_speed [--scenario town04] [--uavs 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, resource, sys, tempfile, time
t0 = time.perf_counter()
from simulator.service import simulate
t_import = time.perf_counter() - t0
with tempfile.TemporaryDirectory() as d:
    t1 = time.perf_counter()
    sc = simulate(sys.argv[1], d + "/sc", seed=int(sys.argv[3]), n_uavs=int(sys.argv[2]),
                  draw_map=False)
    wall = time.perf_counter() - t1
    size = sum(p.stat().st_size for p in __import__("pathlib").Path(d, "sc").rglob("*")
               if p.is_file())
    # baseline measured in the same run: only serialising the finished scenario again
    from simulator.scenario import write_scenario
    t2 = time.perf_counter()
    write_scenario(sc, d + "/again")
    write_s = time.perf_counter() - t2
rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"wall_s": wall, "write_s": write_s, "import_s": t_import,
                  "peak_rss_mb": rss_kb / 1024, "frames": len(sc.frames),
                  "questions": len(sc.questions),
                  "observations": len(sc.observations), "bytes": size}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="town04")
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    runs = []
    for i in range(args.repeat):
        out = subprocess.run(
            [sys.executable, "-c", CHILD, args.scenario, str(args.uavs), str(args.seed + i)],
            capture_output=True,
            text=True,
            cwd=root,
            check=True,
        )
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    walls = [r["wall_s"] for r in runs]
    rss = max(r["peak_rss_mb"] for r in runs)
    r0 = runs[0]
    load = os.getloadavg()[0]
    print(
        f"scenario {args.scenario}, {args.uavs} UAVs: {r0['frames']} frames, "
        f"{r0['observations']} observations, {r0['questions']} questions, "
        f"{r0['bytes'] / 1e6:.1f} MB on disk"
    )
    print(
        f"wall time (generate + write, no images): best {min(walls):.2f} s, "
        f"median {statistics.median(walls):.2f} s over {len(walls)} runs (target < 30 s)"
    )
    ws = statistics.median(r["write_s"] for r in runs)
    print(
        f"baseline (re-writing the finished files only): {ws:.2f} s -> generation costs "
        f"{statistics.median(walls) / ws:.1f}x plain serialisation"
    )
    print(f"peak RSS: {rss:.0f} MB (target < 2048 MB); import time {r0['import_s']:.2f} s")
    print(f"machine load (1-min average) {load:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
