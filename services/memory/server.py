"""Start and stop a loopback Milvus Lite server.

Milvus Lite locks its data directory to one process, so the embedded stack runs
``milvus-lite server`` once and every process (API, workers, CLI) connects to it by URI, exactly as
it would to a Milvus standalone deployment. It runs through ``services.memory.lite_server``:
the same server, with corrupt index sidecars rebuilt and (unless ``fast_search=False``) a
vectorised search executor.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tenacity import RetryError, Retrying, retry_if_result, stop_after_delay, wait_fixed

_REPO = Path(__file__).resolve().parents[2]  # so ``-m services.memory.lite_server`` resolves


def free_port() -> int:
    """A TCP port that was free on loopback a moment ago."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def port_open(host: str, port: int, timeout_s: float = 0.2) -> bool:
    with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=timeout_s):
        return True
    return False


@dataclass
class MilvusLiteServer:
    """A running ``milvus-lite server`` child process."""

    data_dir: Path
    port: int
    host: str = "127.0.0.1"
    process: subprocess.Popen[bytes] | None = None
    fast_search: bool = True  # settings.milvus_lite_fast_search; see services.memory.lite_search
    blas_threads: int = 0  # settings.milvus_lite_blas_threads (0: BLAS default); lite_server

    @property
    def uri(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self, *, timeout_s: float = 60.0, log_path: Path | None = None) -> MilvusLiteServer:
        """Spawn the server and wait until it accepts connections."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "services.memory.lite_server"]
        if not self.fast_search:
            cmd.append("--stock-search")
        cmd += ["--blas-threads", str(self.blas_threads)]
        log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
        cmd += ["server", "--data-dir", str(self.data_dir), "--host", self.host]
        cmd += ["--port", str(self.port)]
        self.process = subprocess.Popen(  # noqa: S603
            cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=_REPO
        )

        def listening() -> bool:
            if self.process is not None and self.process.poll() is not None:
                raise RuntimeError(
                    f"milvus-lite server exited with code {self.process.returncode} "
                    f"(data dir {self.data_dir}, port {self.port})"
                )
            return port_open(self.host, self.port)

        waiting = Retrying(  # poll every 0.1 s until it listens, dies, or the time is up
            retry=retry_if_result(lambda up: not up),
            stop=stop_after_delay(timeout_s),
            wait=wait_fixed(0.1),
            sleep=time.sleep,
        )
        try:
            waiting(listening)
        except RetryError:
            self.stop()
            raise TimeoutError(
                f"milvus-lite server did not listen on {self.uri} in {timeout_s} s"
            ) from None
        return self

    def stop(self, *, kill: bool = False, timeout_s: float = 15.0) -> None:
        """Stop the server (SIGTERM, or SIGKILL with ``kill=True`` to simulate a crash)."""
        proc = self.process
        if proc is None or proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL if kill else signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=timeout_s)

    def __enter__(self) -> MilvusLiteServer:
        return self.start() if self.process is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()
