"""Exact feasibility of a selected set, and greedy repair built on it.

For a set S, the rate constraints hold with equality at the component-wise minimal powers, which
solve the linear system (I − D F) p = D σ² 1 on S, with D = diag(γ_k / H_k), γ_k = 2^λ_k − 1 and
F_kj = I_kj (j ≠ k). S is feasible iff that solution is non-negative (which, for positive
targets, already implies a spectral radius of D F below one, so the power-control iteration
converges there) and fits P_max and P_sum. Any feasible power vector dominates it, so this test
is exact, not a heuristic: it is what makes `exact` a true optimum and lets every other solver
verify its final answer.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.allocation.problem import POWER_RTOL, FloatArray, Instance

TARGET_MARGIN = 1e-9


def min_power_subset(
    gains_s: FloatArray, gamma_s: FloatArray, noise_power_w: float
) -> FloatArray | None:
    """Minimal powers meeting SINR targets `gamma_s` on one set, or None if no finite solution.

    Shapes: gains_s (m, m) restricted to the set, gamma_s (m,) → (m,) watts. Budgets are not
    checked here.
    """
    m = gamma_s.shape[0]
    if m == 0:
        return np.zeros(0)
    h = np.diag(gains_s)
    d = gamma_s / h
    a = -d[:, None] * gains_s
    a[np.diag_indices(m)] = 1.0
    try:
        p = np.linalg.solve(a, d * noise_power_w)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        return None
    return p


def min_power(instance: Instance, mask: FloatArray) -> FloatArray | None:
    """Minimal full-length power vector (K,) serving the set `mask`, or None if infeasible.

    Infeasible means: no non-negative solution, or it exceeds P_max or P_sum.
    """
    mask = np.asarray(mask, dtype=bool)
    p = np.zeros(instance.k)
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return p
    # targets nudged up by 1e-9 so float rounding never leaves a rate a hair below its need
    gamma = instance.gamma[idx] * (1.0 + TARGET_MARGIN)
    ps = min_power_subset(instance.gains[np.ix_(idx, idx)], gamma, instance.noise_power_w)
    if ps is None:
        return None
    if np.any(ps > instance.p_max_w * (1 + POWER_RTOL)) or ps.sum() > instance.p_sum_w * (
        1 + POWER_RTOL
    ):
        return None
    p[idx] = np.minimum(ps, instance.p_max_w)
    return p


def is_feasible(instance: Instance, mask: FloatArray) -> bool:
    """Whether every UAV in `mask` can complete its upload at once within the budgets."""
    return min_power(instance, mask) is not None


def single_feasible(instance: Instance) -> FloatArray:
    """Boolean (K,): UAVs that could upload if they were alone (the others are hopeless)."""
    p_alone_w = instance.gamma * instance.noise_power_w / instance.direct_gain
    return p_alone_w <= min(instance.p_max_w, instance.p_sum_w) * (1 + POWER_RTOL)


def repair(
    instance: Instance,
    mask: FloatArray,
    order: Sequence[int] | FloatArray,
    add_order: Sequence[int] | FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Make a set feasible and then maximal, greedily, with the exact test.

    `order` ranks UAV indices from most to least wanted. Drop phase: while the set is
    infeasible, remove its least-wanted member. Add phase: walk `add_order` (default `order`)
    and add each UAV whose addition keeps the set feasible. Returns (mask (K,) bool, minimal
    power_w (K,)).
    """
    order = [int(i) for i in order]
    add = order if add_order is None else [int(i) for i in add_order]
    rank = {i: r for r, i in enumerate(order)}
    sel = np.asarray(mask, dtype=bool).copy()
    ok = single_feasible(instance)
    sel &= ok
    members = sorted(np.flatnonzero(sel).tolist(), key=lambda i: rank.get(i, len(order)))
    p = min_power(instance, sel)
    while p is None:
        sel[members.pop()] = False
        p = min_power(instance, sel)
    for i in add:
        if sel[i] or not ok[i]:
            continue
        sel[i] = True
        trial = min_power(instance, sel)
        if trial is None:
            sel[i] = False
        else:
            p = trial
    return sel, p


def greedy_fill(
    instance: Instance, order: Sequence[int] | FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Start from nothing and add UAVs in `order` while the set stays feasible."""
    return repair(instance, np.zeros(instance.k, dtype=bool), order)
