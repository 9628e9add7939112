"""``laqa up`` with auth on (its default): says how to get a key, refuses calls without one, and
gives the orchestrator a key of its own for the run, revoked when the stack stops."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from services.memory.server import free_port

LAQA = str(Path(sys.executable).with_name("laqa"))


def _env(data_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")}
    return env | {"LAQA_DATA_DIR": str(data_dir), "COLUMNS": "200"}


def _keys(data_dir: Path, *args: str) -> str:
    r = subprocess.run(  # noqa: S603
        [LAQA, "keys", *args], env=_env(data_dir), capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_up_with_auth_on(tmp_path: Path) -> None:
    data_dir = tmp_path / "stack"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    out = tmp_path / "up.log"
    cmd = [LAQA, "up", "--service", "orchestrator", "--data-dir", str(data_dir)]
    cmd += ["--port", str(port), "--milvus-port", str(free_port())]
    with open(out, "wb") as log:
        proc = subprocess.Popen(cmd, env=_env(data_dir), stdout=log, stderr=subprocess.STDOUT)  # noqa: S603
    try:
        deadline = time.monotonic() + 240
        while not (data_dir / "stack.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, out.read_text()[-3000:]
            time.sleep(0.3)
        text = out.read_text()
        assert "no API key exists yet" in text and "laqa keys create --role admin" in text
        assert httpx.get(f"{url}/rounds/1", timeout=30).status_code == 401
        own = [k for k in json.loads(_keys(data_dir, "list", "--json")) if "laqa up" in k["name"]]
        assert [(k["role"], k["revoked_at"]) for k in own] == [("fleet", None)]
        admin = _keys(data_dir, "create", "--role", "admin").strip().splitlines()[-1]
        r = httpx.get(f"{url}/rounds/1", headers={"X-API-Key": admin}, timeout=30)
        assert r.status_code == 404, r.text  # authorized; there is no round 1
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = {k["id"]: k for k in json.loads(_keys(data_dir, "list", "--json"))}
    assert rows[own[0]["id"]]["revoked_at"] is not None  # the run's own key died with it
    assert sum(1 for k in rows.values() if k["revoked_at"] is None) == 1  # the admin key
    assert admin.split("_", 2)[2] not in out.read_text() + "".join(
        p.read_text(errors="replace") for p in (data_dir / "logs").glob("*.log")
    )
