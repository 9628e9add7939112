"""``laqa doctor`` reports what works and fails with exit code 1 when something does not."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from services.memory.server import free_port

LAQA = str(Path(sys.executable).with_name("laqa"))


def _doctor(env_extra: dict[str, str]) -> tuple[int, dict[str, Any]]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LAQA_")} | env_extra
    r = subprocess.run(
        [LAQA, "doctor", "--json"], env=env, capture_output=True, text=True, timeout=180
    )
    rows = json.loads(r.stdout.strip().splitlines()[-1])
    return r.returncode, {row["check"].split(" (")[0]: row for row in rows}


def test_doctor(tmp_path: Path, milvus_server: Any) -> None:
    rc, rows = _doctor({"LAQA_DATA_DIR": str(tmp_path), "LAQA_MILVUS_URI": milvus_server.uri})
    assert rc == 0, rows
    assert all(r["ok"] for r in rows.values())
    assert "not migrated" in rows["database"]["detail"]

    dead = f"http://127.0.0.1:{free_port()}"
    rc, rows = _doctor({"LAQA_DATA_DIR": str(tmp_path), "LAQA_MILVUS_URI": dead})
    assert rc == 1
    assert not rows[f"milvus {dead}"]["ok"] and rows["database"]["ok"]
