"""Bounded loopback load test: ``/ask``, batch frame ingestion and ``/allocate`` at once.

Starts an all-in-one stack (``uvicorn api.main:app`` + a Milvus Lite server + SQLite, via
``demo.launch.LocalStack``) in a temporary directory, or points at one with ``--url``;
seeds a memory from a simulator scenario (``campus`` preset), then for ``--duration`` seconds
drives, concurrently, ``--concurrency`` client threads per endpoint:

- ``POST /ask`` with questions drawn from the scenario's question set;
- ``POST /uavs/{id}/frames/batch`` with new frames (each index sent once; a batch is retried
  with the same ``Idempotency-Key`` on 503 / 429 / 409-in-progress / transport errors until it is
  accepted, so backpressure never loses a frame);
- ``POST /allocate`` with random valid Town04-style instances (K in 5..15, PSO or
  water-filling).

Prints per endpoint the requests, throughput (req/s), p50 / p99 latency of the accepted
requests and the error rate (every non-2xx answer or transport error counts, retried or not),
then verifies that no acknowledged frame is lost: each one is listed in SQL as ``stored``
(``GET /uavs/{id}/frames``) and has its vector (``GET /memories`` by time window); with an own
stack also by reading SQL and Milvus directly (``services.ingestion.consistency``).
Exits 1 on any error or loss. Results are appended to ``benchmarks/results/load_test.md``.

    python -m benchmarks.load_test --duration 30 --concurrency 2 [--json] [--url URL]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "load_test.md"
ENDPOINTS = ("ask", "ingest", "allocate")
RETRY_STATUSES = {429, 503}
REQUEST_GIVE_UP_S = 120.0  # a batch not accepted by then counts as lost


@dataclass
class Tally:
    """What one endpoint's clients saw."""

    latencies_s: list[float] = field(default_factory=list)  # accepted requests only
    ok: int = 0
    errors: int = 0
    statuses: Counter[str] = field(default_factory=Counter)
    samples: list[str] = field(default_factory=list)

    def error(self, what: str) -> None:
        self.errors += 1
        if len(self.samples) < 5:
            self.samples.append(what[:300])

    def summary(self, duration_s: float) -> dict[str, Any]:
        lat = np.asarray(self.latencies_s) * 1000.0
        total = self.ok + self.errors
        return {
            "requests": total,
            "ok": self.ok,
            "errors": self.errors,
            "error_rate": (self.errors / total) if total else 0.0,
            "rps": self.ok / duration_s if duration_s > 0 else 0.0,
            "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
            "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
            "statuses": dict(self.statuses),
            "error_samples": self.samples,
        }


@dataclass
class Load:
    url: str
    headers: dict[str, str]
    deadline: float
    tallies: dict[str, Tally] = field(default_factory=lambda: {e: Tally() for e in ENDPOINTS})
    acked: dict[str, set[int]] = field(default_factory=dict)  # uav id -> indexes accepted
    sent: dict[str, set[int]] = field(default_factory=dict)  # uav id -> indexes sent
    lock: threading.Lock = field(default_factory=threading.Lock)

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers, timeout=REQUEST_GIVE_UP_S)

    def record(self, endpoint: str, status: str, latency_s: float | None, text: str = "") -> None:
        with self.lock:
            t = self.tallies[endpoint]
            t.statuses[status] += 1
            if latency_s is not None:
                t.ok += 1
                t.latencies_s.append(latency_s)
            else:
                t.error(f"{status}: {text}")


# --- the three kinds of client -----------------------------------------------------------------
def ask_client(load: Load, questions: list[str], seed: int) -> None:
    rng = random.Random(seed)
    with load.client() as client:
        while time.monotonic() < load.deadline:
            body = {"question": rng.choice(questions)}
            _timed(load, "ask", client, "/ask", body)


def allocate_client(load: Load, seed: int) -> None:
    rng = np.random.default_rng(seed)
    with load.client() as client:
        while time.monotonic() < load.deadline:
            body = allocation_body(rng)
            _timed(load, "allocate", client, "/allocate", body)


def ingest_client(load: Load, uav_id: str, batch: int, run_id: str) -> None:
    """New frames of one UAV, each index sent once; a batch is retried until it is accepted."""
    index = 0
    with load.client() as client:
        while time.monotonic() < load.deadline:
            frames = [frame_body(uav_id, i) for i in range(index, index + batch)]
            with load.lock:
                load.sent.setdefault(uav_id, set()).update(range(index, index + batch))
            key = f"load-{run_id}-{uav_id}-{index}"
            accepted = _send_batch(load, client, uav_id, {"frames": frames}, key)
            if accepted is not None:
                with load.lock:
                    load.acked.setdefault(uav_id, set()).update(accepted)
            index += batch


