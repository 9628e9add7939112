"""Every registered solver against the exact optimum, and feasibility of every decision."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.allocation.exact import branch_and_bound
from services.allocation.feasibility import is_feasible, min_power
from services.allocation.problem import Instance, delivered, within_budget
from services.allocation.solvers import available_solvers, solve
from services.errors import InvalidInput
from tests.allocation.helpers import small_instance, tight_instance

PROMISE_FEASIBLE = ["exact", "pso", "waterfilling", "comcen", "sencen", "semcom", "remember"]
BASELINES = ["comcen", "sencen", "faircen", "greedy", "semcom", "remember", "tradeoff"]


def brute_force(inst: Instance) -> float:
    best = 0.0
    for bits in range(1 << inst.k):
        mask = np.array([(bits >> i) & 1 for i in range(inst.k)], dtype=bool)
        val = float(inst.weights[mask].sum())
        if val > best and is_feasible(inst, mask):
            best = val
    return best


@pytest.mark.parametrize("seed", range(6))
def test_exact_equals_brute_force(seed: int) -> None:
    inst = tight_instance(8, seed)
    mask, _ = branch_and_bound(inst)
    assert float(inst.weights[mask].sum()) == pytest.approx(brute_force(inst), rel=1e-12)
    assert is_feasible(inst, mask)


def test_every_builtin_is_registered() -> None:
    names = available_solvers()
    for name in ["exact", "pso", "waterfilling", *BASELINES]:
        assert name in names


def test_pso_keeps_99_percent_of_the_optimum_at_k10() -> None:
    ratios = []
    for seed in range(20):
        inst = small_instance(10, seed=100 + seed)
        opt = solve(inst, "exact").objective
        got = solve(inst, "pso")
        assert got.feasible
        ratios.append(got.objective / opt if opt > 0 else 1.0)
    assert np.mean(ratios) >= 0.99, ratios
    assert max(ratios) <= 1 + 1e-9


MINE = ["exact", "pso", "waterfilling", *BASELINES]


@pytest.mark.parametrize("name", MINE)
def test_no_solver_beats_exact_and_promised_feasibility_holds(name: str) -> None:
    for seed in range(4):
        inst = tight_instance(8, seed)
        opt = solve(inst, "exact").objective
        d = solve(inst, name)
        assert d.selected.shape == (inst.k,) and d.power_w.shape == (inst.k,)
        assert d.solver == name and d.solve_time_s > 0
        assert within_budget(inst, d.power_w)
        if d.feasible:
            assert np.all(delivered(inst, d.power_w)[d.selected])
            assert d.objective <= opt + 1e-9
        if name in PROMISE_FEASIBLE:
            assert d.feasible, name


def test_pso_diagnostics_trace_converges() -> None:
    d = solve(small_instance(10, seed=7), "pso", beta=0.5)
    diag = d.diagnostics
    assert diag["status"] == "converged"
    assert len(diag["trace"]["dx"]) == diag["iterations"]
    assert diag["trace"]["dx"][-1] < 1e-6
    assert diag["zero_one_residual"] == pytest.approx(float(np.sum(d.x * (1 - d.x))))
    assert diag["trace"]["zero_one"][-1] < diag["trace"]["zero_one"][0] + 0.25 * d.x.size


def test_unknown_solver_and_bad_beta_are_invalid_input() -> None:
    inst = small_instance(4, seed=0)
    with pytest.raises(InvalidInput, match="solver"):
        solve(inst, "nope")
    with pytest.raises(InvalidInput, match="beta"):
        solve(inst, "pso", beta=-1.0)


def test_nothing_fits_gives_empty_feasible_selection() -> None:
    inst = dataclasses.replace(small_instance(5, seed=0), p_max_w=1e-9, p_sum_w=1e-9)
    for name in ["exact", "pso", "waterfilling", "semcom", "sencen"]:
        d = solve(inst, name)
        assert not d.selected.any() and d.feasible


def test_exact_refuses_large_k() -> None:
    inst = small_instance(12, seed=0, p_sum_w=10.0, p_max_w=1.0)
    with pytest.raises(InvalidInput, match="exact_max_uavs"):
        solve(inst, "exact", max_uavs=4)


def test_greedy_gives_p_max_in_score_order_and_may_fail_to_deliver() -> None:
    inst = tight_instance(10, 1)
    d = solve(inst, "greedy")
    order = np.argsort(-inst.gae_score, kind="stable")
    assert d.power_w[order[0]] == pytest.approx(inst.p_max_w)
    assert d.power_w.sum() == pytest.approx(min(inst.p_sum_w, inst.k * inst.p_max_w))
    assert d.feasible == bool(np.all(delivered(inst, d.power_w)[d.selected]))


def test_faircen_equalises_sinr() -> None:
    from services.allocation.problem import evaluate

    inst = tight_instance(6, 2)
    d = solve(inst, "faircen")
    sinr, _ = evaluate(inst, d.power_w)
    np.testing.assert_allclose(sinr, sinr.mean(), rtol=1e-6)


@st.composite
def instances(draw: st.DrawFn) -> Instance:
    k = draw(st.integers(1, 7))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    diag = 10 ** rng.uniform(-11, -7, k)
    cross = 10 ** rng.uniform(-14, -9, (k, k))
    gains = cross.copy()
    np.fill_diagonal(gains, diag)
    payload = rng.uniform(1e8, 3e9, k)
    return Instance(
        ids=tuple(f"u{i}" for i in range(k)),
        qom=draw(st.lists(st.floats(0, 1), min_size=k, max_size=k)),
        eta=rng.uniform(0, 1, k),
        payload_bits=payload,
        pilot_bits=payload * rng.uniform(0, 0.05, k),
        gains=gains,
        bandwidth_hz=draw(st.sampled_from([1e6, 1e7])),
        noise_power_w=1e-10,
        deadline_s=600.0,
        pilot_time_s=draw(st.floats(0, 100)),
        p_max_w=draw(st.floats(0.001, 1.0)),
        p_sum_w=draw(st.floats(0.001, 2.0)),
        coverage_m2=rng.uniform(0, 1e5, k),
        similarity=rng.uniform(-1, 1, k),
    )


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inst=instances())
def test_any_valid_instance_gets_a_feasible_decision(inst: Instance) -> None:
    opt = solve(inst, "exact").objective
    for name in PROMISE_FEASIBLE:
        d = solve(inst, name)
        assert d.feasible, name
        p = min_power(inst, d.selected)
        assert p is not None, name
        assert d.objective <= opt + 1e-9
