"""The solver registry: every allocation method under one name and one signature.

A solver is a plain function ``(instance, options) -> Decision``. Modules register theirs with
``@register("name")``; `solve` times the call, stamps the solver name and re-checks the decision
with the same exact test for every solver, so no solver can report feasibility it does not have.

Built-in modules are imported lazily on first use (they import this module to register), and so
are the learned solvers and ``relax_round`` when their modules exist.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Mapping
from typing import Any

from services.allocation.problem import Decision, Instance, delivered, within_budget
from services.errors import InvalidInput

Options = Mapping[str, Any]
Solver = Callable[[Instance, Options], Decision]

SOLVERS: dict[str, Solver] = {}

_BUILTIN_MODULES = (
    "services.allocation.exact",
    "services.allocation.pso",
    "services.allocation.waterfilling",
    "services.allocation.baselines",
    "services.allocation.tradeoff",
)
_OPTIONAL_MODULES = (
    "services.allocation.relax_round",
    "services.allocation.learned.l2m",
    "services.allocation.learned.dqn",
)
_loaded = False


def register(name: str) -> Callable[[Solver], Solver]:
    """Decorator: make a solver available as ``solve(instance, solver=name)``."""

    def deco(fn: Solver) -> Solver:
        SOLVERS[name] = fn
        return fn

    return deco


def load_solvers() -> dict[str, Solver]:
    """Import every solver module once; modules that do not exist yet are skipped."""
    global _loaded
    if not _loaded:
        _loaded = True
        for mod in _BUILTIN_MODULES + _OPTIONAL_MODULES:
            try:
                importlib.import_module(mod)
            except ModuleNotFoundError as exc:
                if exc.name is None or not mod.startswith(exc.name):
                    raise
    return SOLVERS


def available_solvers() -> list[str]:
    return sorted(load_solvers())


def solve(instance: Instance, solver: str = "pso", **options: Any) -> Decision:
    """Run a registered solver and return its Decision with `solver` and `solve_time_s` set.

    `feasible` is recomputed here from the returned powers (every selected UAV's rate meets its
    requirement and the budgets hold); `diagnostics["delivered"]` lists the indices of UAVs whose
    rate meets the requirement, whether selected or not.
    """
    solvers = load_solvers()
    if solver not in solvers:
        raise InvalidInput(
            f"solver: unknown solver {solver!r}; available: {sorted(solvers)}",
            details={"field": "solver", "available": sorted(solvers)},
        )
    t0 = time.perf_counter()
    decision = solvers[solver](instance, options)
    decision.solve_time_s = time.perf_counter() - t0
    decision.solver = solver
    got = delivered(instance, decision.power_w) & ((decision.power_w > 0) | decision.selected)
    decision.feasible = within_budget(instance, decision.power_w) and bool(
        got[decision.selected].all()
    )
    decision.objective = float(instance.weights[decision.selected].sum())
    decision.diagnostics.setdefault("delivered", [int(i) for i in got.nonzero()[0]])
    return decision
