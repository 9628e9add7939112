"""PostgreSQL crashes and comes back in the middle of a collection round: it closes, once.

The real stack (``demo.launch.LocalStack``: the all-in-one API under uvicorn, a Celery worker,
the session's Milvus Lite server) runs on a private PostgreSQL cluster (see ``conftest.py``:
never the shared server). A scenario round is started with ``POST /rounds`` and driven by the
API's background driver; once its uploads are under way PostgreSQL is stopped the hard way
(``pg_ctl -m immediate``), held down a few seconds and started again. The round must still
close by itself, with every state entered once and exactly the rows and vectors one clean
round gives: nothing lost, nothing duplicated.
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import func, select

from demo.launch import LocalStack
from demo.pipeline import ingest_uavs, simulate
from services.config import Settings
from services.db.models import Frame, Memory, Pilot
from services.db.session import make_engine, session_scope
from services.memory.client import connect
from services.memory.server import free_port
from services.memory.store import MemoryStore
from services.orchestrator import rounds
from services.orchestrator.clients import make_clients
from simulator.fleet import ScenarioFleet
from tests.hardening_faults.conftest import PrivatePostgres, wait_until

pytestmark = pytest.mark.fault

FRAMES = 20
PILOTS = 3
DOWN_S = 8.0


def _state(engine: Any, rid: int) -> tuple[str, int]:
    """The round's state and the frames uploaded so far (SQL, not HTTP: the API may be 503)."""
    with session_scope(engine) as s:
        rnd = rounds.load(s, rid)[0]
        return rnd.state, sum(u.frames_uploaded for u in rounds.uavs_of(s, rid))


def test_postgres_restart_mid_round_closes_it_once(
    private_pg: PrivatePostgres, milvus_server: Any, tmp_path: Path
) -> None:
    db_url = private_pg.create_database("laqa_r_")
    prefix = "t" + uuid.uuid4().hex[:12]
    settings = Settings(
        data_dir=tmp_path / "data",
        database_url=db_url,
        milvus_uri=milvus_server.uri,
        milvus_collection_prefix=prefix,
        port=free_port(),
        scenario_roots=[tmp_path / "scenario"],
        auth_enabled=False,
    )
    scen = simulate(tmp_path / "scenario", seed=3, uavs=3, frames=FRAMES)
    stack = LocalStack(settings, log_dir=tmp_path / "logs").start(timeout_s=300)
    engine = make_engine(db_url)
    try:
        fleet = ScenarioFleet(root=scen)
        m0 = fleet.initial_memory_uavs
        clients = make_clients(settings)
        ingest_uavs(clients.ingestion, fleet, m0, round_id=0)
        clients.close()
        body = {
            "fleet": {"kind": "scenario", "scenario_dir": str(scen), "upload_batch": 4},
            "exam": {"questions_per_uav": 2, "pilots_per_uav": PILOTS},
            "budgets": {"p_sum_w": 0.3, "p_max_w": 0.1},  # generous: new UAVs upload too
        }
        r = httpx.post(f"{stack.url}/rounds", json=body, timeout=60)
        assert r.status_code == 202, r.text
        rid = r.json()["id"]

        def uploading() -> bool:
            state, uploaded = _state(engine, rid)
            assert state not in ("failed", "closed"), f"the round ended before the fault: {state}"
            return state == "uploads_requested" and uploaded > 0

        wait_until(uploading, timeout_s=300, what="the round's uploads to start")
        private_pg.stop("immediate")
        try:
            time.sleep(DOWN_S)  # the outage itself: what the driver and the services must ride
        finally:
            private_pg.start()

        def ended() -> bool:
            return _state(engine, rid)[0] in ("closed", "failed")

        wait_until(ended, timeout_s=300, what="the round to end after the restart")
        round_view = httpx.get(f"{stack.url}/rounds/{rid}", timeout=60).json()
        assert round_view["state"] == "closed", round_view.get("error")

        with session_scope(engine) as s:
            evs = rounds.events(s, rid)
            uavs = rounds.uavs_of(s, rid)
            n_frames = s.scalar(select(func.count()).select_from(Frame))
            n_memories = s.scalar(select(func.count()).select_from(Memory))
            n_pilots = s.scalar(
                select(func.count()).select_from(Pilot).where(Pilot.round_id == rid)
            )
            mem_round = dict(
                s.execute(select(Memory.round_id, func.count()).group_by(Memory.round_id)).all()
            )
        assert [e.to_state for e in evs] == list(rounds.STATES)  # every step recorded once
        selected = [u for u in uavs if u.selected]
        assert selected, "the round selected nobody: the test would prove nothing"
        assert all(u.frames_uploaded == FRAMES and u.upload_status == "complete" for u in selected)
        new = [u.uav_id for u in selected if u.uav_id not in m0]
        assert new, "no new UAV uploaded: the outage met no upload"

        pilot_keys = {
            (u, f.index) for u in fleet.uav_ids for f in fleet.pilots(u, count=PILOTS, round_id=rid)
        }
        all_keys = {(u, f.index) for u in m0 + new for f in fleet.frames(u)} | pilot_keys
        assert n_frames == len(all_keys)
        assert n_pilots == len(pilot_keys)
        assert mem_round.get(rid, 0) == FRAMES * len(new)
        assert n_memories == FRAMES * (len(m0) + len(new))
        store = MemoryStore(connect(settings), dim=384, prefix=prefix)
        assert store.count("global") == n_memories
    finally:
        engine.dispose()
        stack.stop()
        MemoryStore(connect(settings), dim=384, prefix=prefix).drop_collections()
