"""The benchmark commands the docs give run as written from a checkout.

``python benchmarks/x.py`` puts ``benchmarks/`` first on ``sys.path``, so its ``from services
...`` imports fail (the editable install maps the packages under ``laqa.``); ``python -m
benchmarks.x`` from the repository root works. Every doc names the second form, and every
module it names has a ``__main__`` guard.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TEXTS = [
    REPO / "README.md",
    *sorted((REPO / "docs").glob("*.md")),
    *sorted((REPO / "benchmarks").glob("*.py")),
    *sorted((REPO / "examples").rglob("*.py")),
    *sorted((REPO / "examples").rglob("*.md")),
]


def test_no_doc_runs_a_benchmark_by_its_path() -> None:
    bad = [
        f"{p.relative_to(REPO)}: {m.group(0)}"
        for p in TEXTS
        for m in re.finditer(r"python3? benchmarks/\w+\.py", p.read_text())
    ]
    assert not bad, "use `python -m benchmarks.NAME`: " + "; ".join(bad)


def test_every_benchmark_module_a_doc_runs_has_a_main() -> None:
    named = {
        m.group(1)
        for p in TEXTS
        for m in re.finditer(r"python3? -m benchmarks\.(\w+)", p.read_text())
    }
    assert named, "the docs name no benchmark command: the pattern is stale"
    missing = sorted(
        n
        for n in named
        if not (REPO / "benchmarks" / f"{n}.py").is_file()
        or '__name__ == "__main__"' not in (REPO / "benchmarks" / f"{n}.py").read_text()
    )
    assert not missing, f"no runnable module benchmarks.{missing}"
