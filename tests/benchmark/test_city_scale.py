"""The city-scale benchmark's smoke mode: a stream of two passes over a small scenario goes in
over HTTP with nothing lost, the second pass never reaches the model, and /ask answers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from simulator.generate import generate_scenario

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_smoke_two_passes_all_stored_second_pass_cached(tmp_path: Path) -> None:
    sc = generate_scenario("town04", seed=0, n_uavs=2, frames_per_uav=100)
    distinct = {f.caption for f in sc.frames}
    frames = 2 * len(sc.frames)
    cmd = [sys.executable, "benchmarks/city_scale.py", "--frames", str(frames), "--uavs", "2"]
    cmd += ["--frames-per-uav", "100", "--batch", "100", "--questions", "4", "--warmup", "0"]
    cmd += ["--progress-s", "1", "--out", str(tmp_path)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run(  # noqa: S603
        cmd,
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "ingested" in proc.stderr  # progress lines when stderr is not a terminal
    result = json.loads((tmp_path / f"city_scale_{frames}.json").read_text())
    assert result["nothing_lost"] and result["counts"]["milvus_vectors"] == frames
    # The upload's lookups: each distinct caption misses once; the second pass is all hits.
    assert result["cache"]["miss"] == len(distinct)
    assert result["cache"]["hit"] == frames - len(distinct)
    assert result["ask"]["errors"] == 0 and result["ask"]["p50_ms"] > 0
    assert result["ratios"]["ingest_over_raw_embedding"] > 0


@pytest.mark.slow
def test_smoke_keyframes_invariant(tmp_path: Path) -> None:
    """With the keyframe policy on, SQL rows = frames sent = keyframe vectors + folded rows."""
    cmd = [sys.executable, "benchmarks/city_scale.py", "--frames", "200", "--uavs", "2"]
    cmd += ["--frames-per-uav", "100", "--batch", "100", "--questions", "2", "--warmup", "0"]
    cmd += ["--keyframes", "on", "--out", str(tmp_path)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run(  # noqa: S603
        cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((tmp_path / "city_scale_200_keyframes.json").read_text())
    k = result["counts"]
    assert result["nothing_lost"] and k["sql_rows"] == 200
    assert k["sql_stored"] == k["milvus_vectors"] and k["sql_folded"] > 0
    assert k["sql_stored"] + k["sql_folded"] == 200
