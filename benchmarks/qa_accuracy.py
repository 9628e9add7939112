"""QA accuracy per question type on simulator scenarios: full memory vs M0 only (Remember).

For each Town04 seed: generate the scenario with onboard-detector boxes, store every frame in a
real Milvus Lite server (the initial-memory UAVs as round 0 = M0, the others as round 1; each
frame's boxes projected onto the ground with ``services.qa.projection``, as ingestion does),
then answer the scenario's questions with the extractive agent — the same code path as ``/ask``
— over three views: the full memory without detections (``where`` from the observer's pose),
the full memory with detections (``where`` from projected boxes), and M0 only. Judged with
``services.qa.scoring`` (OpenMAMS-style: presence exact, where within 50 m in x–y, which as a
subset of the true observers, when within a sighting window ± 5 s); ``which_exact`` also asks
for the exact set of reporting UAVs. The agent sees only the memory; ground truth is used by
the judge alone.

``--frame-stride N`` stores only every N-th frame of each UAV: a sparse world (a low capture
rate, or a fast UAV) where an object is in view in one stored frame or a few. Questions about
objects that no stored frame shows are dropped, and the expected observers and sighting windows
are recomputed from the stored frames, so every question stays answerable. ``when`` questions
come with the presets whose question sets have them (town05, campus; town04 and gae5 have none).

    python -m benchmarks.qa_accuracy --seeds 0 1 2 [--preset town05] [--frames-per-uav 300]
        [--frame-stride 35] [--out DIR]

Prints a table and JSON; writes ``qa_accuracy.json`` and ``qa_accuracy.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402
from rich.table import Table  # noqa: E402

from services.embedding import Embedder  # noqa: E402
from services.memory.client import connect  # noqa: E402
from services.memory.retriever import MemoryRetriever  # noqa: E402
from services.memory.schemas import MemoryFilter, MemoryRecord  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.memory.store import MemoryStore  # noqa: E402
from services.qa.agent import answer_question  # noqa: E402
from services.qa.projection import camera_intrinsics, ground_detections  # noqa: E402
from services.qa.scoring import QUESTION_TYPES, accuracy_by_type, judge, position_error_m  # noqa: E402
from simulator.generate import generate_scenario  # noqa: E402
from simulator.questions import ground_truth_index  # noqa: E402

console = Console(stderr=True)


def embed_unique(embedder: Embedder, captions: list[str]) -> np.ndarray:
    """Embeddings for ``captions``, computing each distinct caption once."""
    uniq = list(dict.fromkeys(captions))
    vecs = embedder.encode(uniq)
    index = {c: i for i, c in enumerate(uniq)}
    return vecs[[index[c] for c in captions]]


def frame_detections(scenario, frame) -> list[dict]:
    """The frame's detector boxes as ingestion stores them: projected onto the ground."""
    if not frame.detections:
        return []
    cam = scenario.uav(frame.uav_id).camera
    if cam.panoramic:  # projected on board, as the simulated fleet uploads them
        from simulator.fleet import onboard_positions

        return ground_detections(onboard_positions(frame, cam).detections, frame.pose, None)
    intr = camera_intrinsics(dataclasses.asdict(cam))
    boxes = [{"label": d.label, "box": d.bbox} for d in frame.detections]
    return ground_detections(boxes, frame.pose, intr)


class WithoutDetections:
    """A retriever view whose hits carry no detections (the observer-pose baseline)."""

    def __init__(self, inner: MemoryRetriever) -> None:
        self.inner = inner

    @staticmethod
    def _strip(hits):
        return [dataclasses.replace(h, detections=()) for h in hits]

    def search_text(self, query, *, k):
        return self._strip(self.inner.search_text(query, k=k))

    def search_text_many(self, queries, *, k):
        return [self._strip(h) for h in self.inner.search_text_many(queries, k=k)]

    def search_position(self, xyz, *, k, radius_m=None):
        return self._strip(self.inner.search_position(xyz, k=k, radius_m=radius_m))

    def search_time(self, t0, t1, *, k, filters=None):
        return self._strip(self.inner.search_time(t0, t1, k=k, filters=filters))

    def search_time_windows(self, windows, *, limit, near=None):
        return self._strip(self.inner.search_time_windows(windows, limit=limit, near=near))


def sparse_questions(scenario, stride: int) -> tuple[list, int]:
    """The scenario's questions as seen from every ``stride``-th frame; and how many were dropped.

    An object no stored frame shows cannot be asked about; the observers and sighting windows
    of the others are those of the stored frames. Absent-object negatives are kept as they are.
    """
    if stride == 1:
        return list(scenario.questions), 0
    kept = [o for o in scenario.observations if o.frame_index % stride == 0]
    uavs_of, windows_of = ground_truth_index(kept)
    out = []
    for q in scenario.questions:
        if q.object_id is None:
            out.append(q)
        elif q.object_id in uavs_of:
            exp = {**q.expected, "uav_ids": uavs_of[q.object_id],
                   "time_windows": windows_of[q.object_id]}  # fmt: skip
            out.append(dataclasses.replace(q, expected=exp))
    return out, len(scenario.questions) - len(out)


