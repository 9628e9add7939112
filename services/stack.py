"""The embedded stack's process supervisor (what ``laqa up`` runs).

Starts, in order: the loopback Milvus Lite server (when the settings point at it and nobody
serves it yet), the Alembic migrations, the retry of frames a previous run left unfinished, the
API (``uvicorn api.main:app`` or one ``api.<service>:app``) and a Celery worker. Every child
runs in its own process group with the same ``LAQA_*`` environment, so it sees the same settings;
stopping the stack stops them in reverse order (SIGTERM, then SIGKILL after a grace period).
It is a supervisor: a child that dies is restarted with exponential backoff (1 s, 2 s, 4 s …
30 s; back to 1 s once it has run a minute), each restart logged as one JSON line in
``logs/supervisor.log``, while the other children keep serving; ``stack.json`` says which child
is down and ``/readyz`` reports it (``services.observability.readiness.supervisor_check``).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from services.config import Settings
from services.memory.server import MilvusLiteServer, port_open
from services.stackstate import STATE_FILE, relative_to, write_state

REPO_ROOT = Path(__file__).resolve().parents[1]
SERVICES = ("ingestion", "qa", "allocation", "gae", "orchestrator")
BACKOFF_S = (1.0, 2.0, 4.0, 8.0, 16.0, 30.0)
HEALTHY_AFTER_S = 60.0
"""A child that ran this long before dying restarts after the first backoff step again."""


@dataclass
class Child:
    """One supervised process."""

    name: str
    process: subprocess.Popen[bytes]
    url: str = ""
    note: str = ""
    log_path: Path | None = None
    kind: str = ""
    restarts: int = 0
    started_at: float = field(default_factory=time.monotonic)
    restart_at: float | None = None
    """While down: when the supervisor restarts it (monotonic clock)."""
    failures: int = 0

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None


def child_env(settings: Settings) -> dict[str, str]:
    """The environment every child gets: the parent's plus the resolved storage settings."""
    env = dict(os.environ)
    env.update(
        {
            "LAQA_DATA_DIR": str(settings.data_dir),
            "LAQA_DATABASE_URL": settings.database_url,
            "LAQA_MILVUS_URI": settings.milvus_uri,
            "LAQA_MILVUS_PORT": str(settings.milvus_port),
            "LAQA_MILVUS_COLLECTION_PREFIX": settings.milvus_collection_prefix,
            "LAQA_BLOB_ROOT": str(settings.blob_root),
            "LAQA_BROKER_URL": settings.broker_url,
            "LAQA_RESULT_BACKEND": settings.result_backend,
            "LAQA_HOST": settings.host,
            "LAQA_PORT": str(settings.port),
            "HF_HUB_OFFLINE": env.get("HF_HUB_OFFLINE", "1"),
            "TRANSFORMERS_OFFLINE": env.get("TRANSFORMERS_OFFLINE", "1"),
            "TOKENIZERS_PARALLELISM": env.get("TOKENIZERS_PARALLELISM", "false"),
        }
    )
    if settings.scenario_roots:
        env["LAQA_SCENARIO_ROOTS"] = json.dumps([str(r) for r in settings.scenario_roots])
    path = env.get("PYTHONPATH", "")
    env["PYTHONPATH"] = str(REPO_ROOT) + (os.pathsep + path if path else "")
    return env


