"""Shared set-up of the GAE benchmarks: a throwaway real stack and a simulator scenario in it.

Everything is real and local: a Milvus Lite server on a free port, a SQLite database migrated by
Alembic, the packaged embedding model, frames written through the ingestion service, exams run
by ``services.gae.service.run_exam`` with the deployed QA agent as examinee.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

from rich.progress import Progress  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


@dataclass
class Stack:
    settings: Any
    engine: Any
    store: Any
    embedder: Any
    ctx: Any
    server: Any
    tmp: tempfile.TemporaryDirectory

    def close(self) -> None:
        self.engine.dispose()
        self.server.stop()
        self.tmp.cleanup()


def start_stack(*, torch_threads: int = 1) -> Stack:
    import torch

    from services.blobs import FileBlobStore
    from services.config import Settings
    from services.db.migrate import upgrade
    from services.db.session import make_engine
    from services.embedding import Embedder
    from services.ingestion.service import IngestContext
    from services.memory.client import connect
    from services.memory.server import MilvusLiteServer, free_port
    from services.memory.store import MemoryStore

    torch.set_num_threads(torch_threads)
    # a killed benchmark must still stop its Milvus server (``finally: stack.close()``)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    tmp = tempfile.TemporaryDirectory(prefix="laqa-bench-")
    root = Path(tmp.name)
    server = MilvusLiteServer(data_dir=root / "milvus", port=free_port())
    server.start(log_path=root / "milvus.log")
    settings = Settings(
        data_dir=root / "data",
        milvus_uri=server.uri,
        milvus_collection_prefix="b" + uuid.uuid4().hex[:10],
    )
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    embedder = Embedder()
    store = MemoryStore(
        connect(settings), dim=embedder.dim, prefix=settings.milvus_collection_prefix
    )
    store.ensure_collections()
    ctx = IngestContext(
        store=store,
        embedder=embedder,
        blobs=FileBlobStore(settings.blob_root),  # type: ignore[arg-type]
        settings=settings,
    )
    return Stack(settings, engine, store, embedder, ctx, server, tmp)


def ingest(
    stack: Stack,
    frames: Sequence[Any],
    *,
    target: str,
    round_id: int,
    progress: Progress | None = None,
    label: str = "ingest",
    chunk: int = 500,
) -> None:
    """Write simulator frames through the ingestion service (SQL rows + embeddings + Milvus)."""
    from services.db.session import session_scope
    from services.ingestion.schemas import FrameMeta, UavCreate
    from services.ingestion.service import FrameInput, ingest_frames, upsert_uav

    by_uav: dict[str, list[Any]] = {}
    for f in frames:
        by_uav.setdefault(f.uav_id, []).append(f)
    task = progress.add_task(label, total=len(frames)) if progress else None
    with session_scope(stack.engine) as s:
        for u in by_uav:
            upsert_uav(s, data=UavCreate(id=u))
    for u, fs in by_uav.items():
        for start in range(0, len(fs), chunk):
            part = fs[start : start + chunk]
            items = [
                FrameInput(
                    meta=FrameMeta(
                        index=f.index,
                        time=f.time,
                        pose=list(f.pose),
                        caption=f.caption or "(no caption)",
                        payload_bits=f.payload_bits,
                    ),
                    field=f"frames[{i}]",
                )
                for i, f in enumerate(part)
            ]
            with session_scope(stack.engine) as s:
                ingest_frames(s, stack.ctx, uav_id=u, items=items, target=target, round_id=round_id)
            if progress is not None and task is not None:
                progress.advance(task, len(part))


def downstream_accuracy(stack: Stack, questions: Iterable[Any], uav_ids: Sequence[str]) -> float:
    """QA accuracy of the deployed agent over the global memory restricted to ``uav_ids``."""
    from services.memory.retriever import MemoryRetriever
    from services.memory.schemas import MemoryFilter
    from services.qa.agent import answer_question
    from services.qa.scoring import judge

    retriever = MemoryRetriever(
        stack.store,
        stack.embedder,
        collection="global",
        base_filter=MemoryFilter(uav_ids=list(uav_ids)),
    )
    qs = list(questions)
    right = 0
    for q in qs:
        res = answer_question(
            retriever,
            q.question,
            top_k=stack.settings.qa_top_k,
            max_rounds=stack.settings.qa_max_rounds,
        )
        right += bool(judge(q.type, q.expected, res.as_dict()))
    return right / len(qs) if qs else 0.0


def run_one_exam(stack: Stack, **params: Any) -> dict[str, Any]:
    """Create and run one exam in-process; returns its summary."""
    from services.db.session import session_scope
    from services.gae import service as gae
    from services.gae.schemas import ExamCreate

    with session_scope(stack.engine) as s:
        exam, _ = gae.create_exam(s, data=ExamCreate(**params), settings=stack.settings)
    with session_scope(stack.engine) as s:
        return gae.run_exam(
            s,
            stack.store,
            stack.embedder,
            exam_id=exam.id,
            settings=stack.settings,
            use_cache=False,
        )


def load_average() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"