def _send_batch(
    load: Load, client: httpx.Client, uav_id: str, body: dict[str, Any], key: str
) -> list[int] | None:
    give_up = time.monotonic() + REQUEST_GIVE_UP_S
    path = f"/uavs/{uav_id}/frames/batch"
    while time.monotonic() < give_up:
        r = _timed(load, "ingest", client, path, body, {"Idempotency-Key": key})
        if r is not None and r.status_code in (200, 201):
            return [int(f["index"]) for f in r.json()["frames"]]
        retryable = r is None or r.status_code in RETRY_STATUSES or _in_progress(r)
        if not retryable:
            return None
        wait = 0.2
        if r is not None and r.headers.get("retry-after", "").isdigit():
            wait = min(float(r.headers["retry-after"]), 2.0)
        time.sleep(wait)
    return None


def _in_progress(r: httpx.Response) -> bool:
    """The key middleware's "first request with this key still runs": wait and send again."""
    return r.status_code == 409 and "in progress" in r.text


def _timed(
    load: Load,
    endpoint: str,
    client: httpx.Client,
    path: str,
    body: dict[str, Any],
    headers: dict[str, str] | None = None,
) -> httpx.Response | None:
    """One POST, recorded: latency when accepted, the status (or exception) when not."""
    t0 = time.perf_counter()
    try:
        r = client.post(path, json=body, headers=headers)
    except httpx.HTTPError as exc:
        load.record(endpoint, type(exc).__name__, None, str(exc))
        return None
    dt = time.perf_counter() - t0
    ok = 200 <= r.status_code < 300
    load.record(endpoint, str(r.status_code), dt if ok else None, r.text)
    return r


# --- request bodies ----------------------------------------------------------------------------
def frame_body(uav_id: str, index: int) -> dict[str, Any]:
    """A new frame; ``time = index`` so the vectors can be listed back by time window."""
    rng = random.Random(f"{uav_id}/{index}")
    thing = rng.choice(["red car", "white van", "cyclist", "fire truck", "bus", "pedestrian"])
    place = rng.choice(["roundabout", "parking lot", "school", "bridge", "gas station"])
    return {
        "index": index,
        "time": float(index),
        "pose": [rng.uniform(-200, 200), rng.uniform(-200, 200), 30.0, 0.0, 0.0, 0.0],
        "caption": f"load frame {index}: a {thing} near the {place}",
        "payload_bits": 1_600_000,
    }


def allocation_request(inst: Any) -> dict[str, Any]:
    """The ``/allocate`` JSON of one ``services.allocation`` instance (no ``solver``)."""
    return {
        "uavs": [
            {
                "id": uid,
                "qom": float(inst.qom[i]),
                "eta": float(inst.eta[i]),
                "payload_bits": float(inst.payload_bits[i]),
                "pilot_bits": float(inst.pilot_bits[i]),
            }
            for i, uid in enumerate(inst.ids)
        ],
        "channel": {"gains": np.asarray(inst.gains).tolist()},
        "bandwidth_hz": inst.bandwidth_hz,
        "noise_power_w": inst.noise_power_w,
        "deadline_s": inst.deadline_s,
        "p_max_w": inst.p_max_w,
        "p_sum_w": inst.p_sum_w,
    }


def allocation_body(rng: np.random.Generator) -> dict[str, Any]:
    from services.allocation.town04 import town04_instance

    k = int(rng.integers(5, 16))
    inst = town04_instance(k, rng, n_antennas=64)
    return allocation_request(inst) | {"solver": str(rng.choice(["pso", "waterfilling"]))}


# --- seeding and verification ------------------------------------------------------------------
def seed_memory(
    client: httpx.Client, *, uavs: int, frames_per_uav: int, seed: int, tag: str
) -> list[str]:
    """Upload a simulator scenario's frames under UAV ids ``<tag>-uav-NN`` (so a stack that
    already holds that scenario does not refuse them as conflicting); returns its questions."""
    from simulator.generate import generate_scenario

    sc = generate_scenario("campus", seed=seed, n_uavs=uavs, frames_per_uav=frames_per_uav)
    for u in sc.uavs:
        uav_id = f"{tag}-{u.id}"
        _ok(client.post("/uavs", json={"id": uav_id, "platform": u.platform}))
        frames = [
            {"index": f.index, "time": f.time, "pose": f.pose, "caption": f.caption,
             "payload_bits": f.payload_bits}
            for f in sc.frames_of(u.id)
        ]  # fmt: skip
        for s in range(0, len(frames), 200):
            body = {"frames": frames[s : s + 200]}
            _ok(client.post(f"/uavs/{uav_id}/frames/batch", json=body))
    return [q.question for q in sc.questions]


