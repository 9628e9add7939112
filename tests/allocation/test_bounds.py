"""The SINR-coupling bound (`services.allocation.bounds`) is a proven upper bound: its two
inequalities hold on feasible sets, and it is never below the exact optimum on small random
instances of every benchmark family (deadlines shortened so the coupling binds)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks.allocation_scaling import FAMILIES, make_instance
from services.allocation.auto import knapsack_upper_bound, upper_bound
from services.allocation.bounds import coupling_bound, coupling_matrix, psd_floor
from services.allocation.feasibility import min_power, single_feasible
from services.allocation.solvers import run, solve


def _instance(family: tuple, k: int, seed: int, deadline_s: float):
    inst = make_instance(*family, k, np.random.default_rng([seed, k]))
    return dataclasses.replace(inst, deadline_s=deadline_s)


CASES = [
    pytest.param(fam, k, seed, t, id=f"{'/'.join(fam)}-{k}-{seed}-{t:g}")
    for fam in FAMILIES
    for k, seed, t in ((10, 0, 600.0), (14, 1, 120.0), (16, 2, 60.0))
]


@pytest.mark.parametrize(("family", "k", "seed", "deadline_s"), CASES)
def test_coupling_bound_is_never_below_the_optimum(
    family: tuple, k: int, seed: int, deadline_s: float
) -> None:
    inst = _instance(family, k, seed, deadline_s)
    opt = solve(inst, "exact", max_uavs=k).objective
    cand = np.flatnonzero(single_feasible(inst) & (inst.weights > 0))
    assert coupling_bound(inst, cand) >= opt * (1 - 1e-9)
    assert upper_bound(inst) >= opt * (1 - 1e-9)


def test_the_bound_bites_where_uavs_share_a_direction() -> None:
    """On clustered fleets the coupling bound is far below the knapsack bound (and still
    above the optimum): it is what makes the certificate informative there."""
    tighter = 0
    for seed in range(4):
        inst = _instance(("clustered", "loose", "uniform"), 16, 10 + seed, 120.0)
        opt = solve(inst, "exact", max_uavs=16).objective
        ub, plain = upper_bound(inst), knapsack_upper_bound(inst)
        assert opt * (1 - 1e-9) <= ub <= plain
        tighter += ub < 0.95 * plain
    assert tighter >= 2


def test_its_inequalities_hold_on_feasible_sets() -> None:
    """x'Gx ≤ Σ_k (1 − p⁰_k/P_max), (√p⁰·x)² ≤ Σp · (|S| − x'Gx) and p⁰·x + x'G̃x ≤ Σp at the
    minimal powers of random feasible sets; and the Nyström floor: ‖U'x‖² − sΣx ≤ x'Gx."""
    rng = np.random.default_rng(5)
    checked = 0
    for fam in FAMILIES[::3]:
        inst = _instance(fam, 30, 3, 120.0)
        cand = np.arange(inst.k)
        g, p0 = coupling_matrix(inst, cand)
        u, s = psd_floor(g, 8)
        for _ in range(40):
            mask = rng.random(inst.k) < rng.uniform(0.1, 0.6)
            p = min_power(inst, mask)
            x = mask.astype(float)
            quad = x @ g @ x
            assert np.sum((u.T @ x) ** 2) - s * x.sum() <= quad * (1 + 1e-9) + 1e-12
            if p is None or not mask.any():
                continue
            checked += 1
            assert quad <= np.sum(1 - p0[mask] / inst.p_max_w) + 1e-9
            assert np.sqrt(p0[mask]).sum() ** 2 <= p[mask].sum() * (mask.sum() - quad) * (1 + 1e-9)
            sq = np.sqrt(p0) * x
            assert p0[mask].sum() + sq @ g @ sq <= p[mask].sum() * (1 + 1e-9)
    assert checked >= 20


def test_auto_certifies_tighter_and_admits_better_with_the_relaxation() -> None:
    """On a clustered fleet the relaxation's fractional x orders a better greedy start, and the
    certificate's gap shrinks; without it (``coupling_bound: false``) auto is as before."""
    inst = make_instance("clustered", "loose", "uniform", 80, np.random.default_rng(21))
    fast = {"exact_below": 0, "local_search": False, "multi_start": False}
    off = run(inst, "auto", {**fast, "coupling_bound": False})
    on = run(inst, "auto", fast)
    assert on.feasible and off.feasible
    assert on.objective > 1.05 * off.objective
    gap_on, gap_off = (d.diagnostics["certificate"]["gap"] for d in (on, off))
    assert gap_on < 0.5 * gap_off
    assert on.diagnostics["certificate"]["upper_bound"] >= on.objective


def test_auto_keeps_one_valuable_uav_over_many_cheap_ones() -> None:
    """Greedy by value per watt alone fills a strong-link fleet with cheap UAVs (0.56 of the
    optimum here, which is one valuable UAV); the value-order start finds it."""
    from benchmarks.pso_untuned import _untuned

    inst = _untuned(("strong_one", "tight", "uniform"), 12, 1, 120.0)
    opt = solve(inst, "exact", max_uavs=12).objective
    ratio_only = run(inst, "auto", {"exact_below": 0, "multi_start": False}).objective
    got = run(inst, "auto", {"exact_below": 0})
    assert ratio_only < 0.8 * opt
    assert got.feasible and got.objective >= 0.97 * opt


@pytest.mark.parametrize("family", FAMILIES[::2], ids=lambda f: "/".join(f))
def test_split_relaxation_past_the_size_limit_is_still_a_bound(
    family: tuple, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Past `COUPLING_MAX_K` candidates the relaxation covers the best ones and the knapsack the
    rest: never below the optimum (limit lowered to half the candidates, so the split is
    exercised), and its x ranks every candidate."""
    from services.allocation import bounds

    inst = _instance(family, 16, 3, 60.0)
    opt = solve(inst, "exact", max_uavs=16).objective
    cand = np.flatnonzero(single_feasible(inst) & (inst.weights > 0))
    assert cand.size >= 2
    monkeypatch.setattr(bounds, "COUPLING_MAX_K", cand.size // 2)
    split, x = bounds.coupling_relaxation(inst, cand)
    assert split >= opt * (1 - 1e-9)
    assert upper_bound(inst) >= opt * (1 - 1e-9)
    assert x is not None and x.shape == cand.shape
