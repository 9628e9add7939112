"""The object index's share of ingestion time, measured batch by batch in one run.

Uploads a simulated scenario (10 UAVs, detections on) through the real ingestion write path
(``services.ingestion.ingest_frames``: SQL rows, caption embeddings, Milvus upserts) with the
ingestion hook off, and after every batch runs the hook itself
(``services.objects.index.on_frames_stored``) on the frames that batch stored. Both are timed on
the same batches, interleaved, so the machine's load hits them alike; the ratio
``index / ingestion`` is the measure (target ≤ 0.10). ``--profile FILE`` writes a cProfile of
the index calls only.

    nice -n 10 python -m benchmarks.object_index_cost [--preset town04] [--seed 21]
        [--frames-per-uav 300] [--batch 100] [--passes 2] [--profile idx.prof]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sqlalchemy import func, select  # noqa: E402

from services.blobs import FileBlobStore  # noqa: E402
from services.config import Settings  # noqa: E402
from services.db.migrate import upgrade  # noqa: E402
from services.db.session import make_engine, session_factory  # noqa: E402
from services.embedding import get_embedder  # noqa: E402
from services.ingestion import service as ingestion  # noqa: E402
from services.ingestion.schemas import FrameMeta, UavCreate  # noqa: E402
from services.memory.client import connect  # noqa: E402
from services.memory.server import MilvusLiteServer, free_port  # noqa: E402
from services.memory.store import MemoryStore  # noqa: E402
from services.objects.index import on_frames_stored  # noqa: E402
from services.objects.models import ObjectInstance, ObjectObservation  # noqa: E402


def _inputs(frames: list[Any], shift: tuple[int, float]) -> list[ingestion.FrameInput]:
    """Scenario frames as upload inputs (index and time shifted by a pass); detector boxes
    travel as boxes (the server projects them)."""
    out = []
    for i, f in enumerate(frames):
        dets = [{"label": d.label, "box": list(d.bbox)} for d in f.detections or ()][:100]
        meta = FrameMeta(
            index=f.index + shift[0], time=f.time + shift[1], pose=list(f.pose),
            caption=f.caption or None, payload_bits=f.payload_bits, detections=dets or None,
        )  # fmt: skip
        out.append(ingestion.FrameInput(meta=meta, field=f"frames[{i}]"))
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    from simulator.generate import generate_scenario

    scenario = generate_scenario(
        args.preset, seed=args.seed, n_uavs=args.uavs, frames_per_uav=args.frames_per_uav,
        detections=True,
    )  # fmt: skip
    tmp = Path(tempfile.mkdtemp(prefix="laqa-objcost-"))
    db_url = f"sqlite:///{tmp / 'laqa.db'}"
    upgrade(db_url)
    settings = Settings(
        data_dir=tmp / "data", database_url=db_url, milvus_collection_prefix="objcost",
        object_index_on_ingest=False,
    )  # fmt: skip
    embedder = get_embedder(settings)
    prof = cProfile.Profile() if args.profile else None
    ingest_s, index_s, per_batch = 0.0, 0.0, []
    with MilvusLiteServer(data_dir=tmp / "milvus", port=free_port()) as server:
        store = MemoryStore(connect(uri=server.uri), dim=embedder.dim, prefix="objcost")
        store.ensure_collections()
        ctx = ingestion.IngestContext(
            store=store, embedder=embedder, blobs=FileBlobStore(settings.blob_root),  # type: ignore[arg-type]
            settings=settings,
        )  # fmt: skip
        factory = session_factory(make_engine(db_url))
        # warm both paths (model load, spaCy, lemminflect tables) outside the measurement
        embedder.encode(["warm up"])
        from services.objects.extract import extract_captions

        extract_captions(["A red car parked next to two buses."])
        one: list[tuple[str, list[Any]]] = []
        for u in scenario.uavs:
            rows = scenario.frames_of(u.id)
            one += [(u.id, rows[i : i + args.batch]) for i in range(0, len(rows), args.batch)]
        one.sort(key=lambda b: b[1][0].time)  # UAVs upload side by side, as in a mission
        # later passes fly the same routes again, later: what a city-scale memory holds
        # (captions repeat, so ingestion's embedding cache and the extraction cache hit)
        span = max(f.time for f in scenario.frames) + 1.0
        per_uav = max(f.index for f in scenario.frames) + 1
        batches = [(p, u, rows) for p in range(args.passes) for u, rows in one]
        with factory() as s:
            for u in scenario.uavs:
                cam = {k: getattr(u.camera, k) for k in ("width", "height", "fov_deg", "pitch_deg")}
                cam["projection"] = u.camera.projection
                ingestion.upsert_uav(
                    s, data=UavCreate(id=u.id, platform=u.platform, camera_profile=cam)
                )
            s.commit()
            for p, uav_id, rows in batches:
                items = _inputs(rows, (p * per_uav, p * span))
                t0 = time.perf_counter()
                out = ingestion.ingest_frames(s, ctx, uav_id=uav_id, items=items)
                t1 = time.perf_counter()
                stored = [o.frame.id for o in out if o.frame.status == "stored"]
                if prof:
                    prof.enable()
                on_frames_stored(s, store=store, embedder=embedder, frame_ids=stored)
                if prof:
                    prof.disable()
                t2 = time.perf_counter()
                ingest_s += t1 - t0
                index_s += t2 - t1
                per_batch.append((p, len(rows), t1 - t0, t2 - t1))
            n_inst = s.scalar(select(func.count()).select_from(ObjectInstance))
            n_obs = s.scalar(select(func.count()).select_from(ObjectObservation))
    if prof:
        prof.dump_stats(args.profile)
    frames = sum(b[1] for b in per_batch)
    passes = []
    for p in range(args.passes):
        ing = sum(b[2] for b in per_batch if b[0] == p)
        idx = sum(b[3] for b in per_batch if b[0] == p)
        passes.append({"pass": p, "ingest_s": round(ing, 2), "index_s": round(idx, 2),
                       "ratio": round(idx / max(ing, 1e-9), 3)})  # fmt: skip
    return {
        "preset": args.preset,
        "seed": args.seed,
        "frames": frames,
        "batch": args.batch,
        "instances": n_inst,
        "observations": n_obs,
        "ingest_s": round(ingest_s, 2),
        "index_s": round(index_s, 2),
        "index_ms_per_frame": round(1000 * index_s / max(frames, 1), 2),
        "ingest_ms_per_frame": round(1000 * ingest_s / max(frames, 1), 2),
        "ratio_index_to_ingest": round(index_s / max(ingest_s, 1e-9), 3),
        "per_pass": passes,
        "target_ratio": 0.10,
        "load_avg": [round(v, 2) for v in os.getloadavg()],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="town04")
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--frames-per-uav", type=int, default=300)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--passes", type=int, default=2, help="the flights repeated, later in time")
    ap.add_argument("--profile", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None, help="write the JSON result here")
    args = ap.parse_args(argv)
    result = run(args)
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