def fold_keyframes(frames: list, vecs: np.ndarray, policy) -> dict[int, float]:
    """The keyframe policy of ingestion (``services.ingestion.keyframes``) over ``frames``:
    ``{keyframe position: time_end}``; every other frame is folded into the keyframe before it
    (per UAV, in time order)."""
    from services.ingestion.keyframes import unit

    units = unit(vecs)
    kept: dict[int, float] = {}
    by_uav: dict[str, list[int]] = {}
    for i, f in enumerate(frames):
        by_uav.setdefault(f.uav_id, []).append(i)
    for idx in by_uav.values():
        idx.sort(key=lambda i: (frames[i].time, frames[i].index))
        key = None
        for i in idx:
            f = frames[i]
            if key is not None and policy.folds(
                frames[key].pose, frames[key].time, units[key], f.pose, f.time, units[i]
            ):
                kept[key] = max(kept[key], f.time)
            else:
                key = i
                kept[i] = f.time
    return kept


def load_memory(
    store: MemoryStore, embedder: Embedder, scenario, stride: int = 1, policy=None
) -> int:
    m0 = set(scenario.manifest.initial_memory_uavs)
    frames = [f for f in scenario.frames if f.caption and f.index % stride == 0]
    vecs = embed_unique(embedder, [f.caption for f in frames])
    kept = None if policy is None else fold_keyframes(frames, vecs, policy)
    records = [
        MemoryRecord.from_pose(
            id=i + 1,
            uav_id=f.uav_id,
            round=0 if f.uav_id in m0 else 1,
            frame_index=f.index,
            time=f.time,
            pose=f.pose,
            caption=f.caption,
            embedding=vecs[i],
            detections=frame_detections(scenario, f),
            time_end=None if kept is None else kept[i],
        )
        for i, f in enumerate(frames)
        if kept is None or i in kept
    ]
    return store.upsert("global", records)


