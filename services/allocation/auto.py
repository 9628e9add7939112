"""``auto``: MemCen at any fleet size, with a certificate of how far from optimal it may be.

Every feasible set S needs at least its interference-free powers p⁰_k = γ_k σ² / H_k (the
minimal powers only grow with interference), so the optimum of P1 is at most the fractional
knapsack of the weights η·QoM over those powers under P_sum, counting only UAVs with
p⁰_k ≤ P_max (`upper_bound`, tightened up to K = 1000 by the interference a set of m
members must bear) and by the cone relaxation of the SINR coupling (`services.allocation.bounds`;
the least of the two is the certificate's bound). Every answer carries the bound and the gap.

- Greedy by value per interference-free power with the exact feasibility test
  (`services.allocation.incremental`, O(m²) per trial), then local search — drop one member
  (least value per watt first), admit a heavier outsider the exact test accepts, refill in
  greedy order, keep it when Σ η·QoM rises — until the gap is within ``gap_tolerance``, the
  time limit passes or no move helps; the response says which.
- With few UAVs of value (≤ ``exact_below``) a branch-and-bound seeded with that answer
  follows (`exact_search`); when it finishes in the time left the answer is the optimum
  (gap 0, stopped by "optimal").
- Optionally PSO-polished (``pso_polish``: the paper's PSO, kept when it finds more).

The returned set is confirmed with ``feasibility.min_power``.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from threadpoolctl import threadpool_limits

from services.allocation.feasibility import min_power, repair, single_feasible
from services.allocation.incremental import IncrementalSet
from services.allocation.options import AutoOptions
from services.allocation.problem import Decision, FloatArray, Instance, make_decision
from services.allocation.solvers import Capabilities, Solver, register

BOUND_NAME = "min(interference-tightened knapsack, SINR-coupling cone relaxation)"
StopReason = Literal["optimal", "gap_tolerance", "time_limit", "local_optimum"]
TIGHTEN_MAX_K = 1000
"""Above this many candidates the bound is the plain knapsack (the tightening is O(K²) each)."""


@dataclass(frozen=True)
class Certificate:
    """An upper bound on P1's optimum and the relative gap of a decision to it."""

    upper_bound: float
    objective: float
    gap: float
    bound: str
    stopped_by: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "upper_bound": self.upper_bound,
            "objective": self.objective,
            "gap": self.gap,
            "bound": self.bound,
            "stopped_by": self.stopped_by,
        }


def interference_free_power(instance: Instance) -> FloatArray:
    """p⁰_k = γ_k σ² / H_k (K,): what UAV k needs alone; inf where no power reaches γ_k."""
    with np.errstate(over="ignore", invalid="ignore"):
        return instance.gamma * instance.noise_power_w / instance.direct_gain


def knapsack_bound(weights: FloatArray, cost: FloatArray, budget: float) -> float:
    """Fractional knapsack: the most Σ weights with Σ cost ≤ budget, items divisible."""
    free = cost <= 0
    total = float(weights[free].sum())
    w, c = weights[~free], cost[~free]
    if w.size == 0 or budget <= 0:
        return total
    order = np.argsort(-(w / c), kind="stable")
    cum = np.cumsum(c[order])
    n = int(np.searchsorted(cum, budget, side="right"))
    total += float(w[order[:n]].sum())
    if n < order.size:
        left = budget - (float(cum[n - 1]) if n else 0.0)
        total += float(w[order[n]]) * left / float(c[order[n]])
    return total


def upper_bound(instance: Instance, *, rounds: int = 1, coupling: bool = True) -> float:
    """The least of `knapsack_upper_bound` and (``coupling``) `bounds.coupling_bound`, the cone
    relaxation that sees the SINR coupling; both are proven bounds, so their minimum is one."""
    ub = knapsack_upper_bound(instance, rounds=rounds)
    if not coupling or ub <= 0:
        return ub
    from services.allocation.bounds import coupling_bound

    cand = np.flatnonzero(single_feasible(instance) & (instance.weights > 0))
    return min(ub, coupling_bound(instance, cand))


