"""A service app for the crash test: one POST that hangs the first time it ever runs.

Run as ``uvicorn tests.hardening.crash_app:app`` with ``LAQA_*`` settings in the environment and
``LAQA_TEST_CRASH_MARKER`` naming a file: the first request creates the marker and hangs (the
test kills the process with SIGKILL meanwhile); later requests, in a restarted process, see the
marker and answer at once. Every call appends a line to the marker, so the test counts runs.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from fastapi import APIRouter

from api.app_factory import create_app

router = APIRouter(tags=["test"])


@router.post("/work", status_code=201, summary="Hangs on its first run ever, then answers")
def work(body: dict[str, Any]) -> dict[str, Any]:
    marker = Path(os.environ["LAQA_TEST_CRASH_MARKER"])
    first = not marker.exists()
    with marker.open("a") as f:
        f.write("run\n")
    if first:
        time.sleep(120)  # killed long before this ends
    return {"done": True, "body": body}


app = create_app("LAQA crash test", [router], readiness_checks=[])
