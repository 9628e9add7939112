"""Open-world ``/ask`` accuracy per family, the confidently-wrong rate, and /ask latency.

For each (preset, seed): generate the scenario with onboard-detector boxes, store every frame in
a real Milvus Lite server (boxes projected onto the ground as ingestion does), ask the questions
of :mod:`simulator.questions_open` (every family, several phrasing styles) through the very
agent ``/ask`` runs (extractive backend, no language model), and judge each answer with
``services.qa.scoring.judge_open``. Ground truth is used by the judge alone.

Seeds are split before measuring (docs/qa.md): ``dev`` 0–2 (used while writing the parser and the
families), ``calibration`` 10–11 (``--calibrate`` fits the isotonic confidence map and the
``unknown`` threshold on these, written to ``services/qa/calibration.json``), ``report`` 20–22
(the numbers reported; never looked at while developing), ``confirm`` 30–32 (a fresh check
once changes prompted by a report run are final).

    python -m benchmarks.qa_open --split report [--presets town05 campus] [--out DIR]
    python -m benchmarks.qa_open --split calibration --calibrate
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

import numpy as np  # noqa: E402

SPLITS = {
    "dev": [0, 1, 2], "calibration": [10, 11], "report": [20, 21, 22],
    "confirm": [30, 31, 32],  # looked at once, after the changes a report run prompted
}  # fmt: skip
PRESETS = ("town05", "campus")
FRAMES_PER_UAV = {"town05": 240, "campus": 360, "town04": 200}
TARGET_CONFIDENTLY_WRONG = 0.04  # the threshold keeps calibration seeds under this (target 5 %)


def bootstrap(values: list[float], *, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean."""
    if not values:
        return (float("nan"), float("nan"))
    arr = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    means = arr[rng.integers(0, len(arr), size=(n, len(arr)))].mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def _store(scenario: Any, store: Any, embedder: Any) -> None:
    from benchmarks.qa_accuracy import embed_unique, frame_detections
    from services.memory.schemas import MemoryRecord

    frames = [f for f in scenario.frames if f.caption]
    vecs = embed_unique(embedder, [f.caption for f in frames])
    records = [
        MemoryRecord.from_pose(
            id=i + 1, uav_id=f.uav_id, round=0, frame_index=f.index, time=f.time, pose=f.pose,
            caption=f.caption, embedding=vecs[i], detections=frame_detections(scenario, f),
        )
        for i, f in enumerate(frames)
    ]  # fmt: skip
    store.upsert("global", records)


