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
    return min_power_for(
        instance.gains,
        instance.gamma,
        mask,
        noise_power_w=instance.noise_power_w,
        p_max_w=instance.p_max_w,
        p_sum_w=instance.p_sum_w,
    )


def min_power_for(
    gains: FloatArray,
    gamma: FloatArray,
    mask: FloatArray,
    *,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
) -> FloatArray | None:
    """:func:`min_power` on bare arrays: gains (K, K), SINR targets gamma (K,), mask (K,)."""
    mask = np.asarray(mask, dtype=bool)
    p = np.zeros(len(mask))
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return p
    # targets nudged up by 1e-9 so float rounding never leaves a rate a hair below its need
    ps = min_power_subset(
        gains[np.ix_(idx, idx)], gamma[idx] * (1.0 + TARGET_MARGIN), noise_power_w
    )
    if ps is None:
        return None
    if np.any(ps > p_max_w * (1 + POWER_RTOL)) or ps.sum() > p_sum_w * (1 + POWER_RTOL):
        return None
    p[idx] = np.minimum(ps, p_max_w)
    return p


def min_power_dropping(
    gains: FloatArray,
    gamma: FloatArray,
    mask: FloatArray,
    weights: FloatArray,
    *,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
) -> tuple[FloatArray, list[int]]:
    """Minimal powers for what of `mask` fits: (power_w (K,), dropped indices in drop order).

    Members this channel cannot serve even alone go first (dropping by weight alone would
    empty the whole set when the heaviest member is the blocked one), then the lowest
    `weights` until the rest fits P_max and P_sum. The rule of ``/allocate/power`` and of the
    fast timescale (``services.allocation.schedule``).
    """
    mask = np.asarray(mask, dtype=bool)
    h = np.diag(gains)
    alone = gamma * noise_power_w / h <= min(p_max_w, p_sum_w) * (1 + POWER_RTOL)
    keep = mask & alone
    dropped = [int(i) for i in np.flatnonzero(mask & ~alone)]
    radio = dict(noise_power_w=noise_power_w, p_max_w=p_max_w, p_sum_w=p_sum_w)
    p = min_power_for(gains, gamma, keep, **radio)
    while p is None:
        members = np.flatnonzero(keep)
        worst = int(members[np.argmin(weights[members])])
        keep[worst] = False
        dropped.append(worst)
        p = min_power_for(gains, gamma, keep, **radio)
    return p, dropped


def min_power_fitting(instance: Instance, mask: FloatArray) -> tuple[FloatArray, list[int]]:
    """:func:`min_power_dropping` on an instance, dropping by its weights η·QoM.

    What of `mask` the instance's budgets can serve at minimal power, and who had to go:
    ``/allocate/power`` and the planned-channel check both ask this.
    """
    return min_power_dropping(
        instance.gains,
        instance.gamma,
        mask,
        instance.weights,
        noise_power_w=instance.noise_power_w,
        p_max_w=instance.p_max_w,
        p_sum_w=instance.p_sum_w,
    )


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