def pump_json_lines(stream: Any, log_path: Path, source: str) -> None:
    """Copy a child's output to its log file, one JSON object per line.

    The children log JSON themselves; what they print outside logging (Celery's shutdown
    notice, a C library's line on stderr) is wrapped as ``{"logger": "<source>.stdout", ...}``
    so a log shipper never meets a line it cannot parse.
    """
    with open(log_path, "ab") as out:
        for raw in iter(stream.readline, b""):
            line = raw.rstrip(b"\r\n")
            if not line.strip():
                continue
            if line.startswith(b"{"):
                try:
                    json.loads(line)
                except ValueError:
                    pass
                else:
                    out.write(line + b"\n")
                    out.flush()
                    continue
            rec = {
                "ts": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "level": "info",
                "logger": f"{source}.stdout",
                "message": line.decode("utf-8", "replace"),
            }
            out.write(json.dumps(rec, ensure_ascii=False).encode() + b"\n")
            out.flush()


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """Linux: the child gets SIGTERM if ``laqa up`` itself is killed (no orphans)."""
    os.setsid()
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def wait_http(url: str, *, timeout_s: float, process: subprocess.Popen[bytes] | None) -> None:
    """Poll ``url`` until it answers 200; fail fast if ``process`` exits first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            raise RuntimeError(f"{url}: the process exited with code {process.returncode}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(url, timeout=2.0).status_code == 200:
                return
        time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer within {timeout_s:.0f} s")


@dataclass
class Stack:
    """The processes of one embedded stack.

    ``service`` is ``"all"`` (every router in one process, plus a worker), one of
    :data:`SERVICES` (that app alone) or ``"worker"`` (the Celery worker alone).
    """

    settings: Settings
    service: str = "all"
    worker: bool = True
    start_timeout_s: float = 180.0
    children: list[Child] = field(default_factory=list)
    milvus: MilvusLiteServer | None = None
    notes: list[str] = field(default_factory=list)
    on_event: Any = None
    """Called with each supervisor event (a dict), e.g. to print it on the console."""

    @property
    def log_dir(self) -> Path:
        return self.settings.data_dir / "logs"

    @property
    def api_url(self) -> str:
        return f"http://{self.settings.host}:{self.settings.port}"

    def start(self) -> Stack:
        """Bring everything up; on any failure stop what already started and re-raise."""
        if self.service not in ("all", "worker", *SERVICES):
            raise ValueError(f"unknown service {self.service!r}")
        self.settings.data_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        import shutil

        shutil.rmtree(self.metrics_dir, ignore_errors=True)  # samples of an earlier run
        self.metrics_dir.mkdir()
        try:
            self._start_milvus()
            from services.db.migrate import upgrade

            upgrade(self.settings.database_url)
            if self.service in ("all", "ingestion"):
                try:
                    self._retry_unfinished()
                except Exception as exc:  # noqa: BLE001 - the API's retry endpoint remains
                    self.notes.append(f"retry of unfinished frames failed: {exc}")
            if self.service != "worker":
                self._start_api()
            if self.service == "worker" or (self.service == "all" and self.worker):
                self._start_worker()
            self._write_state()
        except BaseException:
            self.stop()
            raise
        return self

    def _start_milvus(self) -> None:
        s = self.settings
        if not s.embedded_milvus:
            self.notes.append(f"Milvus: external at {s.milvus_uri}")
            return
        if port_open("127.0.0.1", s.milvus_port):
            self.notes.append(f"Milvus: reusing the server already on port {s.milvus_port}")
            return
        self.milvus = MilvusLiteServer(
            data_dir=s.milvus_data_dir, port=s.milvus_port, fast_search=s.milvus_lite_fast_search,
            blas_threads=s.milvus_lite_blas_threads,
        )  # fmt: skip
        self.milvus.start(log_path=self.log_dir / "milvus.log", timeout_s=self.start_timeout_s)
        assert self.milvus.process is not None
        self.children.append(
            Child(
                "milvus-lite",
                self.milvus.process,
                self.milvus.uri,
                relative_to(s.milvus_data_dir, s.data_dir),
                self.log_dir / "milvus.log",
                kind="milvus",
            )
        )

    def _retry_unfinished(self) -> None:
        """Finish frames a previous run left pending or failed (crash, Milvus outage)."""
        from services.db.session import get_engine, session_scope
        from services.ingestion import service as ingestion

        engine = get_engine(self.settings)
        with session_scope(engine) as session:
            if ingestion.count_unfinished(session) == 0:
                return
            from services.blobs import get_blob_store
            from services.embedding import get_embedder
            from services.memory.client import open_store

            embedder = get_embedder(self.settings)
            ctx = ingestion.IngestContext(
                store=open_store(self.settings, dim=embedder.dim),
                embedder=embedder,
                blobs=get_blob_store(self.settings),
                settings=self.settings,
            )
            rep = ingestion.retry_pending(session, ctx)
        self.notes.append(f"retried {rep.attempted} unfinished frames: {rep.stored} stored")

    def _spawn(self, name: str, cmd: list[str], log_name: str, kind: str) -> Child:
        log_path = self.log_dir / log_name
        proc = subprocess.Popen(  # noqa: S603
            cmd,
            cwd=REPO_ROOT,
            env=child_env(self.settings) | self._supervised_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,  # noqa: PLW1509
            start_new_session=sys.platform != "linux",
        )
        assert proc.stdout is not None
        threading.Thread(
            target=pump_json_lines, args=(proc.stdout, log_path, kind), daemon=True
        ).start()
        child = Child(name, proc, log_path=log_path, kind=kind)
        self.children.append(child)
        return child

    def _supervised_env(self) -> dict[str, str]:
        """What only this stack's children get: the supervisor's pid (``/readyz`` reads
        ``stack.json`` then) and one Prometheus directory, so the API's ``/metrics`` adds up
        every child's samples (the worker's exam durations included)."""
        return {
            "LAQA_SUPERVISOR_PID": str(os.getpid()),
            "PROMETHEUS_MULTIPROC_DIR": str(self.metrics_dir),
            # one JSON object per line: no progress bars, no gRPC core lines on stderr
            "TQDM_DISABLE": "1",
            "HF_HUB_DISABLE_PROGRESS_BARS": "1",
            "TRANSFORMERS_VERBOSITY": "error",
            "GRPC_VERBOSITY": "NONE",
            "PYTHONWARNINGS": "default",
        }

    @property
    def metrics_dir(self) -> Path:
        return self.settings.data_dir / "metrics"

    def _start_api(self) -> None:
        module = "api.main" if self.service == "all" else f"api.{self.service}"
        s = self.settings
        cmd = [sys.executable, "-m", "uvicorn", f"{module}:app", "--host", s.host]
        cmd += ["--port", str(s.port), "--log-level", "warning"]
        log_config = self.log_dir / "uvicorn-logging.json"
        from services.observability.logging import uvicorn_log_config

        log_config.write_text(json.dumps(uvicorn_log_config()))
        cmd += ["--log-config", str(log_config)]
        child = self._spawn(f"api ({module})", cmd, "api.log", "api")
        child.url = self.api_url
        child.note = f"{self.api_url}/docs"
        wait_http(f"{self.api_url}/healthz", timeout_s=self.start_timeout_s, process=child.process)
        if self.service in ("all", "ingestion"):
            self._warm_up()

    def _warm_up(self) -> None:
        """Call ``/readyz`` once: it loads the embedding model and opens the Milvus collections,
        so the first upload does not pay for them (tens of seconds on a busy 2-core machine)."""
        try:
            r = httpx.get(f"{self.api_url}/readyz", timeout=self.start_timeout_s)
            self.notes.append(f"readyz: {r.status_code} {r.json().get('status', r.text[:200])}")
        except (httpx.HTTPError, ValueError) as exc:
            self.notes.append(f"readyz: {exc}")

    def _start_worker(self) -> None:
        if not (REPO_ROOT / "workers" / "celery_app.py").exists():
            self.notes.append("worker: workers/celery_app.py not present, none started")
            return
        cmd = [sys.executable, "-m", "celery", "-A", "workers.celery_app", "--quiet", "worker"]
        cmd += ["--loglevel", "INFO", "--concurrency", "1", "-n", f"laqa-{os.getpid()}@%h"]
        cmd += ["-B", "--schedule", str(self.settings.data_dir / "celerybeat-schedule")]
        child = self._spawn("celery worker", cmd, "worker.log", "worker")
        child.url = self.settings.broker_url
        child.note = "GAE exam jobs (+ beat: stale-job reaper)"
        time.sleep(0.5)
        if not child.alive():
            raise RuntimeError(f"the Celery worker exited at start; see {child.log_path}")

    def _write_state(self) -> None:
        """``stack.json``: paths relative to the data dir; ``data_dir`` only identifies it."""
        s = self.settings
        state: dict[str, Any] = {
            "version": 2,
            "pid": os.getpid(),
            "data_dir": str(s.data_dir.resolve()),
            "service": self.service,
            "host": s.host,
            "port": s.port,
            "milvus_port": s.milvus_port,
            "milvus_collection_prefix": s.milvus_collection_prefix,
            "api_url": self.api_url if self.service != "worker" else None,
            "children": [
                {
                    "name": c.name,
                    "kind": c.kind,
                    "pid": c.pid,
                    "url": c.url,
                    "log": relative_to(c.log_path, s.data_dir) if c.log_path else None,
                    "state": "running" if c.restart_at is None else "restarting",
                    "restarts": c.restarts,
                }
                for c in self.children
            ],
        }
        if s.database_url == f"sqlite:///{s.data_dir / 'laqa.db'}":
            state["database"] = "laqa.db"
        else:
            state["database_url"] = s.database_url
        write_state(s.data_dir, state)

    def rows(self) -> list[tuple[str, str, str, str]]:
        """``(component, pid, where, note)`` for the table ``laqa up`` prints."""
        out = [(c.name, str(c.pid), c.url, c.note) for c in self.children]
        out.append(("database", "-", self.settings.database_url, "migrated to head"))
        out.append(("blobs", "-", str(self.settings.blob_root), ""))
        return out

    def _event(self, event: str, **fields: Any) -> None:
        """One JSON line in ``logs/supervisor.log`` (and to ``on_event``, the console)."""
        rec = {"ts": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "level": "warning"}
        rec |= {"logger": "laqa.supervisor", "event": event, **fields}
        with contextlib.suppress(OSError), open(self.log_dir / "supervisor.log", "a") as fh:
            fh.write(json.dumps(rec) + "\n")
        if self.on_event is not None:
            self.on_event(rec)

    def supervise(self, stop_requested: Any, *, poll_s: float = 0.25) -> None:
        """Until ``stop_requested()``: restart each child that died, with backoff.

        The others keep running meanwhile; ``stack.json`` marks the dead one ``restarting``.
        """
        while not stop_requested():
            now = time.monotonic()
            changed = False
            for child in list(self.children):
                if child.restart_at is None and not child.alive():
                    ran_s = now - child.started_at
                    child.failures = 0 if ran_s >= HEALTHY_AFTER_S else child.failures + 1
                    delay = BACKOFF_S[min(child.failures, len(BACKOFF_S) - 1)]
                    child.restart_at = now + delay
                    self._event(
                        "child_exited", child=child.name, pid=child.pid,
                        code=child.process.returncode, ran_s=round(ran_s, 1), restart_in_s=delay,
                    )  # fmt: skip
                    changed = True
                elif child.restart_at is not None and now >= child.restart_at:
                    self._restart(child, stop_requested)
                    changed = True
            if changed:
                self._write_state()
            time.sleep(poll_s)

    def _restart(self, old: Child, stop_requested: Any) -> None:
        """Start ``old``'s kind again in its place; on failure schedule the next attempt."""
        idx = self.children.index(old)
        self.children.remove(old)
        count = len(self.children)
        start = {"milvus": self._start_milvus, "api": self._start_api, "worker": self._start_worker}
        try:
            if stop_requested():
                raise RuntimeError("stop requested")
            start[old.kind]()
            if len(self.children) == count:
                raise RuntimeError("nothing was started")
        except Exception as exc:  # noqa: BLE001 - a supervisor keeps trying
            for extra in self.children[count:]:
                self._kill(extra, grace_s=5.0)
            del self.children[count:]
            old.failures += 1
            delay = BACKOFF_S[min(old.failures, len(BACKOFF_S) - 1)]
            old.restart_at = time.monotonic() + delay
            self.children.insert(idx, old)
            self._event("restart_failed", child=old.name, error=str(exc)[:300], retry_in_s=delay)
            return
        new = self.children.pop()
        new.restarts, new.failures = old.restarts + 1, old.failures
        self.children.insert(idx, new)
        self._event("child_restarted", child=new.name, pid=new.pid, restarts=new.restarts)

    @staticmethod
    def _kill(child: Child, *, grace_s: float) -> None:
        if child.alive():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pid, signal.SIGTERM)
        try:
            child.process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pid, signal.SIGKILL)
            child.process.wait(timeout=grace_s)
        # the group may hold grandchildren (celery pool processes): make sure they go too
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.pid, signal.SIGKILL)

    def stop(self, *, grace_s: float = 15.0) -> None:
        """Stop children in reverse start order: SIGTERM to each group, SIGKILL if it lingers."""
        for child in reversed(self.children):
            self._kill(child, grace_s=grace_s)
        self.children.clear()
        with contextlib.suppress(FileNotFoundError):
            (self.settings.data_dir / STATE_FILE).unlink()
