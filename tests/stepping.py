"""Run a process group in short slices until a condition holds, and leave it frozen there.

Why: a fault test must land its fault mid-job. Polling a running worker and then stopping it
races the worker (stop 28's CI: all 40 answers were in before the poll saw the third). Here
the worker only runs between SIGCONT and SIGSTOP, a few milliseconds at a time, and the
condition is read while it is stopped, so what the test then asserts is what it read.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable

SLICE_S = 0.02  # far less than a worker needs for many answers (each embeds and commits)


def freeze_when(
    pgid: int, pred: Callable[[], bool], *, timeout_s: float, what: str, slice_s: float = SLICE_S
) -> None:
    """Step process group ``pgid`` until ``pred()`` is true; return with the group stopped.

    The caller resumes it with ``os.killpg(pgid, signal.SIGCONT)`` (or kills it). On timeout
    (AssertionError naming ``what``) or an error in ``pred`` the group is resumed first.
    """
    deadline = time.monotonic() + timeout_s
    os.killpg(pgid, signal.SIGSTOP)
    try:
        while not pred():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s}s waiting for {what}")
            os.killpg(pgid, signal.SIGCONT)
            time.sleep(slice_s)
            os.killpg(pgid, signal.SIGSTOP)
    except BaseException:  # resumed, so the fixtures' SIGTERM teardown is not left waiting
        os.killpg(pgid, signal.SIGCONT)
        raise
