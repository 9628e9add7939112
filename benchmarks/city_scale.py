"""Memory at city scale: an N-frame stream ingested over HTTP, then asked.

A scenario's flights (``simulator.generate_scenario``) are repeated, shifted in time and frame
index, into a JSON-lines stream on disk (written and read line by line, never held in memory),
so captions repeat as a hovering or slow fleet's do. A private stack is started
(``demo.launch.LocalStack``: Milvus Lite server + the all-in-one ``uvicorn api.main:app``,
extractive /ask, auth off), the stream is posted per UAV in batches to
``POST /uavs/{id}/frames/batch``, and then a fixed mix of the scenario's questions is asked
sequentially. In the same run, in this process, it measures the references the targets are
ratios to: the embedding model alone on distinct captions, and a raw top-5 Milvus search (and
embedding + search) on the memory just built.

Prints frames/s, the caption-embedding cache hit rate (from ``/metrics``), ``/ask`` p50 / p99,
peak RSS of each process, ``SQL rows = Milvus vectors = frames sent``, and the ratios; writes
``city_scale_<frames>.json`` under ``--out``. Progress goes to stderr: a bar on a terminal, a
line every ``--progress-s`` seconds otherwise (CI logs).

    python -m benchmarks.city_scale --frames 100000            # the reference run
    python -m benchmarks.city_scale --frames 2000 --questions 10 --uavs 2   # smoke (tests/)
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

from demo.launch import LocalStack, demo_settings  # noqa: E402
from services.embedding import Embedder  # noqa: E402
from services.memory.client import connect  # noqa: E402
from services.memory.store import MemoryStore  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


# --- the stream ------------------------------------------------------------------------------
def write_stream(path: Path, scenario: Any, n: int, passes_per_round: int = 0) -> int:
    """Write ``n`` frames: the scenario's flights repeated, each pass later in time and index.

    ``passes_per_round`` > 0 puts every that many passes in the next round (0: all in round 0),
    so round-filtered searches have partitions to skip.
    """
    frames = scenario.frames
    span = max(f.time for f in frames) + 1.0
    per_uav = max(f.index for f in frames) + 1
    written = 0
    with path.open("w") as out:
        r = 0
        while written < n:
            for f in frames:
                if written >= n:
                    break
                rec = {
                    "uav_id": f.uav_id,
                    "round": r // passes_per_round if passes_per_round > 0 else 0,
                    "index": r * per_uav + f.index,
                    "time": r * span + f.time,
                    "pose": list(f.pose),
                    "caption": f.caption,
                    "payload_bits": f.payload_bits,
                }
                out.write(json.dumps(rec) + "\n")
                written += 1
            r += 1
    return written


def batches(path: Path, size: int) -> Iterator[tuple[str, int, list[dict]]]:
    """``(uav_id, round, frames)`` batches read line by line; one open batch per UAV and round."""
    open_: dict[tuple[str, int], list[dict]] = {}
    with path.open() as f:
        for line in f:
            rec = json.loads(line)
            key = (rec.pop("uav_id"), rec.pop("round", 0))
            for old in [k for k in open_ if k[0] == key[0] and k[1] != key[1]]:
                yield (*old, open_.pop(old))  # the UAV moved on to the next round
            buf = open_.setdefault(key, [])
            buf.append(rec)
            if len(buf) >= size:
                yield (*key, open_.pop(key))
    for key, buf in open_.items():
        if buf:
            yield (*key, buf)


class Progress:
    """A bar on a terminal, else one line every ``every_s`` seconds (CI logs stay readable)."""

    def __init__(self, total: int, every_s: float) -> None:
        self.total, self.every_s, self.done = total, every_s, 0
        self.t0 = self.last = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def advance(self, n: int) -> None:
        self.done += n
        now = time.perf_counter()
        if self.tty or now - self.last >= self.every_s or self.done >= self.total:
            self.last = now
            rate = self.done / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / max(rate, 1e-9)
            msg = f"ingested {self.done}/{self.total} frames, {rate:.0f} frames/s, eta {eta:.0f} s"
            print(("\r" + msg) if self.tty else msg, end="" if self.tty else "\n", file=sys.stderr)
            if self.tty and self.done >= self.total:
                print(file=sys.stderr)


# --- measurements ----------------------------------------------------------------------------
def peak_rss_mb(pid: int) -> float:
    """VmHWM of a live process (Linux), in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of a live process and its descendants (Linux /proc).

    Load-independent cost of a phase: on a shared host the wall time of each frame grows with
    the load, its CPU time does not."""
    total, todo = 0.0, [pid]
    tick = os.sysconf("SC_CLK_TCK")
    while todo:
        p = todo.pop()
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total


def own_cpu_s() -> float:
    """CPU seconds of this process alone (the stack it started is its child)."""
    t = os.times()
    return t.user + t.system


def cache_counts(metrics_text: str) -> dict[str, float]:
    from prometheus_client.parser import text_string_to_metric_families

    out = {"hit": 0.0, "miss": 0.0}
    for fam in text_string_to_metric_families(metrics_text):
        if fam.name == "laqa_embedding_cache_lookups":
            for s in fam.samples:
                if s.name.endswith("_total"):
                    out[s.labels["result"]] = out.get(s.labels["result"], 0.0) + s.value
    return out


def ingest(
    http: httpx.Client,
    stream: Path,
    n: int,
    args: argparse.Namespace,
    pids: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Post the stream; returns frames/s, the batch latencies and the CPU ms per 1000 frames
    each process of ``pids`` spent (``benchmark``: this one).

    ``args.uploaders`` > 1 posts as a fleet does, several UAVs at once: each UAV's batches go,
    in order, through one of that many uploader threads (a bounded queue each, so the stream
    is still read as it is sent)."""
    pids = {**(pids or {}), "benchmark": os.getpid()}

    def cpu(k: str) -> float:
        return own_cpu_s() if k == "benchmark" else cpu_s(pids[k])

    cpu0 = {k: cpu(k) for k in pids}
    progress = Progress(n, args.progress_s)
    lock = threading.Lock()
    lat: list[float] = []
    tally = {"busy": 0, "folded": 0}
    failures: list[str] = []

    def post(uav: str, round_no: int, frames: list[dict]) -> None:
        body = {"frames": frames, "round_id": round_no}
        while True:
            t1 = time.perf_counter()
            r = http.post(f"/uavs/{uav}/frames/batch", json=body)
            if r.status_code != 503:
                break
            with lock:
                tally["busy"] += 1  # backpressure: wait as told
            time.sleep(float(r.headers.get("Retry-After", "1")))
        r.raise_for_status()
        statuses = [f["status"] for f in r.json()["frames"]]
        bad = [s for s in statuses if s not in ("stored", "folded")]
        if bad:
            raise RuntimeError(f"frames not stored: {bad[:3]}")
        with lock:
            lat.append(time.perf_counter() - t1)
            tally["folded"] += statuses.count("folded")
            progress.advance(len(frames))

    def uploader(q: queue.Queue) -> None:
        while (job := q.get()) is not None:
            if not failures:  # after a failure, drain without posting
                try:
                    post(*job)
                except Exception as exc:  # noqa: BLE001 - reported after the join
                    failures.append(f"{type(exc).__name__}: {exc}")

    queues: list[queue.Queue] = [queue.Queue(maxsize=2) for _ in range(max(1, args.uploaders))]
    threads = [threading.Thread(target=uploader, args=(q,), daemon=True) for q in queues]
    for t in threads:
        t.start()
    slot: dict[str, int] = {}  # UAV -> its uploader, in order of first appearance
    t0 = time.perf_counter()
    for uav, round_no, frames in batches(stream, args.batch):
        if uav not in slot:
            http.post("/uavs", json={"id": uav}).raise_for_status()
            slot[uav] = len(slot) % len(queues)
        queues[slot[uav]].put((uav, round_no, frames))
    for q in queues:
        q.put(None)
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    if failures:
        raise SystemExit(failures[0])
    return {
        "frames_per_s": round(n / wall, 1),
        "wall_s": round(wall, 1),
        "uploaders": len(queues),
        "batch_p50_ms": round(percentile(lat, 50) * 1000, 1),
        "batch_p99_ms": round(percentile(lat, 99) * 1000, 1),
        "busy_retries": tally["busy"],
        "uavs": len(slot),
        "folded_in_responses": tally["folded"],
        "cpu_ms_per_1000_frames": {k: round((cpu(k) - cpu0[k]) * 1e6 / n, 0) for k in pids},
    }


