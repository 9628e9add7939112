"""A seeded embedded stack for the dashboard: SQL rows for a round, questions and jobs, frames
with real images in the blob store, served by ``uvicorn api.main:app`` on a free port."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
QUESTION = "Is there a red fire truck near the depot?"
ANSWER = "YES: a red fire truck is parked by the depot (uav-b)."
ROUND_ID = 7


@dataclass
class Seeded:
    url: str
    round_id: int
    question: str
    answer: str
    frame_with_image: int
    frame_without_image: int
    ask_id: str
    data_dir: Path


def _png(color: tuple[int, int, int]) -> bytes:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (320, 200), color)
    draw = ImageDraw.Draw(img)
    draw.rectangle([100, 60, 220, 140], fill=(200, 20, 20))
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def seed(database_url: str, blob_root: Path) -> dict[str, object]:
    """Migrate ``database_url`` and write one round of three UAVs, two asks and three jobs."""
    from services.blobs import FileBlobStore
    from services.db.migrate import upgrade
    from services.db.models import Frame, Memory, Round, Uav
    from services.db.session import make_engine, session_scope
    from services.jobs.models import Job
    from services.orchestrator.models import RoundDetail, RoundEvent, RoundUav
    from services.qa.models import Ask

    upgrade(database_url)
    blobs = FileBlobStore(blob_root)
    engine = make_engine(database_url)
    now = datetime.now(UTC).replace(tzinfo=None)
    frame_ids: dict[tuple[str, int], int] = {}
    with session_scope(engine) as s:
        for u in ("uav-a", "uav-b", "uav-c"):
            s.add(Uav(id=u, platform="multirotor", camera_profile={}))
        s.flush()
        for k, u in enumerate(("uav-a", "uav-b", "uav-c")):
            for i in range(12):
                image = _png((30 + 60 * k, 90, 160)) if i % 4 == 0 else None
                f = Frame(
                    uav_id=u,
                    index=i,
                    time=10.0 * i,
                    x=100.0 * k + 15.0 * i,
                    y=50.0 * k + 8.0 * i * (1 if k % 2 else -1),
                    z=40.0,
                    roll=0.0,
                    pitch=0.0,
                    yaw=0.0,
                    payload_bits=8_000_000,
                    caption=f"{u} frame {i}: road and houses",
                    caption_source="provided",
                    status="stored",
                    image_sha256=blobs.put(image) if image else None,
                )
                s.add(f)
                s.flush()
                frame_ids[(u, i)] = f.id
                s.add(Memory(frame_id=f.id, round_id=0))
        s.add(Round(id=ROUND_ID - 1, state="closed", params={"uav_ids": ["uav-a"]}))
        s.add(
            Round(id=ROUND_ID, state="uploading", params={"uav_ids": ["uav-a", "uav-b", "uav-c"]})
        )
        s.flush()
        s.add(RoundDetail(round_id=ROUND_ID, decision={"selected": ["uav-a", "uav-b"]}))
        for pos, (u, sel, p, q) in enumerate(
            [("uav-a", True, 0.12, 0.61), ("uav-b", True, 0.18, 0.83), ("uav-c", False, None, 0.22)]
        ):
            s.add(
                RoundUav(
                    round_id=ROUND_ID,
                    uav_id=u,
                    position=pos,
                    selected=sel,
                    power_w=p,
                    qom=q,
                    score=q,
                    eta=0.5,
                    frames_total=12,
                    frames_uploaded=6 if sel else 0,
                    frames_stored=5 if sel else 0,
                    upload_status="uploading" if sel else "not_selected",
                )
            )
        s.add(RoundEvent(round_id=ROUND_ID, seq=1, from_state="created", to_state="examining"))
        s.add(RoundEvent(round_id=ROUND_ID, seq=2, from_state="examining", to_state="uploading"))
        with_image, without = frame_ids[("uav-b", 4)], frame_ids[("uav-b", 5)]
        evidence = [
            {
                "memory_id": with_image,
                "caption": "red fire truck by the depot",
                "uav_id": "uav-b",
                "pose": [115.0, 82.0, 40.0, 0.0, 0.0, 0.0],
                "time": 40.0,
                "score": 0.91,
            },
            {
                "memory_id": without,
                "caption": "depot roof",
                "uav_id": "uav-b",
                "pose": [175.0, 90.0, 40.0, 0.0, 0.0, 0.0],
                "time": 50.0,
                "score": 0.55,
            },
        ]
        for n, (qid, question, answer) in enumerate(
            [("ask-old", "Where is the ambulance?", "unknown"), ("ask-new", QUESTION, ANSWER)]
        ):
            s.add(
                Ask(
                    id=qid,
                    question=question,
                    answer_type="yes_no",
                    backend="extractive",
                    request={"question": question},
                    response={
                        "id": qid,
                        "question": question,
                        "answer": answer,
                        "type": "yes_no",
                        "yes_no": True,
                        "uav_ids": ["uav-b"],
                        "evidence": evidence if n else [],
                    },
                    trace=[],
                    latency_ms=12.5 + n,
                    created_at=now - timedelta(minutes=5 - n),
                )
            )
        for j, (state, done, total) in enumerate(
            [("succeeded", 30, 30), ("running", 12, 30), ("queued", 0, 30)]
        ):
            s.add(
                Job(
                    id=f"job-{j}",
                    kind="exam",
                    state=state,
                    progress_done=done,
                    progress_total=total,
                    params={},
                    created_at=now - timedelta(minutes=9 - j),
                    updated_at=now - timedelta(minutes=3 - j),
                )
            )
    engine.dispose()
    return {"with_image": with_image, "without_image": without}


@pytest.fixture(scope="package")
def seeded_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Seeded]:
    from services.memory.server import free_port

    data_dir = tmp_path_factory.mktemp("dash") / "data"
    ids = seed(f"sqlite:///{data_dir / 'laqa.db'}", data_dir / "blobs")
    port = free_port()
    env = {
        **os.environ,
        "LAQA_DATA_DIR": str(data_dir),
        "LAQA_MILVUS_URI": f"http://127.0.0.1:{free_port()}",  # not needed by the dashboard
        "HF_HUB_OFFLINE": "1",
        "LAQA_LOG_LEVEL": "WARNING",
    }
    env.pop("LAQA_DATABASE_URL", None)
    log = open(data_dir.parent / "uvicorn.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "api.main:app",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-access-log",
        ],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                raise RuntimeError((data_dir.parent / "uvicorn.log").read_text()[-3000:])
            try:
                if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("api.main did not start in 120 s")
            time.sleep(0.3)
        yield Seeded(
            url=url,
            round_id=ROUND_ID,
            question=QUESTION,
            answer=ANSWER,
            frame_with_image=int(ids["with_image"]),
            frame_without_image=int(ids["without_image"]),
            ask_id="ask-new",
            data_dir=data_dir,
        )
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
