"""Start the embedded stack for the demo and the end-to-end tests.

Prefers the project's launcher (``services.stack``, what ``laqa up`` runs); when that is not
importable, starts the same three processes itself: the Milvus Lite server, the all-in-one app
(uvicorn ``api.main:app``) and a Celery worker, all on loopback under one data directory.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from services.config import Settings
from services.memory.server import MilvusLiteServer, free_port

WORKER_APPS = ("workers.celery_app:celery_app", "workers.celery_app:app")


def stack_env(settings: Settings) -> dict[str, str]:
    """Environment that makes a child process read exactly these settings."""
    env = dict(os.environ)
    env.update(
        {
            "LAQA_DATA_DIR": str(settings.data_dir),
            "LAQA_DATABASE_URL": settings.database_url,
            "LAQA_MILVUS_URI": settings.milvus_uri,
            "LAQA_MILVUS_PORT": str(settings.milvus_port),
            "LAQA_MILVUS_COLLECTION_PREFIX": settings.milvus_collection_prefix,
            "LAQA_BROKER_URL": settings.broker_url,
            "LAQA_RESULT_BACKEND": settings.result_backend,
            "LAQA_HOST": settings.host,
            "LAQA_PORT": str(settings.port),
            "HF_HUB_OFFLINE": "1",
            "TRANSFORMERS_OFFLINE": "1",
            "TOKENIZERS_PARALLELISM": "false",
            "PYTHONUNBUFFERED": "1",
            "LAQA_AUTH_ENABLED": "true" if settings.auth_enabled else "false",
        }
    )
    # The keys the stack uses for its own calls (the demo's; see services.auth.bootstrap).
    for name, value in (("LAQA_API_KEY", settings.api_key), ("LAQA_UAV_KEYS", settings.uav_keys)):
        if value:
            env[name] = value if isinstance(value, str) else json.dumps(value)
    if settings.scenario_roots:
        env["LAQA_SCENARIO_ROOTS"] = json.dumps([str(r) for r in settings.scenario_roots])
    env.pop("LAQA_CONFIG_FILE", None)
    return env


def demo_settings(data_dir: Path, **overrides: Any) -> Settings:
    """Settings of a private embedded stack under ``data_dir`` on free loopback ports."""
    return Settings(
        data_dir=data_dir,
        milvus_port=overrides.pop("milvus_port", None) or free_port(),
        port=overrides.pop("port", None) or free_port(),
        **overrides,
    )


def _worker_app() -> str | None:
    for spec in WORKER_APPS:
        mod, _, attr = spec.partition(":")
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        if getattr(m, attr, None) is not None:
            return spec
    return None


def wait_http(url: str, *, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process serving {url} exited with code {proc.returncode}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(url, timeout=1.0).status_code < 500:
                return
        time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer within {timeout_s} s")


@dataclass
class LocalStack:
    """Milvus Lite server + all-in-one API + Celery worker for one data directory."""

    settings: Settings
    log_dir: Path
    worker: bool = True
    milvus: MilvusLiteServer | None = None
    procs: list[subprocess.Popen] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://{self.settings.host}:{self.settings.port}"

    def start(self, *, timeout_s: float = 120.0) -> LocalStack:
        from services.db.migrate import upgrade

        self.log_dir.mkdir(parents=True, exist_ok=True)
        s = self.settings
        s.data_dir.mkdir(parents=True, exist_ok=True)
        if s.embedded_milvus:  # else: a Milvus that runs already (tests share one)
            self.milvus = MilvusLiteServer(
                data_dir=s.milvus_data_dir,
                port=s.milvus_port,
                fast_search=s.milvus_lite_fast_search,
                blas_threads=s.milvus_lite_blas_threads,
            )
            self.milvus.start(log_path=self.log_dir / "milvus.log")
        upgrade(s.database_url)
        env = stack_env(s)
        api_cmd = [sys.executable, "-m", "uvicorn", "api.main:app", "--host", s.host]
        api_cmd += ["--port", str(s.port), "--log-level", "warning"]
        self.procs.append(self._spawn(api_cmd, env, "api.log"))
        if self.worker:
            app = _worker_app()
            if app is not None:
                from workers.celery_app import gae_queue

                cmd = [sys.executable, "-m", "celery", "-A", app, "worker", "--pool", "solo"]
                cmd += ["-Q", gae_queue(), "--loglevel", "WARNING", "--without-heartbeat"]
                cmd += ["--without-gossip", "--without-mingle"]
                self.procs.append(self._spawn(cmd, env, "worker.log"))
        wait_http(self.url + "/healthz", timeout_s=timeout_s, proc=self.procs[0])
        return self

    def _spawn(self, cmd: list[str], env: dict[str, str], log: str) -> subprocess.Popen:
        out = open(self.log_dir / log, "ab")  # noqa: SIM115 - lives as long as the child
        return subprocess.Popen(  # noqa: S603
            cmd,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=str(Path(__file__).resolve().parents[1]),  # the repository root
            start_new_session=True,
        )

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in reversed(self.procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        self.procs.clear()
        if self.milvus is not None:
            self.milvus.stop()
            self.milvus = None

    def __enter__(self) -> LocalStack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_stack(settings: Settings, *, log_dir: Path, worker: bool = True) -> Any:
    """The project launcher when it offers one for these settings, else :class:`LocalStack`.

    Either way the result has ``url`` and ``stop()``.
    """
    try:
        stack_mod = importlib.import_module("services.stack")
    except ImportError:
        stack_mod = None
    factory = getattr(stack_mod, "EmbeddedStack", None) if stack_mod else None
    if factory is not None:
        try:
            stack = factory(settings)
            started = stack.start()
            return started if started is not None else stack
        except TypeError:
            pass
    return LocalStack(settings, log_dir=log_dir, worker=worker).start()
