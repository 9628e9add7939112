"""``laqa bench --quick`` runs the plan ``docs/reproducing-the-paper.md`` states, and only
quick's sizes differ from the full bench (what a trial measures is the same)."""

from __future__ import annotations

import re
from pathlib import Path

from benchmarks.tables import Config, plan

DOC = Path(__file__).resolve().parents[2] / "docs" / "reproducing-the-paper.md"


def _documented() -> dict[str, int]:
    line = next(
        ln for ln in DOC.read_text().splitlines() if ln.startswith("- `--quick`: Town04 seeds")
    )
    m = re.search(
        r"Town04 seeds (\d+)–(\d+) .*?Table V seeds (\d+)–(\d+) .*?Table VI seed (\d+) at FW "
        r"(\d+) and (\d+) frames .*?: (\d+) trials",
        line,
    )
    assert m, line
    keys = ("t4_lo", "t4_hi", "t5_lo", "t5_hi", "t6_seed", "fw_a", "fw_b", "trials")
    return dict(zip(keys, map(int, m.groups()), strict=True))


def test_quick_plan_is_the_documented_one() -> None:
    d = _documented()
    p = plan(Config.make(seeds=None, quick=True, tables=None))
    assert p["town04_seeds"] == list(range(d["t4_lo"], d["t4_hi"] + 1))
    assert p["table5_seeds"] == list(range(d["t5_lo"], d["t5_hi"] + 1))
    assert p["table6_trials"] == [(d["t6_seed"], d["fw_a"]), (d["t6_seed"], d["fw_b"])]
    assert p["trials"] == d["trials"]


def test_quick_changes_sizes_only() -> None:
    quick = Config.make(seeds=None, quick=True, tables=None)
    full = Config.make(seeds=None, quick=False, tables=None)
    assert plan(full)["trials"] == 20 + 20 + 2 * 20  # Table III, V, VI's two other workloads
    same = ("town04_frames", "town05_frames", "perception", "town05_pacing", "town05_fill")
    assert all(getattr(quick, k) == getattr(full, k) for k in same)
    assert (quick.forecast_sigma_db, quick.check_backoff_db) == (
        full.forecast_sigma_db,
        full.check_backoff_db,
    )


def test_quick_counts_yield_to_explicit_ones() -> None:
    p = plan(Config.make(seeds=1, quick=True, tables=None, town05_seeds=1, table6_seeds=0))
    assert p["town04_seeds"] == [0] and p["table5_seeds"] == [0] and p["table6_trials"] == []