def raw_embedding(embedder: Embedder, captions: list[str], batch: int) -> float:
    """Distinct captions per second through the model alone, in batches like ingestion's."""
    embedder.encode(captions[:32])
    t0 = time.perf_counter()
    for s in range(0, len(captions), batch):
        embedder.encode(captions[s : s + batch])
    return len(captions) / (time.perf_counter() - t0)


def raw_search(store: MemoryStore, embedder: Embedder, questions: list[str]) -> dict[str, float]:
    """Top-5 Milvus search alone, and one embedding + one search (the floor under /ask), ms;
    and the same search restricted to the last round (per-round partitions: it reads only
    that partition) and to a 60 s time window (the scalar index on ``time``)."""
    from services.memory.schemas import MemoryFilter

    rounds = store.rounds("global")
    last = MemoryFilter(rounds=[rounds[-1]]) if rounds else None
    search, both, by_round, by_time = [], [], [], []
    for i in range(max(30, len(questions))):
        q = questions[i % len(questions)]
        t0 = time.perf_counter()
        vec = embedder.encode_one(q)
        t1 = time.perf_counter()
        store.search_text("global", vec, k=5)
        t2 = time.perf_counter()
        search.append((t2 - t1) * 1000)
        both.append((t2 - t0) * 1000)
        if last is not None:
            t3 = time.perf_counter()
            store.search_text("global", vec, k=5, filters=last)
            by_round.append((time.perf_counter() - t3) * 1000)
        t4 = time.perf_counter()
        store.search_text("global", vec, k=5, filters=MemoryFilter(time_window=(600.0, 660.0)))
        by_time.append((time.perf_counter() - t4) * 1000)
    return {
        "search_p50_ms": round(percentile(search, 50), 2),
        "embed_search_p50_ms": round(percentile(both, 50), 2),
        "embed_search_p99_ms": round(percentile(both, 99), 2),
        "search_last_round_p50_ms": round(percentile(by_round, 50), 2),
        "search_time_window_p50_ms": round(percentile(by_time, 50), 2),
        "rounds": len(rounds),
    }


