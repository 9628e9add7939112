"""Prop. 2 water-filling against a direct cvxpy solve of P3, and its noise-limited warning."""

from __future__ import annotations

import dataclasses
import warnings

import cvxpy as cp
import numpy as np
import pytest

from services.allocation.solvers import solve
from services.allocation.waterfilling import capped_water_filling
from tests.allocation.helpers import small_instance


def p3_value(a, lam, h, s2, p):
    return float(np.sum(a * np.minimum(1.0, np.log2(1 + h * p / s2) / lam)))


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("p_sum_w", [0.002, 0.02, 0.3])
def test_matches_cvxpy_optimum_of_p3(seed: int, p_sum_w: float) -> None:
    rng = np.random.default_rng(seed)
    k = 8
    a = rng.uniform(0, 1, k)
    a[0] = 0.0  # zero-weight UAVs get no power
    lam = rng.uniform(0.05, 0.6, k)
    h = 10 ** rng.uniform(-10, -7.5, k)
    s2 = 1e-10
    p, nu = capped_water_filling(a, lam, h, noise_power_w=s2, p_max_w=0.1, p_sum_w=p_sum_w)
    assert p[0] == 0.0
    assert np.all(p >= 0) and np.all(p <= 0.1 + 1e-15) and p.sum() <= p_sum_w * (1 + 1e-12)
    q = cp.Variable(k)
    rate = cp.multiply(1 / (lam * np.log(2)), cp.log(1 + cp.multiply(h / s2, q)))
    prob = cp.Problem(
        cp.Maximize(cp.sum(cp.multiply(a, cp.minimum(1, rate)))),
        [q >= 0, q <= 0.1, cp.sum(q) <= p_sum_w],
    )
    prob.solve(solver=cp.CLARABEL)
    assert p3_value(a, lam, h, s2, p) >= prob.value - 1e-6 * max(1.0, abs(prob.value))


def test_large_k_is_vectorised() -> None:
    rng = np.random.default_rng(0)
    k = 100_000
    a, lam, h = rng.uniform(0, 1, k), rng.uniform(0.1, 0.5, k), 10 ** rng.uniform(-10, -8, k)
    p, nu = capped_water_filling(a, lam, h, noise_power_w=1e-10, p_max_w=0.1, p_sum_w=0.3)
    assert p.sum() == pytest.approx(0.3, rel=1e-9) and np.isfinite(nu)


def test_decision_is_feasible_and_warns_when_interference_is_large() -> None:
    inst = small_instance(10, seed=1)
    quiet = solve(inst, "waterfilling")
    assert quiet.feasible
    g = inst.gains * 300.0
    np.fill_diagonal(g, np.diag(inst.gains))  # same desired links, 300× the interference
    loud = solve(dataclasses.replace(inst, gains=g), "waterfilling")
    assert loud.feasible
    ratio = loud.diagnostics["interference_to_noise_max"]
    assert (ratio > 0.1) == bool(loud.diagnostics["warnings"])
    assert ratio > quiet.diagnostics["interference_to_noise_max"]


def test_a_breakpoint_that_overflows_never_overshoots_p_sum() -> None:
    # uav 1's slope a·c = 1e-312 puts its breakpoints past the largest float: interpolating the
    # water level to +inf gave both UAVs their cap (0.2 W > P_sum = 0.15 W) and warned
    a, lam, h = np.array([1.0, 1e-310]), np.array([1.0, 1e2]), np.array([1e-9, 1e-9])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p, _ = capped_water_filling(a, lam, h, noise_power_w=1e-10, p_max_w=0.1, p_sum_w=0.15)
    assert p.sum() <= 0.15 * (1 + 1e-12)
    assert p[0] == pytest.approx(0.1)  # the UAV that matters still gets its cap
