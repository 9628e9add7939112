"""The ``/ask`` agent on a city-scale memory, in-process: answers, CPU time, a profile.

``benchmarks/city_scale.py`` measures ``/ask`` over HTTP after an upload; this harness isolates
the agent so its overhead can be profiled and cut without the upload in each run. It builds
the same memory the city-scale stream makes (the ``town04`` scenario's flights repeated and
shifted in time, five passes per round), written straight to a Milvus Lite server whose data
directory ``--data`` persists between runs (built once, reused while it holds ``--frames``
rows). Each distinct caption is embedded once. Then it answers the scenario's questions as
``services.qa.service.ask`` does without a database (the extractive agent, frame fusion as
the object source, the query-embedding cache) and, interleaved with them, one embedding + one
raw top-5 search (the floor ``/ask`` is a ratio to).

- ``--answers PATH`` writes, per question, the answer text and type and the SHA-256 of the
  whole ``/ask`` response less its id, latencies and step timings (evidence, objects, trace,
  confidence: everything else); ``--check PATH`` compares against such a file and exits 1 on
  any difference (a performance change must not change an answer). The committed
  ``results/city_scale_ask_answers_100000.json`` holds the lazy query plan's answers on seed 0
  (their trace lists its reads; a change of plan compares with ``--records`` / ``--compare``).
- ``--records PATH`` writes every full response (less timings); ``--compare PATH`` checks
  this revision's against another's: the trace (which lists the reads, so a new query plan
  changes it by design) aside, every response must be the same, a score moving by float
  noise at most (a vector searched alone, not in a batch: ~1e-7); exits 1 otherwise.
- Prints p50 / p99 wall and CPU ms of the agent and of embed + search, and their ratio, and
  the text query vectors sent to Milvus per answer (the floor's own search not counted).
- ``--profile PATH`` writes a cProfile of the agent's calls and prints the top functions.

    python -m benchmarks.city_scale_ask --frames 100000 --data /tmp/city-mem --answers a.json
    python -m benchmarks.city_scale_ask --frames 100000 --data /tmp/city-mem --check a.json
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import json
import os
import pstats
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.city_scale import cpu_s, percentile  # noqa: E402
from services.config import Settings  # noqa: E402
from services.embedding import Embedder  # noqa: E402
from services.memory.client import connect  # noqa: E402
from services.memory.schemas import MemoryRecord  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.memory.store import MemoryStore  # noqa: E402

PREFIX = "cityask"


def stream_records(scenario: Any, n: int, passes_per_round: int) -> Any:
    """The city-scale stream's frames (``city_scale.write_stream``'s layout) as dicts."""
    frames = scenario.frames
    span = max(f.time for f in frames) + 1.0
    per_uav = max(f.index for f in frames) + 1
    written, r = 0, 0
    while written < n:
        for f in frames:
            if written >= n:
                return
            written += 1
            yield {
                "id": written, "uav_id": f.uav_id, "round": r // passes_per_round,
                "index": r * per_uav + f.index, "time": r * span + f.time,
                "pose": list(f.pose), "caption": f.caption,
            }  # fmt: skip
        r += 1


def build(store: MemoryStore, embedder: Embedder, scenario: Any, n: int, ppr: int) -> float:
    distinct = sorted({f.caption for f in scenario.frames})
    vecs = embedder.encode(distinct)
    index = {c: i for i, c in enumerate(distinct)}
    store.ensure_collections()
    t0 = time.perf_counter()
    batch: list[MemoryRecord] = []
    for rec in stream_records(scenario, n, ppr):
        batch.append(
            MemoryRecord.from_pose(
                id=rec["id"], uav_id=rec["uav_id"], round=rec["round"],
                frame_index=rec["index"], time=rec["time"], pose=rec["pose"],
                caption=rec["caption"], embedding=vecs[index[rec["caption"]]],
            )
        )  # fmt: skip
        if len(batch) >= 2048:
            store.upsert("global", batch, flush=False, new=True)
            batch = []
            print(f"built {rec['id']}/{n}", file=sys.stderr)
    if batch:
        store.upsert("global", batch, flush=False, new=True)
    store.flush("global")
    return time.perf_counter() - t0


def _strip_timings(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip_timings(v) for k, v in value.items() if k not in ("ms", "latency_ms")}
    if isinstance(value, list):
        return [_strip_timings(v) for v in value]
    return value


def answer_record(result: Any, question: str) -> dict[str, Any]:
    """The ``/ask`` response of ``result`` less what varies between identical runs."""
    from services.qa.service import to_read

    body = to_read(result, "-", question).model_dump(mode="json")
    body.pop("id")
    return _strip_timings(body)


STORE_READS = ("search_text", "search_text_many", "search_position", "search_time",
               "search_time_windows")  # fmt: skip


def meter_reads(store: MemoryStore, server_pid: int, tally: dict[str, list[float]]) -> None:
    """Wrap ``store``'s reads: per kind, calls, query vectors, wall ms, server CPU ms."""

    def wrap(name: str, fn: Any) -> Any:
        def call(*args: Any, **kwargs: Any) -> Any:
            w0, m0 = time.perf_counter(), cpu_s(server_pid)
            try:
                return fn(*args, **kwargs)
            finally:
                row = tally.setdefault(name, [0.0, 0.0, 0.0, 0.0])
                row[0] += 1
                row[1] += len(args[1]) if name == "search_text_many" else 1
                row[2] += (time.perf_counter() - w0) * 1000
                row[3] += (cpu_s(server_pid) - m0) * 1000

        return call

    store._floor_search_text = store.search_text  # type: ignore[attr-defined]  # not metered
    for name in STORE_READS:
        setattr(store, name, wrap(name, getattr(store, name)))