def knapsack_upper_bound(instance: Instance, *, rounds: int = 1) -> float:
    """The knapsack bound on P1, tightened by the interference a set of m UAVs must bear.

    A feasible set S of size m gives each member k at least the power
    c_k(m) = p⁰_k + d_k · (sum of the m − 1 smallest I_kj c_j(m), j ≠ k) (d = γ/H; its m − 1
    interferers are some m − 1 others, each at no less than its own bound), starting from
    c = p⁰ and iterated `rounds` times. So Σ w(S) ≤ min(knapsack of w over c(m) under P_sum
    with c ≤ P_max, the m largest weights), and the bound is the max over m of that minimum,
    found by bisection (the first term falls with m, the second rises).
    """
    w_all = instance.weights
    ok = np.flatnonzero(single_feasible(instance) & (w_all > 0))
    if ok.size == 0:
        return 0.0
    w = w_all[ok]
    p0 = interference_free_power(instance)[ok]
    plain = knapsack_bound(w, p0, instance.p_sum_w)
    if ok.size == 1 or ok.size > TIGHTEN_MAX_K:
        return plain
    with np.errstate(over="ignore", invalid="ignore"):
        d = instance.gamma[ok] / instance.direct_gain[ok]
    f = instance.gains[np.ix_(ok, ok)]
    top = np.concatenate([[0.0], np.cumsum(np.sort(w)[::-1])])
    p_max, p_sum = instance.p_max_w, instance.p_sum_w

    # the first round's loads I_kj p⁰_j do not depend on m: sort each row once, and the m − 1
    # smallest of row k are a prefix sum (one K² log K sort instead of one partition per m)
    first = f * p0[None, :]
    np.fill_diagonal(first, np.inf)  # never one's own interferer: sorts last
    first.sort(axis=1)
    prefix = np.cumsum(first[:, :-1], axis=1)

    def costs(m: int) -> FloatArray:
        if m == 1:
            return p0
        c = p0 + d * prefix[:, m - 2]
        for _ in range(rounds - 1):
            load = f * c[None, :]
            np.fill_diagonal(load, np.inf)
            c = p0 + d * np.partition(load, m - 2, axis=1)[:, : m - 1].sum(axis=1)
        return c

    def value(m: int) -> tuple[float, float]:
        c = costs(m)
        fits = c <= p_max * (1 + 1e-12)
        return knapsack_bound(w[fits], c[fits], p_sum), float(top[m])

    lo, hi = 1, ok.size  # find the largest m with knapsack(m) ≥ top(m)
    if value(hi)[0] >= value(hi)[1]:
        return min(plain, float(top[hi]))
    while hi - lo > 1:
        mid = (lo + hi) // 2
        ks, tp = value(mid)
        if ks >= tp:
            lo = mid
        else:
            hi = mid
    # the max of min(falling, rising) lies at the crossing: top(lo) or knapsack(hi)
    return min(plain, max(value(lo)[1], value(hi)[0]))


def certify(
    instance: Instance,
    objective: float,
    *,
    stopped_by: str | None = None,
    exact: bool = False,
    bound: float | None = None,
) -> Certificate:
    """The certificate of a decision worth `objective` (the optimum itself when `exact`;
    `bound` when the caller has computed `upper_bound` already)."""
    known = objective if exact else bound
    ub = max(upper_bound(instance) if known is None else known, objective)
    gap = 0.0 if ub <= 0 else max(0.0, (ub - objective) / ub)
    name = "optimum (branch-and-bound)" if exact else BOUND_NAME
    return Certificate(ub, objective, gap, name, stopped_by)