def ask(http: httpx.Client, questions: list[str], warmup: int) -> dict[str, Any]:
    """``/ask`` latency as the client sees it, and where it goes: the agent's own time
    (``latency_ms``), the part of it spent in retrieval tools (their ``ms`` in the trace:
    embedding + Milvus), and how many tool calls an answer made."""
    for q in questions[:warmup]:
        http.post("/ask", json={"question": q})
    lat, agent, tools, calls, errors = [], [], [], [], 0
    for q in questions:
        t0 = time.perf_counter()
        r = http.post("/ask", json={"question": q})
        lat.append((time.perf_counter() - t0) * 1000)
        errors += r.status_code != 200
        if r.status_code == 200:
            body = r.json()
            steps = [s for s in body.get("trace", []) if "tool" in s]
            agent.append(float(body.get("latency_ms", 0.0)))
            tools.append(sum(float(s.get("ms", 0.0)) for s in steps))
            calls.append(len([s for s in steps if not s.get("prefetched")]))
    return {
        "n": len(questions),
        "p50_ms": round(percentile(lat, 50), 1),
        "p99_ms": round(percentile(lat, 99), 1),
        "agent_p50_ms": round(percentile(agent, 50), 1),
        "tools_p50_ms": round(percentile(tools, 50), 1),
        "tool_calls_p50": percentile(calls, 50),
        "errors": errors,
    }