SCORE_NOISE = 1e-5  # a score computed in another BLAS kernel (batch of 1 vs of 3): ~1e-7


def _close(a: Any, b: Any, key: str = "") -> bool:
    """Equal, except that scores may differ by float noise."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], k) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, key) for x, y in zip(a, b, strict=True))
    if key == "score" and isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= SCORE_NOISE
    return bool(a == b)


def compare_records(got: list[dict[str, Any]], want: list[dict[str, Any]]) -> dict[str, Any]:
    """How ``got`` answers differ from ``want``: whole response, less trace, less score noise.

    The trace lists the reads the agent made, so a change of plan changes it by design; what
    must not change is the rest of the response (answer, evidence, objects, confidence), and
    a score may move only by float noise (a vector searched alone, not in a batch).
    """

    def less_trace(r: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in r.items() if k != "trace"}

    pairs = list(zip(got, want, strict=True))
    return {
        "n": len(pairs),
        "identical": sum(a == b for a, b in pairs),
        "identical_less_trace": sum(less_trace(a) == less_trace(b) for a, b in pairs),
        "same_less_trace_and_score_noise": sum(
            _close(less_trace(a), less_trace(b)) for a, b in pairs
        ),
        "differ": [a["question"] for a, b in pairs if not _close(less_trace(a), less_trace(b))],
    }


def digest(record: dict[str, Any]) -> dict[str, Any]:
    """What ``--answers`` keeps of one answer: readable fields and a hash of all of it."""
    blob = json.dumps(record, sort_keys=True, separators=(",", ":")).encode()
    return {
        "question": record["question"],
        "type": record["type"],
        "answer": record["answer"],
        "sha256": hashlib.sha256(blob).hexdigest(),
    }


def ask_all(
    store: MemoryStore,
    embedder: Any,
    questions: list[str],
    profile: cProfile.Profile | None,
    server_pid: int,
) -> tuple[list[dict[str, Any]], dict[str, list[float]]]:
    """Each question answered as ``/ask`` answers it (no database: frame fusion), then one
    embedding + one raw top-5 search of it; wall, CPU (this thread) and the Milvus Lite
    server's CPU ms of both (``/proc`` ticks: 10 ms steps, so compare sums, not one call)."""
    from services.memory.retriever import MemoryRetriever
    from services.qa import encoder
    from services.qa.agent import answer_question
    from services.qa.instances import FrameInstances
    from services.qa.lexicon import default_lexicon
    from services.qa.service import _EmptyTolerantRetriever

    settings = Settings()
    answers: list[dict[str, Any]] = []
    t: dict[str, list[float]] = {k: [] for k in ("ask", "ask_cpu", "ask_milvus_cpu", "floor",
                                                   "floor_cpu", "floor_milvus_cpu")}  # fmt: skip
    for q in questions:
        w0, c0, m0 = time.perf_counter(), time.thread_time(), cpu_s(server_pid)
        if profile is not None:
            profile.enable()
        emb = encoder.cached(embedder)
        retriever = _EmptyTolerantRetriever(MemoryRetriever(store, emb, collection="global"))
        result = answer_question(
            retriever, q, backend="extractive", top_k=settings.qa_top_k,
            max_rounds=settings.qa_max_rounds, timeout_s=600.0,
            objects=FrameInstances(retriever, default_lexicon()),
        )  # fmt: skip
        if profile is not None:
            profile.disable()
        t["ask"].append((time.perf_counter() - w0) * 1000)
        t["ask_cpu"].append((time.thread_time() - c0) * 1000)
        t["ask_milvus_cpu"].append((cpu_s(server_pid) - m0) * 1000)
        answers.append({"question": q, **answer_record(result, q)})
        w0, c0, m0 = time.perf_counter(), time.thread_time(), cpu_s(server_pid)
        getattr(store, "_floor_search_text", store.search_text)(
            "global", embedder.encode_one(q), k=5
        )
        t["floor"].append((time.perf_counter() - w0) * 1000)
        t["floor_cpu"].append((time.thread_time() - c0) * 1000)
        t["floor_milvus_cpu"].append((cpu_s(server_pid) - m0) * 1000)
    return answers, t


