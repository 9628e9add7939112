"""`laqa allocate --input FILE --json` prints exactly the API's response JSON, and serving
``auto`` or ``l2m_set`` from the CLI never imports torch."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from services.allocation.schemas import EXAMPLE_REQUEST
from tests.allocation.helpers import small_instance
from tests.allocation.test_api import request_from_instance

ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cli.main", "allocate", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def without_timing(body: dict) -> dict:
    body = dict(body)
    body.pop("solve_time_s")
    return body


def test_cli_json_equals_api_json(tmp_path: Path, allocation_url: str) -> None:
    req = request_from_instance(small_instance(6, seed=11), "exact")
    path = tmp_path / "req.json"
    path.write_text(json.dumps(req))
    out = run_cli("--input", str(path), "--json")
    assert out.returncode == 0, out.stderr
    local = json.loads(out.stdout)  # stdout is nothing but the JSON
    api = httpx.post(allocation_url + "/allocate", json=req, timeout=60).json()
    assert without_timing(local) == without_timing(api)
    remote = run_cli("--input", str(path), "--json", "--url", allocation_url)
    assert remote.returncode == 0, remote.stderr
    assert without_timing(json.loads(remote.stdout)) == without_timing(api)


def test_cli_reports_bad_input_on_stderr(tmp_path: Path) -> None:
    req = dict(EXAMPLE_REQUEST, bandwidth_hz=0)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(req))
    out = run_cli("--input", str(path), "--json")
    assert out.returncode != 0
    assert out.stdout == "" and "bandwidth_hz" in out.stderr


# The CLI in a child process, reporting on stderr whether torch was imported by the end.
CHILD = (
    "import json, sys\n"
    "from cli.main import app\n"
    "try:\n    app(sys.argv[1:])\nexcept SystemExit as exc:\n    code = exc.code\n"
    "print(json.dumps({'code': code, 'torch': 'torch' in sys.modules}), file=sys.stderr)\n"
)


@pytest.mark.parametrize("solver", ["auto", "l2m_set"])
def test_cli_serves_auto_and_set_l2m_without_torch(tmp_path: Path, solver: str) -> None:
    path = tmp_path / "req.json"
    path.write_text(json.dumps(request_from_instance(small_instance(10, seed=12), "exact")))
    out = subprocess.run(
        [sys.executable, "-c", CHILD, "allocate", "-i", str(path), "--json", "--solver", solver],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    report = json.loads(out.stderr.strip().splitlines()[-1])
    assert report["code"] == 0, out.stderr
    body = json.loads(out.stdout)
    assert body["solver"] == solver and body["feasible"] is True
    assert report["torch"] is False