def counts(settings: Any, store: MemoryStore) -> dict[str, int]:
    """SQL frame rows (by status) and Milvus vectors after the run."""
    import sqlalchemy as sa

    from services.db.session import make_engine

    engine = make_engine(settings.database_url)
    try:
        with engine.connect() as conn:
            sql = sa.text("SELECT status, COUNT(*) FROM frames GROUP BY status")
            rows = {status: n for status, n in conn.execute(sql)}
            dangling = conn.scalar(
                sa.text(
                    "SELECT COUNT(*) FROM frames f WHERE f.status = 'folded' AND NOT EXISTS "
                    "(SELECT 1 FROM frames k WHERE k.id = f.keyframe_id AND k.status = 'stored')"
                )
            )
    finally:
        engine.dispose()
    return {
        "sql_rows": int(sum(rows.values())),
        "sql_stored": int(rows.get("stored", 0)),
        "sql_folded": int(rows.get("folded", 0)),
        "folded_without_keyframe": int(dangling or 0),
        "milvus_vectors": int(store.count("global")),
    }


# --- the run ---------------------------------------------------------------------------------
def _parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--preset", default="town04")
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--frames-per-uav", type=int, default=300, help="of the scenario repeated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument(
        "--uploaders", type=int, default=1, help="UAVs posting at once (1: one batch at a time)"
    )
    ap.add_argument("--questions", type=int, default=60, help="/ask requests measured")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument(
        "--object-index",
        choices=("on", "off"),
        default="off",
        help="fuse frames into the object index during the upload (slow, see the docs)",
    )
    ap.add_argument(
        "--keyframes",
        choices=("on", "off"),
        default="off",
        help="the keyframe policy (services.ingestion.keyframes) during the upload",
    )
    ap.add_argument(
        "--passes-per-round",
        type=int,
        default=5,
        help="scenario passes per round (rounds = time blocks; 0: everything in round 0)",
    )
    ap.add_argument(
        "--insert-curve",
        action="store_true",
        help="only measure Milvus upsert rate against batch size (no stack, no HTTP)",
    )
    ap.add_argument("--curve-sizes", type=int, nargs="+", default=[64, 128, 256, 512, 1024, 2048])
    ap.add_argument("--curve-rows", type=int, default=8192)
    ap.add_argument("--progress-s", type=float, default=10.0)
    ap.add_argument("--port", type=int, default=None, help="the API's port (default: a free one)")
    ap.add_argument("--milvus-port", type=int, default=None, help="default: a free one")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    return ap.parse_args(argv)


def run(args: argparse.Namespace) -> dict[str, Any]:
    from simulator.generate import generate_scenario

    scenario = generate_scenario(
        args.preset, seed=args.seed, n_uavs=args.uavs, frames_per_uav=args.frames_per_uav
    )
    questions = [q.question for q in scenario.questions]
    mix = [questions[i % len(questions)] for i in range(args.questions)]
    distinct = sorted({f.caption for f in scenario.frames})
    with tempfile.TemporaryDirectory(prefix="laqa-city-") as tmp:
        root = Path(tmp)
        stream = root / "stream.jsonl"
        n = write_stream(stream, scenario, args.frames, args.passes_per_round)
        del scenario
        os.environ.update(
            {
                "LAQA_RATE_LIMIT_PER_MINUTE": "0",
                "LAQA_LLM_BACKEND": "extractive",
                "LAQA_MAX_BATCH_FRAMES": str(max(1000, args.batch)),
                "LAQA_OBJECT_INDEX_ON_INGEST": "true" if args.object_index == "on" else "false",
                "LAQA_KEYFRAME_POLICY": "true" if args.keyframes == "on" else "false",
            }
        )
        settings = demo_settings(
            root / "data", auth_enabled=False, port=args.port, milvus_port=args.milvus_port
        )
        stack = LocalStack(settings, log_dir=root / "logs", worker=False)
        stack.start(timeout_s=300)
        try:
            with httpx.Client(base_url=stack.url, timeout=600) as http:
                # The first /ask loads the API's embedder and opens Milvus; no frame is written.
                http.post("/ask", json={"question": mix[0]}).raise_for_status()
                before = cache_counts(http.get("/metrics").text)
                pids = {"api": stack.procs[0].pid, "milvus": stack.milvus.process.pid}  # type: ignore[union-attr]
                result: dict[str, Any] = {
                    "frames": n,
                    "ingest": ingest(http, stream, n, args, pids),
                }
                after = cache_counts(http.get("/metrics").text)
                # the upload's lookups only (the warm-up /ask embeds its own queries)
                result["cache"] = {k: after[k] - before[k] for k in ("hit", "miss")}
                import torch

                # the references run as the API's model does (services.embedding.get_embedder:
                # settings.torch_threads intra-op threads), not on torch's default of every core
                torch.set_num_threads(settings.torch_threads)
                embedder = Embedder(settings.embedding_model)
                prefix = settings.milvus_collection_prefix
                store = MemoryStore(
                    connect(settings), dim=embedder.dim, prefix=prefix, timeout_s=300.0
                )
                result["counts"] = counts(settings, store)
                result["ask"] = ask(http, mix, args.warmup)
                result["raw"] = raw_search(store, embedder, questions)
                result["raw"]["embed_distinct_per_s"] = round(
                    raw_embedding(embedder, distinct, 256), 1
                )
                result["peak_rss_mb"] = {
                    "api": round(peak_rss_mb(stack.procs[0].pid), 0),
                    "milvus": round(peak_rss_mb(stack.milvus.process.pid), 0),  # type: ignore[union-attr]
                    "benchmark": round(peak_rss_mb(os.getpid()), 0),
                }
        finally:
            stack.stop()
    return _summarise(result, args)