# --- exact search for small candidate sets -------------------------------------------------
def exact_search(
    instance: Instance, cand: FloatArray, deadline: float, start: FloatArray | None = None
) -> tuple[FloatArray, bool]:
    """Branch-and-bound over `cand`, from the incumbent `start`; (best mask, finished in time).

    The bound at a node: its value plus the knapsack of the undecided candidates, each costing
    the lower bound d_i (σ² + F p) of the power it needs next to the node's set, under the
    power the set leaves.
    """
    w = instance.weights
    p0 = interference_free_power(instance)
    order = cand[np.lexsort((-w[cand], -(w[cand] / np.maximum(p0[cand], 1e-300))))]
    best = np.zeros(instance.k, dtype=bool) if start is None else np.asarray(start, bool).copy()
    best_val = float(w[best].sum())
    cur = IncrementalSet(instance)
    finished = True
    p_max = instance.p_max_w * (1 + 1e-9)

    def bound(pos: int, val: float) -> float:
        rest = order[pos:]
        need = cur.lower_bounds(rest)
        fits = need <= p_max
        left = instance.p_sum_w - cur.power_sum()
        return val + knapsack_bound(w[rest][fits], need[fits], left)

    def visit(pos: int, val: float) -> None:
        nonlocal best_val, best, finished
        if val > best_val:
            best_val, best = val, cur.mask()
        if pos == order.size or bound(pos, val) <= best_val * (1 + 1e-12):
            return
        if time.perf_counter() > deadline:
            finished = False
            return
        i = int(order[pos])
        state = cur.copy_state()
        if cur.add(i):
            visit(pos + 1, val + w[i])
            cur.restore(state)
        visit(pos + 1, val)

    visit(0, 0.0)
    return best, finished


# --- greedy and local search ---------------------------------------------------------------
def greedy_order(instance: Instance, cand: FloatArray) -> FloatArray:
    """Candidates by value per interference-free power, descending (free uploads first)."""
    w = instance.weights[cand]
    p0 = interference_free_power(instance)[cand]
    with np.errstate(divide="ignore"):
        ratio = np.where(p0 > 0, w / np.where(p0 > 0, p0, 1.0), np.inf)
    return cand[np.lexsort((-w, -ratio))]


def fill(state: IncrementalSet, order: FloatArray, skip: set[int] | None = None) -> None:
    """Walk `order`, adding each outsider the exact test admits (greedy: a UAV refused once is
    not tried again). Cheap lower bounds skip most; the rest are tested in growing blocks."""
    inside = set(state.members) | (skip or set())
    todo = np.array([i for i in order if i not in inside], dtype=np.int64)
    p_max = state.inst.p_max_w
    block = 1  # grows while candidates are refused, back to 1 after each admission
    while todo.size:
        left = state.inst.p_sum_w - state.power_sum()
        lb = state.lower_bounds(todo)
        todo = todo[(lb <= p_max * (1 + 1e-9)) & (lb <= left * (1 + 1e-9))]
        pos = 0
        while pos < todo.size:
            at, trial = state.first_trial(todo[pos : pos + block])
            if trial is not None:
                state.commit(trial)
                todo = todo[pos + at + 1 :]
                block = 1
                break
            pos += block if at < 0 else at + 1
            block = min(2 * block, 256)
        else:
            return


SWAP_TRIALS = 16
"""Outsiders tried per dropped member (the best by value per interference-free power)."""


def local_search(
    state: IncrementalSet,
    order: FloatArray,
    *,
    deadline: float,
    target: float,
) -> tuple[str, int]:
    """Swap-and-refill moves while they raise Σ w; (why it stopped, moves kept).

    A move drops member j (least value per watt first), admits the first of up to
    `SWAP_TRIALS` heavier outsiders that the exact test accepts, then refills greedily; it is
    kept when Σ w rises, else undone. Cycles over the members until a whole pass finds none.
    """
    inst = state.inst
    w = inst.weights
    rank = np.empty(inst.k, dtype=np.int64)
    rank[order] = np.arange(order.size)
    value = float(w[state.members].sum())
    moves = 0
    since_last = 0
    while since_last < state.size:
        members = sorted(state.members, key=lambda j: w[j] / max(state_power(state, j), 1e-300))
        for j in members:
            if value >= target:
                return "gap_tolerance", moves
            if time.perf_counter() > deadline:
                return "time_limit", moves
            since_last += 1
            if j not in state.members:
                continue
            saved = state.copy_state()
            state.drop(j)
            inside = state.mask()
            inside[j] = True
            out = order[~inside[order] & (w[order] > w[j])]
            if out.size:
                out = out[state.may_fit(out)]
            at = state.first_addable(out[:SWAP_TRIALS])
            swapped = at >= 0 and state.add(int(out[at]))
            if swapped:
                fill(state, order, skip={j})
            new = float(w[state.members].sum())
            if swapped and new > value * (1 + 1e-12):
                value, moves, since_last = new, moves + 1, 0
            else:
                state.restore(saved)
            if since_last >= state.size:
                break
    return ("gap_tolerance" if value >= target else "local_optimum"), moves