def _ok(r: httpx.Response) -> httpx.Response:
    if r.status_code >= 300:
        raise SystemExit(f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:300]}")
    return r


def verify_http(client: httpx.Client, acked: dict[str, set[int]]) -> dict[str, Any]:
    """Every acknowledged frame listed as stored in SQL and found in the memory (vectors)."""
    _ok(client.post("/frames/retry-pending"))
    in_sql = in_milvus = 0
    lost: list[str] = []
    for uav_id, indexes in acked.items():
        stored: set[int] = set()
        offset = 0
        while True:
            page = _ok(
                client.get(f"/uavs/{uav_id}/frames", params={"offset": offset, "limit": 1000})
            ).json()
            stored |= {f["index"] for f in page if f["status"] == "stored"}
            if len(page) < 1000:
                break
            offset += 1000
        vectors: set[int] = set()
        top = max(indexes, default=-1)
        for t0 in range(0, top + 1, 1000):  # time = index: windows of at most 1000 frames
            params = {"uav_id": uav_id, "t0": t0, "t1": t0 + 999.5, "k": 1000}
            hits = _ok(client.get("/memories", params=params)).json()["hits"]
            vectors |= {h["frame_index"] for h in hits}
        in_sql += len(indexes & stored)
        in_milvus += len(indexes & vectors)
        lost += [f"{uav_id}#{i}" for i in sorted(indexes - (stored & vectors))]
    return {"acked": sum(map(len, acked.values())), "in_sql": in_sql, "in_milvus": in_milvus,
            "lost": len(lost), "lost_sample": lost[:10]}  # fmt: skip


def verify_direct(settings: Any) -> dict[str, Any]:
    """SQL rows against Milvus vectors of the whole stack (own stack only)."""
    from services.db.session import make_engine, session_scope
    from services.ingestion import consistency

    engine = make_engine(settings.database_url)
    try:
        with session_scope(engine) as session:
            rep = consistency.check(session, consistency.open_check_store(settings))
    finally:
        engine.dispose()
    g = rep.collections["global"]
    return {"frames": rep.frames, "vectors": g.vectors, "problems": rep.problems,
            "unfinished": rep.unfinished}  # fmt: skip


# --- running it --------------------------------------------------------------------------------
def run(args: argparse.Namespace, url: str, settings: Any | None) -> dict[str, Any]:
    headers = {"Authorization": f"Bearer {args.api_key}"} if args.api_key else {}
    run_id = uuid.uuid4().hex[:8]
    with httpx.Client(base_url=url, headers=headers, timeout=300) as client:
        t0 = time.perf_counter()
        questions = seed_memory(
            client,
            uavs=args.seed_uavs,
            frames_per_uav=args.seed_frames,
            seed=args.seed,
            tag=f"seed-{run_id}",
        )
        seed_s = time.perf_counter() - t0
        uav_ids = [f"load-{run_id}-{i}" for i in range(args.concurrency)]
        for u in uav_ids:
            _ok(client.post("/uavs", json={"id": u}))
        # one of each request before the clock starts: first-call costs are not load
        _ok(client.post("/ask", json={"question": questions[0]}))
        _ok(client.post("/allocate", json=allocation_body(np.random.default_rng(args.seed))))

        load = Load(url, headers, deadline=time.monotonic() + args.duration)
        threads = []
        for i in range(args.concurrency):
            threads += [
                threading.Thread(target=ask_client, args=(load, questions, args.seed + i)),
                threading.Thread(target=allocate_client, args=(load, args.seed + 100 + i)),
                threading.Thread(target=ingest_client, args=(load, uav_ids[i], args.batch, run_id)),
            ]
        load_before = os.getloadavg()
        start = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall_s = time.perf_counter() - start
        frames = verify_http(client, load.acked)
    out: dict[str, Any] = {
        "when": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "url": url if args.url else "own stack (api.main:app + Milvus Lite + SQLite)",
        "duration_s": args.duration,
        "wall_s": wall_s,
        "concurrency_per_endpoint": args.concurrency,
        "batch": args.batch,
        "seed_frames": args.seed_uavs * args.seed_frames,
        "seed_s": seed_s,
        "load_average": [round(x, 2) for x in (*load_before, *os.getloadavg())],
        "endpoints": {e: load.tallies[e].summary(wall_s) for e in ENDPOINTS},
        "frames": frames,
    }
    out["frames"]["sent"] = sum(map(len, load.sent.values()))
    out["frames_per_s"] = frames["acked"] / wall_s if wall_s else 0.0
    if settings is not None:
        out["direct"] = verify_direct(settings)
    errors = sum(t.errors for t in load.tallies.values())
    direct_bad = bool(out.get("direct", {}).get("problems"))
    out["ok"] = errors == 0 and frames["lost"] == 0 and not direct_bad
    return out


