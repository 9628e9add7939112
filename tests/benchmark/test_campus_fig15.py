"""``laqa bench --figure 15`` (campus pilot ratio): the reliability rule, key-frame pilots, and
one tiny end-to-end run (real Milvus Lite, embedder, GAE exams and /ask)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks.campus_fig15 import FIG15_BLOCK, RATIOS, SAMPLINGS, _plot, summarise
from benchmarks.campus_setup import check_campus_seeds
from benchmarks.prereg import SeedBlockRefused
from benchmarks.trial_steps import keyframe_pilots
from tests.benchmark.test_campus import REPO, _bench


def _run(spearman: float, regret: float, *, ties: bool = False) -> dict:
    exams = [
        {"sampling": s, "ratio": r, "spearman": spearman, "regret_points": regret}
        for s in SAMPLINGS
        for r in RATIOS
    ]
    return {"reference_ties": ties, "exams": exams}


def test_reliable_needs_both_spearman_and_regret_and_ties_leave_spearman() -> None:
    rows = summarise([_run(1.0, 0.0), _run(1.0, 10.0)])  # mean regret 5: reliable
    assert all(r["reliable"] and r["spearman"].n == 2 for r in rows)
    rows = summarise([_run(1.0, 0.0), _run(-1.0, 0.0, ties=True)])  # the tied trial is left out
    assert all(r["reliable"] and r["spearman"].n == 1 and r["regret"].n == 2 for r in rows)
    rows = summarise([_run(1.0, 0.0), _run(0.0, 0.0)])  # mean Spearman 0.5
    assert not any(r["reliable"] for r in rows)
    rows = summarise([_run(1.0, 6.0)])
    assert not any(r["reliable"] for r in rows)


def test_plot_draws_when_every_trial_is_tied(tmp_path: Path) -> None:
    """All references tied: no Spearman point at all, and the figure is still written."""
    rows = summarise([_run(1.0, 0.0, ties=True)])
    assert all(r["spearman"].n == 0 for r in rows)
    _plot(rows, 1, tmp_path / "fig15.png")
    assert (tmp_path / "fig15.png").stat().st_size > 10_000


def test_fig15_block_is_refused_without_confirm_and_preregistered() -> None:
    with pytest.raises(SeedBlockRefused):
        check_campus_seeds(range(FIG15_BLOCK.start, FIG15_BLOCK.start + 2), confirm=False)
    assert "7260–7279" in (REPO / "benchmarks" / "prereg.md").read_text()


def test_keyframe_pilots_skip_repeated_views() -> None:
    """Novelty key frames take each distinct caption before any repeat of one."""
    caps = ["a road"] * 6 + ["a red car on a road"] * 3 + ["a tree"] + ["a road"] * 5
    frames = [
        SimpleNamespace(index=i, time=0.1 * i, pose=(i, 0, 50, 0, 0, 0), caption=c)
        for i, c in enumerate(caps)
    ]
    vocab = sorted(set(caps))

    class OneHot:
        def encode(self, texts: list[str]) -> np.ndarray:
            return np.eye(len(vocab))[[vocab.index(t) for t in texts]]

    picked = keyframe_pilots(SimpleNamespace(encoder=OneHot()), frames, count=3, ratio=None)
    assert sorted(f.caption for f in picked) == vocab
    assert [f.index for f in picked] == sorted(f.index for f in picked)


@pytest.mark.slow
def test_figure15_command_writes_every_sampler_and_ratio(tmp_path: Path) -> None:
    proc = _bench(
        tmp_path, "--figure", "15", "--seeds", "1", "--frames", "40", "--first-seed", "932"
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (run,) = json.loads((tmp_path / "fig15.json").read_text())["runs"]
    assert len(run["candidates"]) == 2 and not set(run["candidates"]) & set(run["m0"])
    got = {(e["sampling"], e["ratio"]) for e in run["exams"]}
    assert got == {(s, r) for s in SAMPLINGS for r in RATIOS}
    assert all(-1.0 <= e["spearman"] <= 1.0 and e["pick"] in run["candidates"]
               for e in run["exams"])  # fmt: skip
    assert all(e["regret_points"] >= 0.0 for e in run["exams"])
    md = (tmp_path / "fig15.md").read_text()
    assert "n = 1 trials" in md and "Smallest reliable ratio (keyframe)" in md
    assert (tmp_path / "fig15.png").stat().st_size > 10_000
