"""``pso_warm``: PSO that scales, warm-started from ``auto`` (the paper's ``pso`` is unchanged).

Three changes against the published PSO, each for a measured failure at large K:

- **Warm start**: the iterations start from auto's decision (x = 0.9 on its set, 0.1 off it,
  its minimal powers) instead of x = 0.5 and equal powers.
- **Active set**: the cone program holds auto's set plus the best outsiders by value per
  interference-free power (``outsiders`` × the set's size, at least 50), not all K UAVs, so its
  size follows the decision, not the fleet.
- **Penalty on the weights' scale**: the penalty is (max w / β) Σ x(1 − x) rather than
  (1/β) Σ x(1 − x), so β no longer dominates when η sums to one (weights ≈ 1/K).

The relaxed solution is rounded with PSO's exact-checked rounding, polished and filled; the
answer is the better of it and auto's, so it is never worse than ``auto``, and carries auto's
certificate (recomputed on the final objective).
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_limits

from services.allocation.auto import certify, greedy_order, solve_auto
from services.allocation.feasibility import min_power, single_feasible
from services.allocation.options import AutoOptions, PsoWarmOptions
from services.allocation.problem import Decision, Instance, make_decision
from services.allocation.pso import fill_leftover, relaxed_pso, round_relaxed, swap_polish
from services.allocation.solvers import Capabilities, Solver, register


def pso_warm(instance: Instance, options: PsoWarmOptions) -> Decision:
    """The decision of ``pso_warm`` (module doc)."""
    # one deadline for the whole solve: time the auto start overran comes off the iterations
    deadline = time.perf_counter() + options.time_limit_s + options.pso_time_limit_s
    base = solve_auto(
        instance,
        AutoOptions(time_limit_s=options.time_limit_s, exact_below=options.warm_exact_below),
    )
    w = instance.weights
    cand = np.flatnonzero(single_feasible(instance) & (w > 0))
    members = np.flatnonzero(base.selected & (w > 0))
    n_out = max(50, int(options.outsiders * members.size))
    n_out = min(n_out, options.max_active - members.size)
    outside = [i for i in greedy_order(instance, cand) if not base.selected[i]][: max(n_out, 0)]
    active = np.zeros(instance.k, dtype=bool)
    active[members] = True
    active[outside] = True
    diag = dict(base.diagnostics)
    diag["auto_objective"] = base.objective
    diag["active"] = int(active.sum())
    if n_out <= 0 or active.sum() == 0:  # the cone program would be too large: auto stands
        diag["method"] = diag.get("method", "") + "+pso_warm(skipped: active set too large)"
        return base
    sub = instance.subset(active)
    x0 = np.where(base.selected[active], 0.9, 0.1)
    beta = options.beta / float(w[active].max())
    x, _, trace = relaxed_pso(
        sub,
        beta=beta,
        max_iter=options.max_iter,
        start=(x0, base.power_w[active]),
        deadline=deadline,
    )
    # one BLAS thread: hundreds of m×m solves, where a second thread on a busy machine made
    # each 50× slower (0.07 s for m = 200; the polish took 36 s of a 46 s solve at K = 1000)
    with threadpool_limits(limits=1, user_api="blas"):
        mask_s, p_s = round_relaxed(sub, x)
        mask_s, p_s, _ = swap_polish(sub, mask_s, p_s)
    mask = np.zeros(instance.k, dtype=bool)
    mask[np.flatnonzero(active)[mask_s]] = True
    diag["pso_status"] = trace["status"]
    diag["pso_iterations"] = trace["iterations"]
    if float(w[mask].sum()) <= base.objective or min_power(instance, mask) is None:
        diag["method"] = diag.get("method", "") + "+pso_warm(kept auto)"
        return make_decision(instance, base.selected, base.power_w, x=base.x, diagnostics=diag)
    power = min_power(instance, mask)
    assert power is not None
    mask, power, _ = fill_leftover(instance, mask, power)
    ub = diag["certificate"]["upper_bound"]  # auto's bound (coupling included): valid for any set
    cert = certify(instance, float(w[mask].sum()), stopped_by="pso_warm", bound=ub)
    diag["certificate"] = cert.as_dict()
    diag["method"] = diag.get("method", "") + "+pso_warm"
    full_x = np.zeros(instance.k)
    full_x[active] = x
    return make_decision(instance, mask, power, x=full_x, diagnostics=diag)


@register
class PsoWarm(Solver):
    """PSO warm-started from auto on an active set, penalty on the weights' scale."""

    name = "pso_warm"
    summary = "PSO that scales: warm start from auto, active set, penalty scaled to the weights."
    Options = PsoWarmOptions
    capabilities = Capabilities(certified=True)

    def solve(self, problem: Instance, options: PsoWarmOptions) -> Decision:
        return pso_warm(problem, options)
