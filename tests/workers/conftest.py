"""Real Celery workers as subprocesses, on the SQLite broker or on Redis at 127.0.0.1:6379.

Each test gets its own database, Milvus prefix, queue name and Redis key prefix, so parallel
runs never see each other's jobs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from services.config import Settings

REPO = Path(__file__).resolve().parents[2]


def broker_settings(base: Settings, broker: str, tmp_path: Path) -> Settings:
    if broker == "redis":
        extra = {
            "broker_url": "redis://127.0.0.1:6379/0",
            "result_backend": "redis://127.0.0.1:6379/0",
        }
    else:
        extra = {
            "broker_url": f"sqla+sqlite:///{tmp_path / 'broker.db'}",
            "result_backend": f"db+sqlite:///{tmp_path / 'results.db'}",
        }
    # the producer side of queue_env (set after ``base`` was built): queue and Redis key prefix
    extra["gae_queue"] = os.environ.get("LAQA_GAE_QUEUE", base.gae_queue)
    extra["broker_key_prefix"] = os.environ.get("LAQA_BROKER_KEY_PREFIX", base.broker_key_prefix)
    return base.model_copy(update={**extra, "job_heartbeat_s": 0.5, "job_stale_after_s": 3.0})


@pytest.fixture(params=["sqla", "redis"])
def broker(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def queue_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """A queue and key prefix unique to this test, set for this process and its workers."""
    tag = uuid.uuid4().hex[:10]
    env = {"LAQA_GAE_QUEUE": f"laqa-gae-{tag}", "LAQA_BROKER_KEY_PREFIX": f"laqa-t-{tag}:"}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    return env


def worker_env(settings: Settings, queue_env: dict[str, str]) -> dict[str, str]:
    env = dict(os.environ)
    env.update(queue_env)
    env.update(
        {
            "LAQA_DATA_DIR": str(settings.data_dir),
            "LAQA_DATABASE_URL": settings.database_url,
            "LAQA_MILVUS_URI": settings.milvus_uri,
            "LAQA_MILVUS_COLLECTION_PREFIX": settings.milvus_collection_prefix,
            "LAQA_BROKER_URL": settings.broker_url,
            "LAQA_RESULT_BACKEND": settings.result_backend,
            "LAQA_JOB_HEARTBEAT_S": str(settings.job_heartbeat_s),
            "LAQA_JOB_STALE_AFTER_S": str(settings.job_stale_after_s),
            "HF_HUB_OFFLINE": "1",
            "TOKENIZERS_PARALLELISM": "false",
            "OMP_NUM_THREADS": "1",
        }
    )
    return env


def spawn_worker(env: dict[str, str], name: str, log_path: Path) -> subprocess.Popen[bytes]:
    """``celery worker`` on ``env``'s queue (solo pool: the task runs in the process a test
    kills), in its own session, its output appended to ``log_path``."""
    cmd = [sys.executable, "-m", "celery", "-A", "workers.celery_app:celery_app", "worker"]
    cmd += ["-P", "solo", "-Q", env["LAQA_GAE_QUEUE"], "-n", f"{name}@%h", "-l", "info"]
    cmd += ["--without-gossip", "--without-mingle", "--without-heartbeat"]
    log = open(log_path, "ab")  # noqa: SIM115 - the child owns it
    try:
        return subprocess.Popen(  # noqa: S603
            cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    finally:
        log.close()


@pytest.fixture
def start_worker(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start ``celery worker`` processes; SIGKILLed at the test's end if still running."""
    procs: list[subprocess.Popen[bytes]] = []

    def start(env: dict[str, str], name: str) -> subprocess.Popen[bytes]:
        proc = spawn_worker(env, name, tmp_path / f"{name}.log")
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)
