"""The load test itself, briefly: a real all-in-one stack under /ask + batch ingestion +
/allocate at once for a few seconds, with zero errors and zero lost frames."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]


def test_load_smoke(milvus_server: Any, tmp_path: Path) -> None:
    cmd = [sys.executable, str(REPO / "benchmarks" / "load_test.py"), "--duration", "6"]
    cmd += ["--concurrency", "1", "--batch", "10", "--seed-uavs", "2", "--seed-frames", "20"]
    cmd += ["--milvus-uri", milvus_server.uri, "--json", "--results", str(tmp_path / "r.md")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=REPO)
    assert r.returncode == 0, f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["ok"] is True
    for name in ("ask", "ingest", "allocate"):
        e = res["endpoints"][name]
        assert e["requests"] > 0 and e["errors"] == 0, (name, e)
        assert e["p50_ms"] is not None and e["p99_ms"] >= e["p50_ms"]
    frames = res["frames"]
    assert frames["acked"] > 0 and frames["lost"] == 0
    assert frames["acked"] == frames["sent"] == frames["in_sql"] == frames["in_milvus"]
    # seeded frames plus the load's, every one with its vector and nothing else
    assert res["direct"] == {
        "frames": 2 * 20 + frames["acked"],
        "vectors": 2 * 20 + frames["acked"],
        "problems": 0,
        "unfinished": 0,
    }
    report = (tmp_path / "r.md").read_text()
    assert "| ask |" in report and "0 lost" in report