def state_power(state: IncrementalSet, j: int) -> float:
    return float(state.p[state.members.index(j)])


def solve_auto(instance: Instance, options: AutoOptions) -> Decision:
    """The ``auto`` decision with its certificate in ``diagnostics["certificate"]``.

    Runs on one BLAS thread where the products are big enough to matter (the limit costs
    ~ms): the final exact solve of a 261-UAV set took 0.4 s with free threads on a busy
    2-core machine, a few ms on one."""
    deadline = time.perf_counter() + options.time_limit_s
    cand = np.flatnonzero(single_feasible(instance) & (instance.weights > 0))
    limit = threadpool_limits(limits=1, user_api="blas") if cand.size > 64 else nullcontext()
    with limit:
        return _solve_auto(instance, options, cand, deadline)


def _solve_auto(
    instance: Instance, options: AutoOptions, cand: FloatArray, deadline: float
) -> Decision:
    w = instance.weights
    ub = upper_bound(instance, coupling=False)
    diag: dict[str, Any] = {"candidates": int(cand.size)}
    mask, stopped, ub = _search(instance, cand, options, deadline, ub, diag)
    # small: prove it (cheap, the incumbent prunes) unless the bound is met already
    if float(w[mask].sum()) >= ub * (1 - 1e-12):
        stopped = "optimal"
    elif 0 < cand.size <= options.exact_below:
        mask, finished = exact_search(instance, cand, deadline, start=mask)
        diag["method"] += "+branch_and_bound"
        stopped = "optimal" if finished else "time_limit"
    power = min_power(instance, mask)
    if power is None:  # rounding in the incremental updates: repair with the full test
        mask, power = repair(instance, mask, greedy_order(instance, np.flatnonzero(mask)))
        diag["repaired"] = True
    if options.pso_polish and instance.k <= 300 and stopped != "optimal":
        from services.allocation.pso import pso

        alt = pso(instance)
        diag["pso_objective"] = alt.objective
        if alt.feasible and alt.objective > float(w[mask].sum()):
            mask, power = alt.selected, alt.power_w
            diag["method"] += "+pso"
    objective = float(w[mask].sum())
    if stopped == "optimal":
        cert = certify(instance, objective, exact=True, stopped_by=stopped)
    else:
        gap = 0.0 if ub <= 0 else max(0.0, (ub - objective) / ub)
        if gap <= options.gap_tolerance:
            stopped = "gap_tolerance"
        cert = certify(instance, objective, stopped_by=stopped, bound=ub)
    diag["certificate"] = cert.as_dict()
    diag["iterations"] = int(diag.get("moves", 0)) + 1
    return make_decision(instance, mask, power, diagnostics=diag)