def run_seed(
    preset: str,
    seed: int,
    *,
    client: Any,
    embedder: Any,
    per_family: int,
    unknown_below: float | None,
) -> list[dict[str, Any]]:
    """Every open question of one scenario, answered and judged."""
    from services.memory.retriever import MemoryRetriever
    from services.memory.store import MemoryStore
    from services.qa.agent import answer_question
    from services.qa.instances import FrameInstances
    from services.qa.lexicon import default_lexicon
    from services.qa.scoring import judge_open
    from simulator.generate import generate_scenario
    from simulator.questions_open import make_open_questions

    scenario = generate_scenario(
        preset, seed=seed, frames_per_uav=FRAMES_PER_UAV[preset], detections=True
    )
    store = MemoryStore(client, dim=embedder.dim, prefix="qo" + uuid.uuid4().hex[:10])
    store.ensure_collections()
    try:
        _store(scenario, store, embedder)
        retriever = MemoryRetriever(store, embedder)
        rows = []
        for q in make_open_questions(scenario, seed=seed, per_family=per_family):
            t0 = time.perf_counter()
            objects = FrameInstances(retriever, default_lexicon())  # as /ask without an index
            res = answer_question(
                retriever, q.question, unknown_below=unknown_below, objects=objects
            )
            ms = (time.perf_counter() - t0) * 1000
            pred = res.as_dict()
            guess = res.best_guess or {}
            ok = judge_open(q.family, q.expected, pred)
            would = judge_open(q.family, q.expected, {**pred, **guess}) if guess else ok
            raw = guess.get("raw", res.confidence)
            rows.append({
                "preset": preset, "seed": seed, "family": q.family, "style": q.style,
                "question": q.question, "type": res.type, "answer": res.answer,
                "correct": bool(ok), "would_be_correct": bool(would),
                "confidence": res.confidence, "raw": raw, "ms": round(ms, 2),
                "expected": q.expected,
            })  # fmt: skip
        return rows
    finally:
        store.drop_collections()


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Accuracy per family and style with bootstrap intervals; confidently wrong; latency."""
    by: dict[str, list[float]] = defaultdict(list)
    by_style: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        by[r["family"]].append(float(r["correct"]))
        by_style[r["style"]].append(float(r["correct"]))
    families = {
        f: {"n": len(v), "accuracy": float(np.mean(v)), "ci95": bootstrap(v)}
        for f, v in sorted(by.items())
    }
    allv = [float(r["correct"]) for r in rows]
    cw = [float(r["type"] != "unknown" and not r["correct"]) for r in rows]
    ms = [r["ms"] for r in rows]
    return {
        "n": len(rows),
        "overall": {"accuracy": float(np.mean(allv)) if allv else float("nan"),
                    "ci95": bootstrap(allv)},
        "macro_accuracy": float(np.mean([v["accuracy"] for v in families.values()])),
        "families": families,
        "styles": {s: {"n": len(v), "accuracy": float(np.mean(v))}
                   for s, v in sorted(by_style.items())},
        "confidently_wrong": {"rate": float(np.mean(cw)) if cw else float("nan"),
                              "ci95": bootstrap(cw)},
        "unknown_rate": float(np.mean([r["type"] == "unknown" for r in rows])) if rows else 0.0,
        "latency_ms": {"p50": statistics.median(ms) if ms else None,
                       "p99": float(np.percentile(ms, 99)) if ms else None},
    }  # fmt: skip


MIN_FAMILY_ROWS = 15  # a parsed family with fewer calibration answers uses the pooled map


def answer_family(question: str | None) -> str | None:
    """The family the service parses from a question (what it calibrates by; no ground truth)."""
    if not question:
        return None
    from services.qa.parser import parse_question

    return str(parse_question(question).family)


def _isotonic(raw: np.ndarray, ok: np.ndarray) -> dict[str, list[float]]:
    from sklearn.isotonic import IsotonicRegression

    iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip").fit(raw, ok)
    return {
        "raw": [float(x) for x in iso.X_thresholds_],
        "calibrated": [float(y) for y in iso.y_thresholds_],
    }


def calibrated_rows(rows: list[dict[str, Any]], table: dict[str, Any]) -> np.ndarray:
    """Each row's calibrated confidence under ``table``, as ``confidence.finalise`` gives it."""
    from services.qa.confidence import apply_table

    return np.array([
        apply_table(table, float(r["raw"] or 0.0), answer_family(r.get("question")))
        for r in rows
    ])  # fmt: skip


def calibrate(rows: list[dict[str, Any]], path: Path) -> dict[str, Any]:
    """Isotonic maps raw → P(correct), one per parsed family with at least
    :data:`MIN_FAMILY_ROWS` answers and a pooled one, and the lowest threshold keeping
    confidently wrong low (rule unchanged: the most answered right with confidently wrong
    ≤ :data:`TARGET_CONFIDENTLY_WRONG` on these rows)."""
    raw = np.array([float(r["raw"] or 0.0) for r in rows])
    ok = np.array([float(r["would_be_correct"]) for r in rows])
    keys = [answer_family(r.get("question")) for r in rows]
    families = {}
    for fam in sorted({k for k in keys if k}):
        idx = [i for i, k in enumerate(keys) if k == fam]
        if len(idx) >= MIN_FAMILY_ROWS:
            families[fam] = _isotonic(raw[idx], ok[idx])
    pooled = _isotonic(raw, ok)
    cal = calibrated_rows(rows, {**pooled, "families": families})
    best = (1.0, -1.0)
    for t in sorted(set(np.round(cal, 4))) + [1.01]:
        answered = cal >= t
        wrong = float(np.mean(answered & (ok < 0.5)))
        acc = float(np.mean(answered & (ok > 0.5)))
        if wrong <= TARGET_CONFIDENTLY_WRONG and acc > best[1]:
            best = (float(t), acc)
    table = {
        **pooled,
        "families": families,
        "unknown_below": round(best[0], 4),
        "fitted_on": sorted({(r["preset"], r["seed"]) for r in rows}),
        "n": len(rows),
        "target_confidently_wrong": TARGET_CONFIDENTLY_WRONG,
        "feasible": best[1] > 0,  # some threshold answers anything within the target
    }
    if table["feasible"]:  # an "answer nothing" threshold is reported, never shipped
        path.write_text(json.dumps(table, indent=1) + "\n")
    return table


