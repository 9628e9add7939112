"""Read a run's results JSON back, and combine several runs' seeds into one set of tables."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.tables import Collected, Config, _town04_done, write
from demo.evaluation import MethodResult


def load(path: Path) -> tuple[Collected, dict[str, Any]]:
    """A run's ``e2e_results.json`` back as :class:`Collected` (and its config dict)."""
    raw = json.loads(Path(path).read_text())

    def runs(rows: list[list[dict[str, Any]]]) -> list[list[MethodResult]]:
        return [[MethodResult(**m) for m in run] for run in rows]

    c = Collected(
        table3=runs(raw.get("table3", [])),
        table5=runs(raw.get("table5", [])),
        table5_details=raw.get("table5_details", []),
        table5_diag=raw.get("table5_diag", []),
        table6={int(w): runs(v) for w, v in raw.get("table6", {}).items()},
        # older files hold the per-μ points only, as a list per seed
        region=[r if isinstance(r, dict) else {"points": r} for r in raw.get("region", [])],
        psum=[
            {float(p): [MethodResult(**m) for m in rows] for p, rows in run.items()}
            for run in raw.get("psum", [])
        ],
        receivers=[
            {rx: {float(t): v for t, v in d.items()} for rx, d in run.items()}
            for run in raw.get("receivers", [])
        ],
        fw_in_memcen=raw.get("fw_in_memcen", []),
        ceiling3=raw.get("ceiling3", []),
        ceiling5=raw.get("ceiling5", []),
        ceiling5_scene=raw.get("ceiling5_scene", []),
        timings=raw.get("timings_s", {}),
    )
    return c, raw.get("config", {})


def merge(out_dir: Path, paths: Sequence[Path], *, name: str | None = None) -> dict[str, Any]:
    """Concatenate the seeds of several runs (e.g. one extended with ``first_seed``) and write.

    Sections a run lacks (Fig. 8(b)–(d) from an older results file) are left out rather than
    shown over fewer seeds than the header says.
    """
    parts = [load(p) for p in paths]
    c = Collected()
    for part, _ in parts:
        c.table3 += part.table3
        c.table5 += part.table5
        c.table5_details += part.table5_details
        c.table5_diag += part.table5_diag
        for w, v in part.table6.items():
            c.table6.setdefault(w, []).extend(v)
        c.region += part.region
        c.psum += part.psum
        c.receivers += part.receivers
        c.fw_in_memcen += part.fw_in_memcen
        c.ceiling3 += part.ceiling3
        c.ceiling5 += part.ceiling5
        c.ceiling5_scene += part.ceiling5_scene
        for k, v in part.timings.items():
            if k in ("town04", "town05", "total"):
                c.timings[k] = c.timings.get(k, 0.0) + float(v)
    loads = [p.timings.get("load_avg_1min_start", 0.0) for p, _ in parts]
    c.timings["load_avg_1min_start"] = float(np.mean(loads)) if loads else 0.0
    c.timings["load_avg_1min_end"] = float(parts[-1][0].timings.get("load_avg_1min_end", 0.0))
    if len(c.psum) != _town04_done(c):
        c.psum = []
    if len(c.ceiling3) != len(c.table3):
        c.ceiling3 = []
    if len(c.ceiling5) != len(c.table5):
        c.ceiling5 = []
    if len(c.table5_details) != len(c.table5):
        c.table5_details = []
    if len(c.table5_diag) != len(c.table5):
        c.table5_diag = []
    cfg = Config(
        seeds=_town04_done(c),
        town05_seeds=len(c.table5),
        tables=tuple(sorted({t for _, k in parts for t in k.get("tables", [])})),
        name=name,
        command=" + ".join(k.get("command", "") for _, k in parts if k.get("command")),
        # runs from before these options paced evenly and filled nothing
        town05_pacing=parts[0][1].get("town05_pacing", "flat") if parts else "planned",
        town05_fill=bool(parts[0][1].get("town05_fill", False)) if parts else True,
        # runs from before issue 18 used the clean captioner and recorded no commit
        perception=" + ".join(sorted({k.get("perception", "clean") for _, k in parts})),
        confirm=bool(parts) and all(k.get("confirm", False) for _, k in parts),
        # runs from before the check's backoff replayed on the forecast as given
        check_backoff_db=float(parts[0][1].get("check_backoff_db", 0.0)) if parts else 0.0,
        git_commit=" + ".join(dict.fromkeys(k.get("git_commit") or "unknown" for _, k in parts)),
    )
    return write(out_dir, c, cfg)