def evaluate(retriever, questions, progress, task, top_k: int, max_rounds: int):
    results, errors_m, latencies_ms, exact_which = [], [], [], []
    for q in questions:
        ans = answer_question(retriever, q.question, top_k=top_k, max_rounds=max_rounds)
        ok = judge(q.type, q.expected, ans)
        results.append((q.type, ok))
        if q.type == "which":  # the exact reporting set, stricter than the subset rule
            exact = set(ans.uav_ids) == set(q.expected.get("uav_ids") or ())
            exact_which.append(exact)
        latencies_ms.append(ans.latency_ms)
        if q.type == "where" and q.expected.get("position") is not None:
            err = position_error_m(ans.position, q.expected["position"])
            if math.isfinite(err):
                errors_m.append(err)
        progress.advance(task)
    return results, errors_m, latencies_ms, exact_which


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--preset", default="town04")
    ap.add_argument("--frames-per-uav", type=int, default=None, help="default: the preset's")
    ap.add_argument("--top-k", type=int, default=5)
    ap.add_argument("--max-rounds", type=int, default=3)
    ap.add_argument(
        "--frame-stride", type=int, default=1, help="store every N-th frame (a sparse world)"
    )
    ap.add_argument(
        "--keyframes",
        action="store_true",
        help="store only keyframes (the ingestion policy at its default thresholds)",
    )
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()
    if args.frame_stride < 1:
        ap.error("--frame-stride must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)

    embedder = Embedder()
    tmp = Path(tempfile.mkdtemp(prefix="laqa-qa-acc-"))
    names = ("full", "full_detections", "m0_only")
    conditions: dict[str, list] = {n: [] for n in names}
    where_err: dict[str, list] = {n: [] for n in names}
    lat: dict[str, list] = {n: [] for n in names}
    which_exact: dict[str, list] = {n: [] for n in names}
    per_seed = []
    with MilvusLiteServer(data_dir=tmp / "milvus", port=free_port()) as server:
        client = connect(uri=server.uri)
        for seed in args.seeds:
            t0 = time.perf_counter()
            scenario = generate_scenario(
                args.preset, seed=seed, frames_per_uav=args.frames_per_uav, detections=True
            )
            store = MemoryStore(client, dim=embedder.dim, prefix="qaacc" + uuid.uuid4().hex[:8])
            store.ensure_collections()
            policy = None
            if args.keyframes:
                from services.config import Settings
                from services.ingestion.service import keyframe_policy

                policy = keyframe_policy(Settings())
            n = load_memory(store, embedder, scenario, args.frame_stride, policy)
            load_s = time.perf_counter() - t0
            qs, dropped = sparse_questions(scenario, args.frame_stride)
            m0 = MemoryRetriever(store, embedder, base_filter=MemoryFilter(max_round=0))
            views = {
                "full": WithoutDetections(MemoryRetriever(store, embedder)),
                "full_detections": MemoryRetriever(store, embedder),
                "m0_only": WithoutDetections(m0),
            }
            row = {"seed": seed, "frames": n, "questions": len(qs), "load_s": round(load_s, 1)}
            if dropped:
                row["questions_dropped"] = dropped
            with Progress(console=console, transient=True) as progress:
                for name, retriever in views.items():
                    task = progress.add_task(f"seed {seed} {name}", total=len(qs))
                    res, errs, lats, exact = evaluate(
                        retriever, qs, progress, task, args.top_k, args.max_rounds
                    )
                    conditions[name] += res
                    where_err[name] += errs
                    lat[name] += lats
                    which_exact[name] += exact
                    acc = accuracy_by_type(res)
                    row[name] = {k: round(v.accuracy, 4) for k, v in acc.items()}
            per_seed.append(row)
            store.drop_collections()
            console.print(f"seed {seed}: {n} frames, {len(qs)} questions, {row}")

    shutil.rmtree(tmp, ignore_errors=True)  # the memory is only needed for the run
    summary = _summarise(conditions, where_err, lat, which_exact)
    out = {
        "preset": args.preset,
        "seeds": args.seeds,
        "frames_per_uav": args.frames_per_uav,
        "top_k": args.top_k,
        "max_rounds": args.max_rounds,
        "frame_stride": args.frame_stride,
        "keyframes": args.keyframes,
        "summary": summary,
        "per_seed": per_seed,
        "load_avg_1m": os.getloadavg()[0],
    }
    stem = "qa_accuracy_keyframes" if args.keyframes else "qa_accuracy"
    (args.out / f"{stem}.json").write_text(json.dumps(out, indent=1))

    _print_table(args, summary)
    print(json.dumps(out["summary"], indent=1))
    _plot(summary, args.out / f"{stem}.png", args)


def _summarise(
    conditions: dict[str, list],
    where_err: dict[str, list],
    lat: dict[str, list],
    which_exact: dict[str, list],
) -> dict[str, dict]:
    """Per memory condition: accuracy by type, question counts, where-errors and latency."""
    summary = {}
    for name, res in conditions.items():
        acc = accuracy_by_type(res)
        errs = where_err[name]
        exact = which_exact[name]
        summary[name] = {
            "accuracy": {k: round(v.accuracy, 4) for k, v in acc.items()}
            | {"which_exact": round(statistics.fmean(exact), 4) if exact else float("nan")},
            "n": {k: v.n for k, v in acc.items()},
            "where_error_m": {
                "n_answered": len(errs),
                "median": round(statistics.median(errs), 2) if errs else None,
                "mean": round(statistics.fmean(errs), 2) if errs else None,
                "p90": round(float(np.percentile(errs, 90)), 2) if errs else None,
            },
            "latency_ms_p50": round(statistics.median(lat[name]), 1) if lat[name] else None,
        }
    return summary


def _print_table(args: argparse.Namespace, summary: dict[str, dict]) -> None:
    """Print the accuracy table, one row per memory condition."""
    stride = f", every {args.frame_stride}th frame" if args.frame_stride > 1 else ""
    table = Table(title=f"QA accuracy ({args.preset}, seeds {args.seeds}{stride}, extractive)")
    table.add_column("memory")
    asked = [t for t in QUESTION_TYPES if any(s["n"].get(t) for s in summary.values())]
    cols = (*asked, "which_exact", "all")
    for t in cols:
        table.add_column(t)
    table.add_column("where err median / p90 (m)")
    for name, s in summary.items():
        table.add_row(
            name,
            *(_cell(s, t) for t in cols),
            f"{s['where_error_m']['median']} / {s['where_error_m']['p90']}",
        )
    Console().print(table)


def _cell(s: dict, t: str) -> str:
    """Accuracy to 3 places with the number of questions; a dash for a type not asked."""
    acc = s["accuracy"].get(t, float("nan"))
    if not math.isfinite(acc):
        return "–"
    n = s["n"].get("which" if t == "which_exact" else t)
    return f"{acc:.3f} ({n})" if n else f"{acc:.3f}"


def _plot(summary: dict, path: Path, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = [t for t in (*QUESTION_TYPES, "all") if any(s["n"].get(t) for s in summary.values())]
    x = np.arange(len(types))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / len(summary)
    for i, (name, s) in enumerate(summary.items()):
        vals = [s["accuracy"].get(t, float("nan")) for t in types]
        ax.bar(x + (i - (len(summary) - 1) / 2) * width, vals, width, label=name.replace("_", " "))
    ax.set_xticks(x, types)
    ax.set_ylim(0, 1)
    ax.set_ylabel("accuracy")
    ax.set_title(f"Extractive /ask accuracy, {args.preset} seeds {args.seeds}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    console.print(f"wrote {path}")


if __name__ == "__main__":
    main()