def markdown(summary: dict[str, Any], split: str, seeds: list[int], presets: list[str]) -> str:
    lines = [
        f"### Open-world /ask, {split} seeds {seeds} × {presets} (extractive, no LLM)",
        "",
        "| family | n | accuracy | 95 % CI |",
        "|---|---:|---:|---|",
    ]
    for f, v in summary["families"].items():
        lo, hi = v["ci95"]
        lines.append(f"| {f} | {v['n']} | {v['accuracy']:.1%} | {lo:.1%} – {hi:.1%} |")
    o = summary["overall"]
    cw = summary["confidently_wrong"]
    lines += [
        f"| **all** | {summary['n']} | **{o['accuracy']:.1%}** | {o['ci95'][0]:.1%} – "
        f"{o['ci95'][1]:.1%} |",
        "",
        f"Confidently wrong: {cw['rate']:.1%} (95 % CI {cw['ci95'][0]:.1%} – {cw['ci95'][1]:.1%});"
        f" unknown: {summary['unknown_rate']:.1%}; /ask p50 {summary['latency_ms']['p50']:.0f} ms,"
        f" p99 {summary['latency_ms']['p99']:.0f} ms (in process, small memory).",
    ]
    return "\n".join(lines)


def run(
    *, split: str = "report", presets: list[str] | None = None, per_family: int = 5,
    out: Path | None = None, calibrate_to: Path | None = None, say: Any = print,
) -> dict[str, Any]:  # fmt: skip
    """Run one split; returns the summary (and writes JSON / Markdown under ``out``)."""
    from services.config import Settings
    from services.embedding import get_embedder
    from services.memory.client import connect
    from services.memory.server import MilvusLiteServer, free_port
    from services.qa import confidence as conf

    presets = list(presets or PRESETS)
    seeds = SPLITS[split]
    if calibrate_to is not None:
        conf.CALIBRATION_FILE = Path(tempfile.gettempdir()) / "laqa-no-calibration.json"
        conf._table.cache_clear()
    embedder = get_embedder(Settings())  # the API process's embedder (torch threads included)
    data = Path(tempfile.mkdtemp(prefix="laqa-qa-open-"))
    rows: list[dict[str, Any]] = []
    try:
        with MilvusLiteServer(data_dir=data / "milvus", port=free_port()) as server:
            client = connect(uri=server.uri)
            for preset in presets:
                for seed in seeds:
                    say(f"{preset} seed {seed}…")
                    rows += run_seed(
                        preset, seed, client=client, embedder=embedder, per_family=per_family,
                        unknown_below=0.0 if calibrate_to is not None else None,
                    )  # fmt: skip
    finally:
        shutil.rmtree(data, ignore_errors=True)
    summary = summarise(rows)
    result: dict[str, Any] = {"split": split, "seeds": seeds, "presets": presets, **summary}
    if calibrate_to is not None:
        result["calibration"] = calibrate(rows, calibrate_to)
    result["markdown"] = markdown(summary, split, seeds, presets)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / f"qa_open_{split}.json").write_text(
            json.dumps({**result, "rows": rows}, indent=1, default=str)
        )
        (out / f"qa_open_{split}.md").write_text(result["markdown"] + "\n")
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", choices=sorted(SPLITS), default="report")
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--per-family", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--calibrate", action="store_true", help="fit confidence on this split")
    args = ap.parse_args()
    from services.qa.confidence import CALIBRATION_FILE

    result = run(
        split=args.split, presets=args.presets, per_family=args.per_family, out=args.out,
        calibrate_to=CALIBRATION_FILE if args.calibrate else None,
    )  # fmt: skip
    print(result["markdown"])


if __name__ == "__main__":
    main()