def _summarise(result: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    c, a, raw = result["cache"], result["ask"], result["raw"]
    lookups = c["hit"] + c["miss"]
    result["cache"]["hit_rate"] = round(c["hit"] / lookups, 4) if lookups else None
    result["ratios"] = {
        "ingest_over_raw_embedding": round(
            result["ingest"]["frames_per_s"] / raw["embed_distinct_per_s"], 2
        ),
        "ask_p50_over_embed_search": round(a["p50_ms"] / raw["embed_search_p50_ms"], 2),
        "ask_p50_over_raw_search": round(a["p50_ms"] / raw["search_p50_ms"], 2),
    }
    k = result["counts"]
    sent = result["frames"]
    # SQL rows = frames sent = keyframes (one vector each) + observations folded into them
    result["nothing_lost"] = (
        k["sql_rows"] == sent
        and k["sql_stored"] == k["milvus_vectors"]
        and k["sql_stored"] + k["sql_folded"] == sent
        and k["folded_without_keyframe"] == 0
        and (args.keyframes == "on" or k["sql_folded"] == 0)
    )
    result["ratios"]["search_last_round_over_all"] = round(
        raw["search_last_round_p50_ms"] / raw["search_p50_ms"], 2
    ) if raw["rounds"] else None  # fmt: skip
    result["keyframes"] = args.keyframes
    result["load_avg"] = os.getloadavg()
    result["cpus"] = os.cpu_count()
    result["object_index"] = args.object_index
    result["batch"] = args.batch
    result["uploaders"] = args.uploaders
    return result


def _print(result: dict[str, Any]) -> None:
    i, a, raw, r = result["ingest"], result["ask"], result["raw"], result["ratios"]
    rows = [
        (
            "frames sent / SQL rows / vectors / folded",
            f"{result['frames']} / {result['counts']['sql_rows']} / "
            f"{result['counts']['milvus_vectors']} / {result['counts']['sql_folded']}",
        ),  # fmt: skip
        ("nothing lost (the invariant)", str(result["nothing_lost"])),
        ("ingest frames/s (HTTP, batches)", f"{i['frames_per_s']} ({i['wall_s']} s)"),
        (
            "ingest CPU ms / 1000 frames (api, milvus, bench)",
            ", ".join(f"{v:.0f}" for v in i["cpu_ms_per_1000_frames"].values()),
        ),  # fmt: skip
        ("raw embedding, distinct captions/s", str(raw["embed_distinct_per_s"])),
        ("ratio ingest / raw embedding", str(r["ingest_over_raw_embedding"])),
        ("cache hit rate", str(result["cache"]["hit_rate"])),
        ("/ask p50 / p99 ms", f"{a['p50_ms']} / {a['p99_ms']} (n={a['n']}, errors {a['errors']})"),
        (
            "/ask p50 ms: agent / its retrieval tools; tool calls",
            f"{a['agent_p50_ms']} / {a['tools_p50_ms']}; {a['tool_calls_p50']}",
        ),  # fmt: skip
        (
            "raw search p50 ms / embed+search p50 ms",
            f"{raw['search_p50_ms']} / {raw['embed_search_p50_ms']}",
        ),  # fmt: skip
        ("ratio /ask p50 / (embed+search)", str(r["ask_p50_over_embed_search"])),
        (
            "search p50 ms: last round / 60 s window",
            f"{raw['search_last_round_p50_ms']} / {raw['search_time_window_p50_ms']} "
            f"({raw['rounds']} rounds)",
        ),  # fmt: skip
        (
            "peak RSS MB (api, milvus, benchmark)",
            ", ".join(f"{v:.0f}" for v in result["peak_rss_mb"].values()),
        ),  # fmt: skip
        ("load average (1, 5, 15 min), cpus", f"{result['load_avg']}, {result['cpus']}"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


def insert_curve(
    sizes: tuple[int, ...] = (64, 128, 256, 512, 1024, 2048), rows: int = 8192, dim: int = 384
) -> dict[str, Any]:
    """Milvus write rows/s against batch size: ``rows`` random unit vectors into a fresh
    collection of the memory's schema on a private Milvus Lite server, one write per batch,
    one flush at the end (as the ingestion pipeline writes), both ways the store writes:
    ``upsert`` (re-sent frames: per-round lookup + upsert) and ``insert`` (ids new to the
    memory, ``upsert(..., new=True)``). Sizes the pipeline's chunks."""
    from services.memory.schemas import MemoryRecord
    from services.memory.server import MilvusLiteServer, free_port

    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"rows": rows, "dim": dim, "curve": []}
    with tempfile.TemporaryDirectory(prefix="laqa-curve-") as tmp:
        server = MilvusLiteServer(data_dir=Path(tmp), port=free_port()).start(timeout_s=120)
        try:
            client = connect(uri=server.uri, timeout_s=300.0)
            for size, mode in ((z, m) for z in sizes for m in ("upsert", "insert")):
                prefix = f"curve{size}{mode}"
                store = MemoryStore(client, dim=dim, prefix=prefix, timeout_s=300.0)
                store.ensure_collections()
                vecs = rng.standard_normal((rows, dim)).astype(np.float32)
                recs = [
                    MemoryRecord.from_pose(
                        id=i + 1, uav_id=f"uav-{i % 10}", round=i * 4 // rows, frame_index=i,
                        time=float(i), pose=[float(i % 97), 0.0, 30.0, 0.0, 0.0, 0.0],
                        caption=f"caption {i % 500}", embedding=vecs[i],
                    )
                    for i in range(rows)
                ]  # fmt: skip
                t0 = time.perf_counter()
                for start in range(0, rows, size):
                    part = recs[start : start + size]
                    store.upsert("global", part, flush=False, new=mode == "insert")
                store.flush("global")
                wall = time.perf_counter() - t0
                point = {
                    "mode": mode,
                    "batch": size,
                    "rows_per_s": round(rows / wall, 1),
                    "wall_s": round(wall, 2),
                }
                out["curve"].append(point)
                msg = f"{mode} batch {size:>5}: {point['rows_per_s']:>8} rows/s"
                print(msg, file=sys.stderr)
                store.drop_collections()
            client.close()
        finally:
            server.stop()
    for mode in ("upsert", "insert"):
        curve = [p for p in out["curve"] if p["mode"] == mode]
        best = max(curve, key=lambda p: p["rows_per_s"])
        # the smallest batch within 10 % of the best: bounded memory, same throughput
        out[f"chosen_{mode}"] = min(
            p["batch"] for p in curve if p["rows_per_s"] >= 0.9 * best["rows_per_s"]
        )
    out["load_avg"] = os.getloadavg()
    return out


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    if args.insert_curve:
        curve = insert_curve(tuple(args.curve_sizes), rows=args.curve_rows)
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "city_scale_insert_curve.json"
        path.write_text(json.dumps(curve, indent=2) + "\n")
        print(json.dumps(curve))
        print(f"wrote {path}")
        return 0
    result = run(args)
    _print(result)
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "_keyframes" if args.keyframes == "on" else ""
    path = args.out / f"city_scale_{args.frames}{suffix}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")
    return 0 if result["nothing_lost"] and result["ask"]["errors"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
