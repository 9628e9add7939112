"""The round state machine on real SQLite and PostgreSQL: transitions, compare-and-set, rules."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select

from services.db.session import make_engine, session_scope
from services.errors import Conflict, InvalidInput, NotFound
from services.orchestrator import rounds
from services.orchestrator.models import RoundEvent

PARAMS = {
    "budgets": {
        "bandwidth_hz": 1e7,
        "deadline_s": 600.0,
        "noise_power_w": 1e-10,
        "p_max_w": 0.1,
        "p_sum_w": 0.3,
    },
    "solver": "pso",
}
UAVS = [{"id": "uav-01", "payload_bits": 1e9}, {"id": "uav-02", "payload_bits": 2e9}]


def _new(engine) -> int:
    with session_scope(engine) as s:
        return rounds.create(s, params=PARAMS, uavs=UAVS)


def test_transitions_follow_the_chain_and_log_each_step_once(migrated: str) -> None:
    engine = make_engine(migrated)
    rid = _new(engine)
    for a, b in zip(rounds.STATES[:-1], rounds.STATES[1:], strict=True):
        with session_scope(engine) as s:
            rounds.transition(s, rid, from_state=a, to_state=b)
    with session_scope(engine) as s:
        rnd, det = rounds.load(s, rid)
        assert rnd.state == "closed"
        assert det.version == len(rounds.STATES) - 1
        assert det.closed_at is not None
        evs = rounds.events(s, rid)
    assert [e.to_state for e in evs] == list(rounds.STATES)
    assert [e.seq for e in evs] == list(range(len(rounds.STATES)))


def test_a_stale_driver_cannot_record_a_step_twice(migrated: str) -> None:
    engine = make_engine(migrated)
    rid = _new(engine)
    with session_scope(engine) as s:
        rounds.transition(s, rid, from_state="created", to_state="pilots_received")
    with (
        pytest.raises(Conflict, match="is 'pilots_received', not 'created'"),
        session_scope(engine) as s,
    ):
        rounds.transition(s, rid, from_state="created", to_state="pilots_received")
    with session_scope(engine) as s:
        n = s.scalar(select(func.count()).select_from(RoundEvent).where(RoundEvent.round_id == rid))
    assert n == 2  # created + pilots_received, the duplicate rolled back


def test_close_only_after_merge_and_idempotent(migrated: str) -> None:
    engine = make_engine(migrated)
    rid = _new(engine)
    with pytest.raises(Conflict, match="only a merged round can be closed"):
        rounds.close(engine, rid)
    for a, b in zip(rounds.STATES[:-2], rounds.STATES[1:-1], strict=True):
        with session_scope(engine) as s:
            rounds.transition(s, rid, from_state=a, to_state=b)
    assert rounds.close(engine, rid) == "closed"
    assert rounds.close(engine, rid) == "closed"
    with session_scope(engine) as s:
        assert [e.to_state for e in rounds.events(s, rid)].count("closed") == 1


def test_new_eta_prior_reselects_only_before_uploads(migrated: str) -> None:
    engine = make_engine(migrated)
    rid = _new(engine)
    with pytest.raises(Conflict):
        rounds.reselect(engine, rid, eta_prior={"uav-01": 0.5})
    for a, b in zip(rounds.STATES[:4], rounds.STATES[1:5], strict=True):
        with session_scope(engine) as s:
            rounds.transition(s, rid, from_state=a, to_state=b)
    with pytest.raises(InvalidInput, match="eta_prior"):
        rounds.reselect(engine, rid, eta_prior={"uav-99": 0.5})
    rounds.reselect(engine, rid, eta_prior={"uav-01": 0.9, "uav-02": 0.1})
    with session_scope(engine) as s:
        rnd, det = rounds.load(s, rid)
        assert rnd.state == "exams_done"
        assert det.eta_prior == {"uav-01": 0.9, "uav-02": 0.1}
        assert [u.eta for u in rounds.uavs_of(s, rid)] == [0.9, 0.1]
        assert rounds.events(s, rid)[-1].detail == {"reselect": True}


def test_unknown_round_is_not_found(migrated: str) -> None:
    engine = make_engine(migrated)
    with pytest.raises(NotFound, match="round_id 424242"):
        rounds.close(engine, 424242)


def test_lease_blocks_a_second_live_driver_but_not_a_dead_one(migrated: str) -> None:
    engine = make_engine(migrated)
    rid = _new(engine)
    assert rounds.acquire_lease(engine, rid, "otherhost:1")
    assert not rounds.acquire_lease(engine, rid, "me:2")  # other machine, unexpired lease
    rounds.release_lease(engine, rid, "otherhost:1")
    import socket

    dead = f"{socket.gethostname()}:999999"  # a pid that does not exist here
    assert rounds.acquire_lease(engine, rid, dead)
    assert rounds.acquire_lease(engine, rid, f"{socket.gethostname()}:1")
