"""Batch ingestion over HTTP vs raw embedding throughput of the same model, same captions.

Starts a real Milvus Lite server and a real ``uvicorn api.ingestion:app`` subprocess on free
ports with a temporary data directory, posts N frames with provided captions in batches, and
measures ``Embedder.encode`` on the same captions in this process, batch by batch interleaved
with the HTTP posts (so a shared machine's load changes hit both measurements alike).
Target: HTTP frames/s >= 0.7 x raw embedding frames/s.

    python -m benchmarks.ingest_throughput --frames 2000 --batch 250 [--plot out.png]
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import IO

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402
from rich.table import Table  # noqa: E402

from services.config import Settings  # noqa: E402
from services.db.migrate import upgrade  # noqa: E402
from services.embedding import Embedder  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.stack import child_env, wait_http  # noqa: E402

COLOURS = ["red", "white", "blue", "black", "silver", "yellow", "green", "grey"]
THINGS = [
    "fire truck",
    "sedan",
    "delivery van",
    "pedestrian",
    "cyclist",
    "bus",
    "police car",
    "pickup truck",
    "motorbike",
    "ambulance",
    "crane",
    "tractor",
]
PLACES = [
    "gas station",
    "roundabout",
    "highway bridge",
    "warehouse",
    "school",
    "parking lot",
    "traffic light",
    "construction site",
    "river bank",
    "train station",
]


def captions(n: int, seed: int = 0) -> list[str]:
    """Varied, caption-like sentences (what an onboard VLM would send)."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        a, b = rng.sample(THINGS, 2)
        out.append(
            f"frame {i}: a {rng.choice(COLOURS)} {a} near the {rng.choice(PLACES)}, "
            f"and a {rng.choice(COLOURS)} {b} moving towards the {rng.choice(PLACES)}"
        )
    return out


def frames(texts: list[str], start: int) -> list[dict]:
    return [
        {
            "index": start + i,
            "time": float(start + i),
            "pose": [float(i % 100), float(i // 100), 30.0, 0.0, 0.0, 0.1],
            "caption": t,
            "payload_bits": 8_000_000,
        }
        for i, t in enumerate(texts)
    ]


def _start_api(settings: Settings, port: int, tmp_path: Path) -> tuple[subprocess.Popen, IO[bytes]]:
    """Start the ingestion API as a uvicorn subprocess; return it and its open log file."""
    env = child_env(settings)
    env["LAQA_MAX_BATCH_FRAMES"] = str(settings.max_batch_frames)
    # Measures ingestion, not key checks: a private loopback server in dev mode.
    env["LAQA_AUTH_ENABLED"] = "false"
    env["LAQA_RATE_LIMIT_PER_MINUTE"] = "0"
    log = open(tmp_path / "api.log", "ab")  # noqa: SIM115
    api = subprocess.Popen(  # noqa: S603
        [
            sys.executable,
            "-m",
            "uvicorn",
            "api.ingestion:app",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--log-level",
            "warning",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=Path(__file__).resolve().parents[1],
    )
    return api, log


def _plot(
    args: argparse.Namespace, raw_fps: float, http_fps: float, ratio: float, console: Console
) -> None:
    """Write the raw-vs-HTTP bar chart to ``--plot``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3))
    ax.bar(["raw embedding", "HTTP ingestion"], [raw_fps, http_fps], color=["grey", "C0"])
    ax.axhline(0.7 * raw_fps, color="red", linestyle="--", label="0.7 x raw (target)")
    ax.set_ylabel("frames / s")
    ax.set_title(f"{args.frames} frames, ratio {ratio:.2f}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.plot, dpi=120)
    console.print(f"plot: {args.plot}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=250)
    ap.add_argument("--plot", type=Path, default=None, help="write a PNG bar chart here")
    args = ap.parse_args()
    console = Console()
    texts = captions(args.frames)

    with tempfile.TemporaryDirectory(prefix="laqa-bench-") as tmp:
        tmp_path = Path(tmp)
        milvus = MilvusLiteServer(data_dir=tmp_path / "milvus", port=free_port())
        milvus.start(log_path=tmp_path / "milvus.log")
        port = free_port()
        settings = Settings(
            data_dir=tmp_path / "data",
            milvus_uri=milvus.uri,
            milvus_collection_prefix="bench" + uuid.uuid4().hex[:8],
            port=port,
            max_batch_frames=max(1000, args.batch),
        )
        upgrade(settings.database_url)
        api, log = _start_api(settings, port, tmp_path)
        try:
            url = f"http://127.0.0.1:{port}"
            wait_http(f"{url}/healthz", timeout_s=180, process=api)
            embedder = Embedder(settings.embedding_model, batch_size=settings.embedding_batch_size)
            embedder.encode(texts[:64])  # warm-up
            raw_s = http_s = 0.0
            with httpx.Client(base_url=url, timeout=300) as client:
                client.post("/uavs", json={"id": "warmup"}).raise_for_status()
                client.post("/uavs", json={"id": "bench"}).raise_for_status()
                # warm-up: model load, collection creation, first SQL writes
                warm = {"frames": frames(captions(64, seed=1), 0)}
                client.post("/uavs/warmup/frames/batch", json=warm).raise_for_status()
                # Interleaved per batch, so load changes on a shared machine hit both alike.
                with Progress(console=console, transient=True) as progress:
                    task = progress.add_task("batches (raw, then HTTP)", total=args.frames)
                    for s in range(0, args.frames, args.batch):
                        chunk = texts[s : s + args.batch]
                        t0 = time.perf_counter()
                        embedder.encode(chunk)
                        raw_s += time.perf_counter() - t0
                        body = {"frames": frames(chunk, s)}
                        t0 = time.perf_counter()
                        r = client.post("/uavs/bench/frames/batch", json=body)
                        r.raise_for_status()
                        http_s += time.perf_counter() - t0
                        bad = [f for f in r.json()["frames"] if f["status"] != "stored"]
                        if bad:
                            raise SystemExit(f"frames not stored: {bad[:3]}")
                        progress.advance(task, len(chunk))
                stored = sum(
                    len(
                        client.get("/uavs/bench/frames", params={"offset": o, "limit": 1000}).json()
                    )
                    for o in range(0, args.frames, 1000)
                )
        finally:
            api.terminate()
            api.wait(timeout=30)
            log.close()
            milvus.stop()

    http_fps = args.frames / http_s
    raw_fps = args.frames / raw_s
    ratio = http_fps / raw_fps
    table = Table(title=f"ingestion throughput: {args.frames} frames, batches of {args.batch}")
    for col in ("measure", "frames/s"):
        table.add_column(col)
    table.add_row("raw Embedder.encode, same batches", f"{raw_fps:.1f}")
    table.add_row("HTTP batch ingestion (SQL + blobs + embed + Milvus)", f"{http_fps:.1f}")
    table.add_row("ratio HTTP / raw (target >= 0.70)", f"{ratio:.3f}")
    console.print(table)
    console.print(f"load average: {os.getloadavg()}; frames listed back: {stored}")
    if stored != args.frames:
        raise SystemExit(f"{stored} frames stored, {args.frames} sent")
    print(f"raw_fps={raw_fps:.1f} http_fps={http_fps:.1f} ratio={ratio:.3f}")
    if args.plot is not None:
        _plot(args, raw_fps, http_fps, ratio, console)


if __name__ == "__main__":
    main()