def _search(
    instance: Instance,
    cand: FloatArray,
    options: AutoOptions,
    deadline: float,
    ub: float,
    diag: dict[str, Any],
) -> tuple[FloatArray, str, float]:
    """Greedy, then local search; (mask, why it stopped, the bound). The coupling bound is
    computed only when greedy misses the knapsack bound's target (it costs a K×K
    factorisation). Run on one BLAS thread: the products are small (m ≤ a few hundred) and a
    second thread on a busy 2-core machine made the search 8× slower (7 moves in 3 s vs 57)."""
    w = instance.weights
    target = ub * (1 - options.gap_tolerance)
    order = greedy_order(instance, cand)
    state = IncrementalSet(instance)
    t_fill = time.perf_counter()
    fill(state, order)
    t_fill = time.perf_counter() - t_fill
    diag["greedy_objective"] = float(w[state.members].sum())
    # small: the branch-and-bound that follows proves the optimum, no relaxation needed
    small = 0 < cand.size <= options.exact_below
    relax_by = deadline - 0.5 * options.time_limit_s  # leave half for the local search
    # only while half the time is left (a 2000-candidate relaxation takes seconds: a 1 s
    # solve at K = 10⁴ keeps the knapsack bound)
    missed = float(w[state.members].sum()) < target and time.perf_counter() < relax_by
    if options.coupling_bound and not small and missed:
        state, order, ub = _coupled_start(instance, cand, state, order, ub, diag, relax_by)
        target = ub * (1 - options.gap_tolerance)
    # greedy by value alone: ratio greedy's classic failure is many cheap UAVs where one
    # valuable UAV is worth more (seen at 0.56 of the optimum on a strong-link fleet); the
    # relaxation's start mostly sees that too (within 2.3 % of it on 24 instances, K = 300
    # and 1000), so after it this start runs only when a fill's time is left
    late = "relaxation_greedy_objective" in diag and (
        time.perf_counter() + t_fill > deadline - 0.5 * options.time_limit_s
    )
    if options.multi_start and float(w[state.members].sum()) < target and not late:
        by_w = cand[np.lexsort((np.arange(cand.size), -w[cand]))]
        alt = IncrementalSet(instance)
        fill(alt, by_w)
        diag["value_greedy_objective"] = float(w[alt.members].sum())
        if diag["value_greedy_objective"] > float(w[state.members].sum()):
            state, order = alt, by_w
    diag["method"] = "greedy+local_search"
    diag["moves"] = 0
    stopped = "local_optimum"
    if float(w[state.members].sum()) >= target:
        stopped = "gap_tolerance"
    elif options.local_search:
        # leave a tenth of the budget for the final exact check and the response
        stop_at = deadline - 0.1 * options.time_limit_s
        stopped, diag["moves"] = local_search(state, order, deadline=stop_at, target=target)
    return state.mask(), stopped, ub


def _coupled_start(
    instance: Instance,
    cand: FloatArray,
    state: IncrementalSet,
    order: FloatArray,
    ub: float,
    diag: dict[str, Any],
    deadline: float | None = None,
) -> tuple[IncrementalSet, FloatArray, float]:
    """The coupling bound, and a second greedy admitting by the relaxation's fractional x
    (then value per watt); the better start and its order go on to the local search."""
    from services.allocation.bounds import coupling_relaxation

    bound, x = coupling_relaxation(instance, cand, deadline=deadline)
    ub = min(ub, bound)
    if x is None:
        return state, order, ub
    w = instance.weights
    rank = np.empty(instance.k)
    ratio = greedy_order(instance, cand)  # ties by value per watt, whichever start won so far
    rank[ratio] = np.arange(ratio.size)
    by_x = cand[np.lexsort((rank[cand], -np.round(x, 3)))]
    alt = IncrementalSet(instance)
    fill(alt, by_x)
    diag["relaxation_greedy_objective"] = float(w[alt.members].sum())
    if diag["relaxation_greedy_objective"] > float(w[state.members].sum()):
        return alt, by_x, ub
    return state, order, ub


@register
class Auto(Solver):
    """The API's default: exact when small, certified greedy + local search when large."""

    name = "auto"
    summary = (
        "Exact below a size limit, else greedy by value per interference-free power with the "
        "exact test plus local search; every answer certified by an upper bound and gap."
    )
    Options = AutoOptions
    capabilities = Capabilities(certified=True)

    def solve(self, problem: Instance, options: AutoOptions) -> Decision:
        return solve_auto(problem, options)
