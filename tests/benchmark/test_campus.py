"""``laqa bench --table VII`` / ``--figure 14`` (campus, paper §VI): seed blocks, overlaps, and
one tiny end-to-end run of each command (real Milvus Lite, embedder, GAE exam and /ask)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.campus import TABLE7_BLOCK
from benchmarks.campus_fig14 import semantic_overlap, trajectory_overlap
from benchmarks.campus_setup import check_campus_seeds
from benchmarks.prereg import SeedBlockRefused

REPO = Path(__file__).resolve().parents[2]


def test_campus_blocks_need_confirm_and_are_preregistered() -> None:
    check_campus_seeds(range(100, 103), confirm=False)
    blocks = (range(TABLE7_BLOCK.start, TABLE7_BLOCK.start + 2), range(7050, 7051), [7300, 7319])
    check_campus_seeds([7400], confirm=False)
    for seeds in blocks:
        with pytest.raises(SeedBlockRefused, match="--confirm"):
            check_campus_seeds(seeds, confirm=False)
        check_campus_seeds(seeds, confirm=True)
    text = (REPO / "benchmarks" / "prereg.md").read_text()
    assert "7200–7219" in text and "H7" in text and "7220–7239" in text and "7300–7319" in text


def test_overlaps_count_shares_of_the_candidate() -> None:
    ref = np.array([[0.0, 0.0], [10.0, 0.0]])
    xy = np.array([[0.0, 4.0], [10.0, 6.0], [50.0, 0.0], [9.0, 0.0]])
    assert trajectory_overlap(ref, xy, radius_m=5.0) == pytest.approx(0.5)
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([[2.0, 0.1], [1.0, 1.0], [-1.0, 0.0]])  # cosines 0.999, 0.707, -1
    assert semantic_overlap(a, b, threshold=0.9) == pytest.approx(1 / 3)
    assert semantic_overlap(a, b[:0]) == 0.0


def _bench(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")}
    env["HF_HUB_OFFLINE"] = "1"
    env["LAQA_BENCH_EMBEDDING_CACHE"] = "off"  # see tests/conftest.py
    return subprocess.run(  # noqa: S603
        [sys.executable, "-m", "cli.main", "bench", *args, "--out", str(tmp_path)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=580,
    )


@pytest.mark.slow
def test_table7_command_prints_every_row_with_n(tmp_path: Path) -> None:
    refused = _bench(tmp_path, "--table", "VII", "--seeds", "1", "--first-seed", "7200")
    assert refused.returncode != 0 and "--confirm" in refused.stdout + refused.stderr
    proc = _bench(
        tmp_path, "--table", "VII", "--seeds", "1", "--frames", "40", "--first-seed", "930"
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    md = (tmp_path / "table7.md").read_text()
    for name in ("Remember", "SenCen", "ComCen", "FairCen", "MemCen"):
        assert f"| {name} |" in md
    assert "n = 1 trials" in md and "descriptive only" in md
    (trial,) = json.loads((tmp_path / "table7.json").read_text())["trials"]
    rows = {r["name"]: r for r in trial["rows"]}
    assert rows["Remember"]["selected"] == [] and rows["Remember"]["sum_qom"] == 0.0
    assert set(rows["MemCen"]["selected"]) <= set(trial["qoms"]) - set(trial["m0"])
    assert set(rows["MemCen"]["per_type"]) == {"yes_no", "where"}


@pytest.mark.slow
def test_figure14_command_writes_matrices_overlaps_and_ablation(tmp_path: Path) -> None:
    proc = _bench(
        tmp_path, "--figure", "14", "--seeds", "1", "--frames", "40", "--first-seed", "931"
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (run,) = json.loads((tmp_path / "fig14.json").read_text())["runs"]
    assert set(run["qom"]) == {"uav-01", "uav-02", "uav-03"}
    assert all(m0 not in row and len(row) == 2 for m0, row in run["qom"].items())
    ab = run["ablation"]
    assert {r["uav"] for r in ab["rows"]} == {"uav-02", "uav-03"}
    assert all(0.0 <= r["semantic_overlap"] <= 1.0 for r in ab["rows"])
    assert ab["pick"] in (None, "uav-02", "uav-03")
    assert (tmp_path / "fig14.png").stat().st_size > 10_000
    assert "n = 1 scenarios" in (tmp_path / "fig14.md").read_text()
