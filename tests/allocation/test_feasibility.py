"""The exact minimal-power test against an independent check, and greedy repair."""

from __future__ import annotations

import numpy as np

from services.allocation.feasibility import is_feasible, min_power, repair, single_feasible
from services.allocation.problem import delivered, evaluate, within_budget
from tests.allocation.helpers import small_instance, tight_instance


def power_control(inst, mask, iters: int = 20000) -> np.ndarray | None:
    """Foschini–Miljanic iteration p ← D(F p + σ²): converges to the minimal powers iff the
    targets are achievable at all; an independent way to reach the same answer."""
    idx = np.flatnonzero(mask)
    g = inst.gains[np.ix_(idx, idx)]
    h = np.diag(g)
    f = g - np.diag(h)
    gamma = inst.gamma[idx]
    p = np.zeros(idx.size)
    for _ in range(iters):
        new = gamma / h * (f @ p + inst.noise_power_w)
        if np.any(new > 10.0):
            return None
        if np.allclose(new, p, rtol=1e-13, atol=0):
            break
        p = new
    out = np.zeros(inst.k)
    out[idx] = p
    return out


def test_min_power_meets_every_rate_exactly() -> None:
    inst = small_instance(8, seed=1)
    mask = single_feasible(inst)
    p = min_power(inst, mask)
    if p is None:  # shrink until feasible
        mask, p = repair(inst, mask, np.argsort(-inst.weights))
    _, rate = evaluate(inst, p)
    np.testing.assert_allclose(rate[mask], inst.required_rate_bps[mask], rtol=1e-6)
    assert np.all(rate[mask] >= inst.required_rate_bps[mask])
    assert within_budget(inst, p)


def test_min_power_agrees_with_power_control_iteration() -> None:
    rng = np.random.default_rng(0)
    checked = 0
    for seed in range(12):
        inst = tight_instance(8, seed)
        for _ in range(10):
            mask = rng.random(inst.k) < 0.5
            p = min_power(inst, mask)
            ref = power_control(inst, mask)
            ok_ref = (
                ref is not None
                and ref.max() <= inst.p_max_w * (1 + 1e-7)
                and ref.sum() <= inst.p_sum_w * (1 + 1e-7)
            )
            if ref is not None and p is not None:
                np.testing.assert_allclose(p, ref, rtol=1e-6, atol=1e-18)
            assert (p is not None) == ok_ref
            checked += 1
    assert checked == 120


def test_subsets_of_feasible_sets_are_feasible() -> None:
    inst = tight_instance(10, 3)
    mask, _ = repair(inst, np.ones(inst.k, bool), np.argsort(-inst.weights))
    assert is_feasible(inst, mask)
    for i in np.flatnonzero(mask):
        sub = mask.copy()
        sub[i] = False
        assert is_feasible(inst, sub)


def test_repair_returns_a_feasible_maximal_set() -> None:
    for seed in range(5):
        inst = tight_instance(10, seed)
        order = np.argsort(-inst.weights)
        mask, p = repair(inst, np.ones(inst.k, bool), order)
        assert p is not None and within_budget(inst, p)
        assert np.all(delivered(inst, p)[mask])
        for i in np.flatnonzero(~mask):  # maximal: no single UAV can be added
            trial = mask.copy()
            trial[i] = True
            assert not is_feasible(inst, trial)