def _commit() -> str:
    import subprocess

    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path.cwd(),
                         capture_output=True, text=True, check=False)  # fmt: skip
    return out.stdout.strip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--data", type=Path, required=True, help="Milvus Lite data dir (kept)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--passes-per-round", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=1, help="passes over the question list")
    ap.add_argument("--answers", type=Path, default=None)
    ap.add_argument("--check", type=Path, default=None)
    ap.add_argument("--records", type=Path, default=None, help="write every full response")
    ap.add_argument(
        "--compare",
        type=Path,
        default=None,
        help="compare with --records of another revision (trace and score noise aside)",
    )
    ap.add_argument("--profile", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None, help="timings JSON")
    args = ap.parse_args(argv)

    import torch

    from simulator.generate import generate_scenario

    settings = Settings()
    torch.set_num_threads(settings.torch_threads)  # as the API runs its model
    scenario = generate_scenario("town04", seed=args.seed, n_uavs=10, frames_per_uav=300)
    questions = [q.question for q in scenario.questions]
    embedder = Embedder(settings.embedding_model)
    args.data.mkdir(parents=True, exist_ok=True)
    server = MilvusLiteServer(data_dir=args.data, port=free_port()).start(timeout_s=300)
    try:
        store = MemoryStore(connect(uri=server.uri, timeout_s=300.0), dim=embedder.dim,
                            prefix=PREFIX, timeout_s=300.0)  # fmt: skip
        store.ensure_collections()
        have = store.count("global")
        if have != args.frames:
            if have:
                store.drop_collections()
            took = build(store, embedder, scenario, args.frames, args.passes_per_round)
            print(f"built in {took:.0f} s", file=sys.stderr)
        prof = cProfile.Profile() if args.profile else None
        pid = server.process.pid  # type: ignore[union-attr]
        ask_all(store, embedder, questions[:5], None, pid)  # warm-up: model, caches, Milvus
        timings: dict[str, list[float]] = {}
        reads: dict[str, list[float]] = {}
        meter_reads(store, pid, reads)  # the floor's own search is counted as search_text
        for _ in range(args.repeat):
            answers, t = ask_all(store, embedder, questions, prof, pid)
            for k, v in t.items():
                timings.setdefault(k, []).extend(v)
    finally:
        server.stop()
    summary = {
        "frames": args.frames,
        "n": len(timings["ask"]),
        **{f"{k}_p50_ms": round(percentile(v, 50), 2) for k, v in timings.items()},
        **{f"{k}_p99_ms": round(percentile(v, 99), 2) for k, v in timings.items()},
        "load_avg": os.getloadavg(),
    }
    summary["ratio_wall_p50"] = round(summary["ask_p50_ms"] / summary["floor_p50_ms"], 2)
    summary["ratio_cpu_p50"] = round(summary["ask_cpu_p50_ms"] / summary["floor_cpu_p50_ms"], 2)
    summary["ratio_cpu_total"] = round(sum(timings["ask_cpu"]) / sum(timings["floor_cpu"]), 2)
    total = {
        k: sum(timings[f"{k}_cpu"]) + sum(timings[f"{k}_milvus_cpu"]) for k in ("ask", "floor")
    }
    summary["ms_per_question_cpu_with_milvus"] = {
        k: round(v / summary["n"], 1) for k, v in total.items()
    }
    summary["ratio_cpu_with_milvus_total"] = round(total["ask"] / total["floor"], 2)
    summary["store_reads_per_question"] = {
        k: {
            "calls": round(v[0] / summary["n"], 2),
            "query_vectors": round(v[1] / summary["n"], 2),
            "wall_ms": round(v[2] / summary["n"], 1),
            "milvus_cpu_ms": round(v[3] / summary["n"], 1),
        }
        for k, v in sorted(reads.items())
    }
    text = [v for k, v in reads.items() if k in ("search_text", "search_text_many")]
    summary["text_query_vectors_per_question"] = round(sum(v[1] for v in text) / summary["n"], 2)
    summary["git_commit"] = _commit()
    print(json.dumps(summary, indent=1))
    if args.out:
        args.out.write_text(json.dumps(summary, indent=2) + "\n")
    if prof is not None:
        prof.dump_stats(str(args.profile))
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(45)
        print(s.getvalue()[:12000])
    if args.records:
        args.records.write_text(json.dumps(answers, indent=1) + "\n")
    if args.compare:
        cmp = compare_records(answers, json.loads(args.compare.read_text()))
        print(f"compared with {args.compare}: {json.dumps(cmp)}")
        if args.out:
            summary["compared"] = {"with": str(args.compare), **cmp}
            args.out.write_text(json.dumps(summary, indent=2) + "\n")
        if cmp["differ"]:
            return 1
    digests = [digest(a) for a in answers]
    if args.answers:
        args.answers.write_text(json.dumps(digests, indent=1) + "\n")
    if args.check:
        want = json.loads(args.check.read_text())
        diff = [a["question"] for a, b in zip(digests, want, strict=True) if a != b]
        print(f"answers identical to {args.check}: {not diff} ({len(diff)} differ)")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
