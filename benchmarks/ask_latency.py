"""/ask latency over HTTP with the extractive backend on a memory of 100,000 frames.

Builds a real memory (Milvus Lite server, real embeddings; each distinct caption is embedded
once and its vector reused, so 100k frames load in seconds), runs ``uvicorn api.qa:app`` as its
own process on loopback, then measures:

- sequential latency (client wall clock) over a mix of presence / where / which / when
  questions, present and absent objects: p50, p90, p99 (targets: p50 ≤ 100 ms, p99 ≤ 300 ms);
- sustained throughput from a bounded loopback load generator (``--concurrency`` threads for
  ``--duration-s``), with the error count (target: zero);
- the baseline in the same run: one embedding + one top-k Milvus search called in-process, the
  floor under any /ask, so the HTTP + agent overhead is visible as a ratio;
- the same floor on the configuration before issue #8's search work (the stock
  ``milvus-lite server`` with a COSINE index) over an identical memory, so the speed-up of
  ``services.memory.lite_search`` + the IP index is a ratio measured in the same run.

    python -m benchmarks.ask_latency [--frames 100000] [--requests 300] [--concurrency 4]

Prints a table and JSON; writes ``ask_latency.json`` and ``ask_latency.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402
from rich.table import Table  # noqa: E402

from services.config import Settings  # noqa: E402
from services.db.migrate import upgrade  # noqa: E402
from services.embedding import Embedder, get_embedder  # noqa: E402
from services.memory.client import connect  # noqa: E402
from services.memory.schemas import MemoryRecord  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.memory.store import MemoryStore  # noqa: E402

console = Console(stderr=True)
COLOURS = ("red", "blue", "green", "white", "black", "grey", "yellow", "purple")
OBJECTS = ("car", "truck", "bus", "van", "motorcycle", "bicycle", "taxi", "fire truck",
           "traffic cone", "pedestrian", "statue", "tent")  # fmt: skip
PLACES = ("on a two-lane road", "at an intersection", "near a roundabout", "on the highway",
          "in a parking lot", "beside a building", "near the park", "on a bridge",
          "at the kerb", "next to trees")  # fmt: skip
SCENES = ("Overhead image of a quiet road.", "A top-down shot of a town street.",
          "The drone looks down on a motorway.", "Bird's-eye view of a residential block.",
          "Empty road, no vehicles or people.")  # fmt: skip
QUESTIONS = (
    "Is there a red truck?", "Was a blue car spotted anywhere?", "Is there an ambulance?",
    "Where is the yellow taxi?", "Where exactly is the grey van?", "Which drone filmed the bus?",
    "Which UAV saw the green motorcycle?", "When did the white fire truck appear?",
    "Could you take me to the statue?", "Are there any pedestrians?", "Is there a tractor?",
    "Where is the purple bicycle?", "Is there a helicopter?", "When was the black car seen?",
)  # fmt: skip


def synthetic_captions(rng: np.random.Generator, n: int, run: int = 8) -> list[str]:
    """Captions from a ~960-phrase vocabulary; about a third describe an empty scene.

    A caption holds for ``run`` consecutive frames, as an object stays in a camera's view for a
    while (and the agent's corroboration step expects it).
    """
    out: list[str] = []
    while len(out) < n:
        if rng.random() < 0.3:
            caption = str(rng.choice(SCENES))
        else:
            colour, obj, place = rng.choice(COLOURS), rng.choice(OBJECTS), rng.choice(PLACES)
            caption = f"A {colour} {obj} {place}."
        out.extend([caption] * run)
    return out[:n]


def build_memory(
    store: MemoryStore,
    embedder: Embedder,
    n: int,
    n_uavs: int,
    seed: int,
    rows: list[dict] | None = None,
) -> float:
    """Insert ``n`` frames; ``rows`` (if given) receives each frame's fields for the SQL copy."""
    rng = np.random.default_rng(seed)
    captions = synthetic_captions(rng, n)
    uniq = list(dict.fromkeys(captions))
    t0 = time.perf_counter()
    vecs = embedder.encode(uniq)
    index = {c: i for i, c in enumerate(uniq)}
    console.print(f"embedded {len(uniq)} distinct captions in {time.perf_counter() - t0:.1f} s")
    per_uav = n // n_uavs
    batch = 5000
    t0 = time.perf_counter()
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task(f"insert {n} frames", total=n)
        for start in range(0, n, batch):
            recs = []
            for i in range(start, min(n, start + batch)):
                k, j = divmod(i, per_uav)
                k = min(k, n_uavs - 1)
                x = 20.0 * k + 2.0 * j % 2000.0
                recs.append(
                    MemoryRecord.from_pose(
                        id=i + 1, uav_id=f"uav-{k + 1:02d}", round=int(j * 3 // per_uav),
                        frame_index=j, time=0.5 * j,
                        pose=[x, 5.0 * k + rng.normal(0, 3), 40.0, 0.0, 0.0, 0.0],
                        caption=captions[i], embedding=vecs[index[captions[i]]],
                    )
                )  # fmt: skip
            store.upsert("global", recs)
            if rows is not None:
                rows += [{"id": r.id, "uav_id": r.uav_id, "round": r.round, "index": r.frame_index,
                          "time": r.time, "pose": list(r.pose), "caption": r.caption}
                         for r in recs]  # fmt: skip
            progress.advance(task, len(recs))
    return time.perf_counter() - t0


def index_objects(db_url: str, store: MemoryStore, embedder: Embedder, rows: list[dict]) -> float:
    """The same frames as SQL rows (UAVs, stored frames, global memory) and the object index
    built from them (``services.objects`` rebuild), as a stack that ingested them holds; s."""
    from sqlalchemy import insert

    from services.db.models import Frame, Memory, Uav
    from services.db.session import make_engine, session_factory
    from services.objects.service import rebuild

    camera = {"width": 640, "height": 480, "fov_deg": 90.0, "pitch_deg": -90.0}
    factory = session_factory(make_engine(db_url))
    with factory() as s:
        uavs = sorted({r["uav_id"] for r in rows})
        s.execute(insert(Uav), [{"id": u, "camera_profile": camera} for u in uavs])
        for start in range(0, len(rows), 5000):
            chunk = rows[start : start + 5000]
            s.execute(insert(Frame), [
                {"id": r["id"], "uav_id": r["uav_id"], "index": r["index"], "time": r["time"],
                 "x": r["pose"][0], "y": r["pose"][1], "z": r["pose"][2], "roll": 0.0,
                 "pitch": 0.0, "yaw": 0.0, "caption": r["caption"], "status": "stored"}
                for r in chunk
            ])  # fmt: skip
            s.execute(
                insert(Memory), [{"frame_id": r["id"], "round_id": r["round"]} for r in chunk]
            )
        s.commit()
        t0 = time.perf_counter()
        n = rebuild(s, store=store, embedder=embedder)
        s.commit()
    took = time.perf_counter() - t0
    console.print(f"object index: {n} instances from {len(rows)} frames in {took:.1f} s")
    return took


def floor(store: MemoryStore, embedder: Embedder, n: int) -> tuple[list[float], list[float]]:
    """``n`` × (embed one question + one top-5 search), in ms: total and the embedding part."""
    total, embed = [], []
    for i in range(n):
        t0 = time.perf_counter()
        vec = embedder.encode_one(QUESTIONS[i % len(QUESTIONS)])
        t1 = time.perf_counter()
        store.search_text("global", vec, k=5)
        total.append((time.perf_counter() - t0) * 1000)
        embed.append((t1 - t0) * 1000)
    return total, embed


def stock_floor(tmp: Path, embedder: Embedder, args: argparse.Namespace, n: int) -> dict:
    """The floor on the configuration before issue #8's search work, in the same run.

    The stock ``milvus-lite server`` (per-row Python executor) and a COSINE index, as the
    store created them until then, over an identical memory; interleaved with nothing else.
    """
    with MilvusLiteServer(
        data_dir=tmp / "milvus-stock", port=free_port(), fast_search=False
    ) as srv:
        store = MemoryStore(
            connect(uri=srv.uri), dim=embedder.dim, prefix="asklat_stock", timeout_s=300.0
        )

        def cosine_params() -> object:
            params = store.client.prepare_index_params()
            params.add_index("embedding", index_type="FLAT", metric_type="COSINE")
            params.add_index("position", index_type="FLAT", metric_type="L2")
            return params

        store._index_params = cosine_params  # type: ignore[method-assign]
        store.ensure_collections()
        build_memory(store, embedder, args.frames, args.uavs, args.seed)
        total, _ = floor(store, embedder, n)
    return {
        "p50_ms": round(percentile(total, 50), 1),
        "p99_ms": round(percentile(total, 99), 1),
        "samples": n,
    }


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def start_api(settings_env: dict[str, str], port: int, log: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "uvicorn", "api.qa:app", "--host", "127.0.0.1",
           "--port", str(port), "--log-level", "warning", "--no-access-log"]  # fmt: skip
    proc = subprocess.Popen(  # noqa: S603
        cmd, cwd=REPO, env={**os.environ, **settings_env}, stdout=log.open("wb"),
        stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"uvicorn exited ({proc.returncode}); see {log}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.3)
    proc.kill()
    raise TimeoutError("the QA app did not come up in 180 s")


def load_test(url: str, concurrency: int, duration_s: float) -> dict[str, float]:
    """``concurrency`` threads each sending one request at a time for ``duration_s``."""
    ok, errors, lat = [0], [0], []
    lock = threading.Lock()
    stop_at = time.monotonic() + duration_s

    def worker(i: int) -> None:
        with httpx.Client(base_url=url, timeout=30) as http:
            n = i
            while time.monotonic() < stop_at:
                q = QUESTIONS[n % len(QUESTIONS)]
                n += 1
                t0 = time.perf_counter()
                try:
                    good = http.post("/ask", json={"question": q}).status_code == 200
                except httpx.HTTPError:
                    good = False
                dt = (time.perf_counter() - t0) * 1000
                with lock:
                    (ok if good else errors)[0] += 1
                    lat.append(dt)

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {
        "concurrency": concurrency,
        "duration_s": round(wall, 2),
        "requests": ok[0] + errors[0],
        "errors": errors[0],
        "req_per_s": round(ok[0] / wall, 2),
        "p50_ms": round(percentile(lat, 50), 1),
        "p99_ms": round(percentile(lat, 99), 1),
    }


def _parse_args() -> argparse.Namespace:
    """The command line: memory size, request counts, load test and output folder."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--uavs", type=int, default=20)
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--concurrency", type=int, default=4)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warmup", type=int, default=28, help="warm-up requests (not measured)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    ap.add_argument(
        "--no-objects", dest="objects", action="store_false",
        help="no SQL frames / object index: family questions fuse frames on the fly",
    )  # fmt: skip
    ap.add_argument(
        "--no-stock-baseline", dest="stock_baseline", action="store_false",
        help="skip the floor on the stock Milvus Lite server + COSINE index (saves ~1 min)",
    )  # fmt: skip
    args = ap.parse_args()
    return args


def _sequential(
    url: str, args: argparse.Namespace
) -> tuple[list[float], list[float], list[int], int, list[float], dict[str, float], list[int]]:
    """Warm up, then time ``--requests`` sequential /ask calls and read each answer's trace."""
    lat, server_ms, rounds, errors = [], [], [], 0
    overhead, tools, calls = [], {}, []  # where the time goes, from each answer's trace
    with httpx.Client(base_url=url, timeout=300) as http:
        for i in range(args.warmup):  # the first request loads the embedder
            http.post("/ask", json={"question": QUESTIONS[i % len(QUESTIONS)]})
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task("sequential /ask", total=args.requests)
            for i in range(args.requests):
                q = QUESTIONS[i % len(QUESTIONS)]
                t0 = time.perf_counter()
                r = http.post("/ask", json={"question": q})
                lat.append((time.perf_counter() - t0) * 1000)
                if r.status_code != 200:
                    errors += 1
                else:
                    body = r.json()
                    server_ms.append(body["latency_ms"])
                    rounds.append(body["rounds"])
                    overhead.append(lat[-1] - body["latency_ms"])
                    steps = [t for t in body["trace"] if t.get("tool")]
                    calls.append(sum(1 for t in steps if not t.get("prefetched")))
                    for t in steps:
                        tools[t["tool"]] = tools.get(t["tool"], 0.0) + float(t.get("ms", 0.0))
                progress.advance(task)
    return lat, server_ms, rounds, errors, overhead, tools, calls


def _print_table(args: argparse.Namespace, result: dict, stock: dict | None, load: dict) -> None:
    """Print the latency table: sequential /ask, the floors and the load test."""
    table = Table(title=f"/ask over HTTP, extractive, {args.frames} frames")
    for col in ("measure", "p50 ms", "p99 ms", "other"):
        table.add_column(col)
    s, b = result["sequential"], result["baseline_embed_plus_search"]
    table.add_row("sequential /ask", str(s["p50_ms"]), str(s["p99_ms"]), f"errors {s['errors']}")
    table.add_row(
        "baseline embed+search", str(b["p50_ms"]), str(b["p99_ms"]),
        f"in-process; /ask is {result['ratio_p50_vs_baseline']}x (p50), "
        f"{result['ratio_p99_vs_baseline']}x (p99)",
    )  # fmt: skip
    r = result["baseline_search_only"]
    table.add_row(
        "raw Milvus top-5 search", str(r["p50_ms"]), str(r["p99_ms"]),
        f"/ask is {result['ratio_p50_vs_search']}x (p50), {result['ratio_p99_vs_search']}x (p99)",
    )  # fmt: skip
    if stock:
        table.add_row(
            "same, stock server + COSINE", str(stock["p50_ms"]), str(stock["p99_ms"]),
            f"/ask p50 is {s['p50_ms'] / max(stock['p50_ms'], 1e-9):.2f}x this",
        )  # fmt: skip
    table.add_row(
        f"load x{load['concurrency']}", str(load["p50_ms"]), str(load["p99_ms"]),
        f"{load['req_per_s']} req/s, errors {load['errors']}",
    )  # fmt: skip
    Console().print(table)
    Console().print(f"load average (1 min) {result['load_avg_1m']} on {result['cpus']} CPUs")


def main() -> None:
    args = _parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="laqa-ask-lat-"))
    embedder = get_embedder(Settings())  # the API process's embedder (torch threads included)
    prefix = "asklat"
    with MilvusLiteServer(data_dir=tmp / "milvus", port=free_port()) as server:
        store = MemoryStore(
            connect(uri=server.uri), dim=embedder.dim, prefix=prefix, timeout_s=300.0
        )
        store.ensure_collections()
        rows: list[dict] = []
        insert_s = build_memory(store, embedder, args.frames, args.uavs, args.seed, rows)
        console.print(f"inserted {args.frames} frames in {insert_s:.1f} s")

        # baseline: the floor under any /ask (one embedding + one top-5 search, in-process)
        base, base_embed = floor(store, embedder, max(50, args.requests // 3))
        search_only = [t - e for t, e in zip(base, base_embed, strict=True)]
        stock = None
        if args.stock_baseline:  # the same memory in the stock server with a COSINE index
            stock = stock_floor(tmp, embedder, args, max(30, args.requests // 6))

        db_url = f"sqlite:///{tmp / 'laqa.db'}"
        upgrade(db_url)
        objects_s = index_objects(db_url, store, embedder, rows) if args.objects else None
        port = free_port()
        env = {
            "LAQA_DATA_DIR": str(tmp),
            "LAQA_DATABASE_URL": db_url,
            "LAQA_MILVUS_URI": server.uri,
            "LAQA_MILVUS_COLLECTION_PREFIX": prefix,
            "LAQA_LLM_BACKEND": "extractive",
            "LAQA_AUTH_ENABLED": "false",  # measure /ask, not key checks (auth is default ON)
        }
        api = start_api(env, port, tmp / "uvicorn.log")
        url = f"http://127.0.0.1:{port}"
        try:
            lat, server_ms, rounds, errors, overhead, tools, calls = _sequential(url, args)
            console.print(f"load test: {args.concurrency} threads for {args.duration_s} s")
            load = load_test(url, args.concurrency, args.duration_s)
        finally:
            api.terminate()
            try:
                api.wait(timeout=20)
            except subprocess.TimeoutExpired:
                api.kill()
                api.wait(timeout=20)

    shutil.rmtree(tmp, ignore_errors=True)  # the memory is only needed for the run
    result = {
        "frames": args.frames,
        "uavs": args.uavs,
        "insert_s": round(insert_s, 1),
        "sequential": {
            "requests": args.requests,
            "errors": errors,
            "p50_ms": round(percentile(lat, 50), 1),
            "p90_ms": round(percentile(lat, 90), 1),
            "p99_ms": round(percentile(lat, 99), 1),
            "server_p50_ms": round(percentile(server_ms, 50), 1),
            "mean_rounds": round(statistics.fmean(rounds), 2) if rounds else None,
            "mean_milvus_calls": round(statistics.fmean(calls), 2) if calls else None,
            # per request: each tool's share (embedding included in search_text*), and what the
            # agent does not see (HTTP, JSON, validation, the SQL write of the answer)
            "mean_ms_by_tool": {k: round(v / max(len(calls), 1), 1) for k, v in tools.items()},
            "http_json_sql_p50_ms": round(percentile(overhead, 50), 1),
        },
        "object_index": {"built": bool(args.objects), "build_s": objects_s and round(objects_s, 1)},
        "baseline_embed_plus_search": {
            "p50_ms": round(percentile(base, 50), 1),
            "p99_ms": round(percentile(base, 99), 1),
            "embed_p50_ms": round(percentile(base_embed, 50), 1),
        },
        "baseline_search_only": {  # the raw top-5 Milvus search, embedding excluded
            "p50_ms": round(percentile(search_only, 50), 1),
            "p99_ms": round(percentile(search_only, 99), 1),
        },
        "baseline_stock_milvus_lite_cosine": stock,
        "load": load,
        "targets": {"p50_ms": 100, "p99_ms": 300, "errors": 0},
        "load_avg_1m": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
    }
    seq = result["sequential"]
    for name, ref in (
        ("baseline", "baseline_embed_plus_search"),
        ("search", "baseline_search_only"),
    ):
        for q in ("p50", "p99"):
            result[f"ratio_{q}_vs_{name}"] = round(
                seq[f"{q}_ms"] / max(result[ref][f"{q}_ms"], 1e-9), 2
            )
    (args.out / "ask_latency.json").write_text(json.dumps(result, indent=1))
    _print_table(args, result, stock, load)
    print(json.dumps(result, indent=1))
    _plot(lat, base, args.out / "ask_latency.png", result)


def _plot(lat: list[float], base: list[float], path: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    bins = np.linspace(0, max(max(lat, default=1), max(base, default=1)), 50)
    ax.hist(lat, bins=bins, alpha=0.7, label="/ask over HTTP")
    ax.hist(base, bins=bins, alpha=0.7, label="embed + top-5 search (baseline)")
    for q, style in ((50, "--"), (99, ":")):
        ax.axvline(percentile(lat, q), color="k", linestyle=style, label=f"/ask p{q}")
    ax.set_xlabel("latency (ms)")
    ax.set_ylabel("requests")
    ax.set_title(f"/ask latency, {result['frames']} frames (load avg {result['load_avg_1m']})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    console.print(f"wrote {path}")


if __name__ == "__main__":
    main()
