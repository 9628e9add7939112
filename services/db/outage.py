"""The database being unreachable (restarting, failing over) is waited out, not reported.

Whatever would record a failure (a round's state, a job's outcome) lives in that database too,
so a long-running piece of work that loses it pauses and resumes once it answers again, for up
to ``MAX_OUTAGE_S``. One tenacity policy for every such caller (rounds, exam jobs).
"""

from __future__ import annotations

import logging
import time

from sqlalchemy import exc as sa_exc
from tenacity import (
    RetryCallState,
    Retrying,
    retry_if_exception_type,
    stop_after_delay,
    wait_exponential,
)

log = logging.getLogger(__name__)

DATABASE_DOWN = (sa_exc.OperationalError, sa_exc.InterfaceError, sa_exc.TimeoutError)
"""What SQLAlchemy raises while the database is down or out of connections (not a bug)."""

MAX_OUTAGE_S = 300.0
"""How long work waits for the database before it gives up (and the error propagates)."""


def outage_retrying(what: str, *, max_outage_s: float = MAX_OUTAGE_S) -> Retrying:
    """Retry a callable while it raises ``DATABASE_DOWN``: 0.5 s, 1 s, ... at most 5 s apart,
    for ``max_outage_s`` seconds from the call's first try; then the last error is raised."""

    def _log(state: RetryCallState) -> None:
        exc = state.outcome.exception() if state.outcome else None
        log.warning("database unavailable, %s waits (try %d): %s", what, state.attempt_number, exc)

    return Retrying(
        retry=retry_if_exception_type(DATABASE_DOWN),
        stop=stop_after_delay(max_outage_s),
        wait=wait_exponential(multiplier=0.5, max=5.0),
        before_sleep=_log,
        sleep=time.sleep,
        reraise=True,
    )
