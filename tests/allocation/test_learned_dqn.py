"""DQN baseline: the feasibility mask is the exact test, decisions are feasible, weights ship."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.allocation.feasibility import is_feasible, min_power
from services.allocation.learned.dqn import N_INPUT, SHIPPED_WEIGHTS, DQNSolver, SelectionEnv
from services.allocation.learned.instances import random_instance, random_instances
from services.allocation.solvers import solve
from services.errors import InvalidInput


def test_mask_admits_exactly_the_feasible_additions() -> None:
    rng = np.random.default_rng(11)
    for _ in range(8):
        inst = random_instance(rng, int(rng.integers(2, 16)), p_sum_w=float(rng.choice([0.1, 0.3])))
        env = SelectionEnv(inst, 20)
        while True:
            idx, x, outs = env.candidates()
            assert x.shape == (idx.size, N_INPUT)
            for i, p in zip(idx, outs, strict=True):  # powers are the exact minimal powers
                trial = np.zeros(inst.k, dtype=bool)
                trial[[*env.members, i]] = True
                ref = min_power(inst, trial)[[*env.members, i]]
                np.testing.assert_allclose(p, ref, rtol=1e-7)
            for i in range(inst.k):
                if i in env.members:
                    continue
                trial = np.zeros(inst.k, dtype=bool)
                trial[[*env.members, i]] = True
                assert (i in idx) == is_feasible(inst, trial)
            if idx.size == 0:
                break
            a = int(rng.integers(idx.size))
            env.add(int(idx[a]), outs[a])


@pytest.fixture(scope="module")
def tiny_dqn() -> DQNSolver:
    return DQNSolver(episodes=25, batch_size=16, target_every=20, seed=1).fit(
        lambda rng, k: random_instance(rng, k)
    )


def test_tiny_training_runs_and_round_trips(tiny_dqn, tmp_path) -> None:
    assert tiny_dqn.episodes_run_ == 25
    assert len(tiny_dqn.returns_) == 25 and all(r >= 0 for r in tiny_dqn.returns_)
    loaded = DQNSolver.load(tiny_dqn.save(tmp_path / "d.pt"))
    for inst in random_instances(8, 10, 5):
        a, b = tiny_dqn.predict(inst), loaded.predict(inst)
        assert a.feasible
        np.testing.assert_array_equal(a.selected, b.selected)


def test_training_time_cap_stops_early() -> None:
    model = DQNSolver(episodes=10_000, max_train_s=1.0, seed=2).fit(
        lambda rng, k: random_instance(rng, k)
    )
    assert 0 < model.episodes_run_ < 10_000


def test_too_many_uavs_refused() -> None:
    with pytest.raises(InvalidInput, match="uavs: .*K_max = 20"):
        solve(random_instance(np.random.default_rng(0), 21), "dqn")


def test_shipped_dqn_is_feasible_and_close_to_exact() -> None:
    card = json.loads(SHIPPED_WEIGHTS.with_suffix(".json").read_text())
    assert card["label_solver"] is None  # reward only
    ratios = []
    for inst in random_instances(77, 10, 25):
        dec = solve(inst, "dqn")
        assert dec.feasible and dec.solver == "dqn"
        ratios.append(dec.objective / solve(inst, "exact").objective)
    assert np.mean(ratios) >= 0.9


def test_same_seed_same_q_network() -> None:
    def make(rng, k):  # noqa: ANN001, ANN202
        return random_instance(rng, k)

    a = DQNSolver(episodes=12, batch_size=16, seed=4).fit(make)
    b = DQNSolver(episodes=12, batch_size=16, seed=4).fit(make)
    for (wa, ba), (wb, bb) in zip(a.numpy_layers_, b.numpy_layers_, strict=True):
        np.testing.assert_array_equal(wa, wb)
        np.testing.assert_array_equal(ba, bb)