def own_stack(args: argparse.Namespace, tmp: Path) -> Any:
    from demo.launch import LocalStack, demo_settings

    os.environ["LAQA_RATE_LIMIT_PER_MINUTE"] = "0"  # measure the stack, not its limiter
    extra: dict[str, Any] = {"auth_enabled": False}
    if args.milvus_uri:
        extra["milvus_uri"] = args.milvus_uri
    settings = demo_settings(
        tmp / "data", milvus_collection_prefix="load" + uuid.uuid4().hex[:8], **extra
    )
    stack = LocalStack(settings, log_dir=tmp / "logs", worker=False).start(timeout_s=300)
    r = httpx.get(f"{stack.url}/readyz", timeout=300)  # model + collections, before the clock
    if r.status_code != 200:
        stack.stop()
        raise SystemExit(f"stack not ready: {r.text[:500]}")
    return stack


def markdown(res: dict[str, Any]) -> str:
    la = res["load_average"]
    lines = [
        f"## {res['when']}: {res['duration_s']:.0f} s, {res['concurrency_per_endpoint']} "
        f"client(s) per endpoint, batches of {res['batch']}",
        "",
        f"Stack: {res['url']}; memory seeded with {res['seed_frames']} scenario frames. "
        f"Load average (1/5/15 min) before {la[0]}/{la[1]}/{la[2]}, after {la[3]}/{la[4]}/{la[5]}.",
        "",
        "| endpoint | requests | req/s | p50 ms | p99 ms | errors | error rate |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, e in res["endpoints"].items():
        p50 = "-" if e["p50_ms"] is None else f"{e['p50_ms']:.0f}"
        p99 = "-" if e["p99_ms"] is None else f"{e['p99_ms']:.0f}"
        lines.append(
            f"| {name} | {e['requests']} | {e['rps']:.2f} | {p50} | {p99} | {e['errors']} | "
            f"{100 * e['error_rate']:.2f} % |"
        )
    f = res["frames"]
    lines += [
        "",
        f"Frames: {f['sent']} sent, {f['acked']} acknowledged ({res['frames_per_s']:.1f}/s), "
        f"{f['in_sql']} stored in SQL, {f['in_milvus']} in Milvus, **{f['lost']} lost**."
        + (
            f" Direct check: {res['direct']['frames']} SQL frames, {res['direct']['vectors']} "
            f"vectors, {res['direct']['problems']} inconsistencies."
            if "direct" in res
            else ""
        ),
        f"Verdict: {'PASS' if res['ok'] else 'FAIL'}.",
        "",
    ]
    return "\n".join(lines)


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", help="an already running all-in-one stack (default: start one)")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of load (default 30)")
    ap.add_argument("--concurrency", type=int, default=2, help="client threads per endpoint")
    ap.add_argument("--batch", type=int, default=20, help="frames per batch upload")
    ap.add_argument("--seed-uavs", type=int, default=3)
    ap.add_argument("--seed-frames", type=int, default=100, help="scenario frames per UAV")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--api-key", help="sent as 'Authorization: Bearer KEY' on every request")
    ap.add_argument("--milvus-uri", help="own stack: use this Milvus server instead of a new one")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    ap.add_argument("--results", type=Path, default=RESULTS, help="markdown file appended to")
    ap.add_argument("--no-record", action="store_true", help="do not append to --results")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.concurrency < 1 or args.batch < 1:
        ap.error("--duration must be > 0, --concurrency and --batch >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    with tempfile.TemporaryDirectory(prefix="laqa-load-") as tmp:
        t0 = time.perf_counter()
        stack = None if args.url else own_stack(args, Path(tmp))
        startup_s = time.perf_counter() - t0
        try:
            url = args.url or stack.url
            res = run(args, url.rstrip("/"), None if stack is None else stack.settings)
        finally:
            t0 = time.perf_counter()
            if stack is not None:
                stack.stop()
            stop_s = time.perf_counter() - t0
    res["startup_s"], res["stop_s"] = startup_s, stop_s
    if args.json:
        print(json.dumps(res))
    else:
        from rich.console import Console
        from rich.markdown import Markdown

        Console().print(Markdown(markdown(res)))
        for name, e in res["endpoints"].items():
            for sample in e["error_samples"]:
                print(f"{name} error: {sample}", file=sys.stderr)
    if not args.no_record:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        new = not args.results.exists()
        with args.results.open("a") as fh:
            if new:
                fh.write("# Load test (benchmarks/load_test.py)\n\n")
            fh.write(markdown(res) + "\n")
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
