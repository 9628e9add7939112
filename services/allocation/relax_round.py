"""Relax-Round baseline (paper §V, Table II): relax x to [0, 1], solve once, round.

The relaxed problem is P2 without the binary penalty (β → ∞, so Ξ̂ contributes nothing): one
convex surrogate of the rate constraints (Prop. 1) around the paper's start point x = 0.5,
p = min(P_max, P_sum / K), solved with Clarabel. This is PSO stopped after its first subproblem,
so it reuses PSO's surrogate builder (`pso.relaxed_pso`) rather than restating the cone program,
and PSO's rounding (`pso.round_relaxed`: keep x ≥ 0.5, drop the lowest x until the exact
minimal-power test passes, refill greedily), so the returned set is always feasible.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from services.allocation.problem import Decision, Instance, make_decision
from services.allocation.pso import relaxed_pso, round_relaxed
from services.allocation.solvers import Options, register
from services.errors import InvalidInput


def relax_round(instance: Instance, *, iterations: int = 1, x0: float = 0.5) -> Decision:
    """Relaxed solve (``iterations`` surrogate solves without penalty), then exact rounding.

    ``iterations = 1`` is the baseline of the paper; more iterations refine the relaxed
    solution's power point (successive convex approximation of the relaxation, still no penalty).
    """
    if instance.k == 0:
        return make_decision(instance, np.zeros(0, dtype=bool), np.zeros(0))
    x, p_relaxed_w, diag = relaxed_pso(instance, beta=math.inf, max_iter=iterations, x0=x0)
    mask, power_w = round_relaxed(instance, x)
    diag["zero_one_residual"] = float(np.sum(x * (1 - x)))
    diag["relaxed_power_w"] = p_relaxed_w.tolist()
    diag["rounded_changed"] = int(np.sum(mask != (x >= 0.5)))
    return make_decision(instance, mask, power_w, x=x, diagnostics=diag)


@register("relax_round")
def solve_relax_round(instance: Instance, options: Options) -> Decision:
    """Registry entry; options: ``iterations`` (int ≥ 1, default 1), ``x0`` in [0, 1]."""
    opts: dict[str, Any] = {}
    if "iterations" in options:
        it = options["iterations"]
        if not isinstance(it, int) or isinstance(it, bool) or not 1 <= it <= 100:
            raise InvalidInput(
                "options.iterations: must be an integer in [1, 100]",
                details={"field": "iterations"},
            )
        opts["iterations"] = it
    if "x0" in options:
        x0 = float(options["x0"])
        if not (0.0 <= x0 <= 1.0):
            raise InvalidInput("options.x0: must be in [0, 1]", details={"field": "x0"})
        opts["x0"] = x0
    return relax_round(instance, **opts)
