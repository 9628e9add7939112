"""The solver registry: every allocation method as one `Solver` class, cvxpy-style.

A solver declares what it can do (`Capabilities`: largest K, channel forms, whether it solves
problem Q's ``mu``, whether it is learned), a typed pydantic options model (`Options`; unknown
or wrong-typed options are a 422 naming ``options.<name>``) and one method,
``solve(problem, options) -> Decision``. Modules register their classes with ``@register``;
`solve` validates the options, times the call, stamps the solver name and re-checks the
decision with the same exact test for every solver, so no solver can report feasibility it does
not have, and `check_sane` refuses a NaN power or a selected UAV left at 0 W.

Built-in modules are imported lazily, only the one a request names (`MODULE_OF`; they import
this module to register); the learned solvers' modules import torch only to load weights.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import ValidationError

from services.allocation.options import NoOptions, SolverOptions
from services.allocation.problem import Decision, Instance, delivered, within_budget
from services.errors import AppError, InvalidInput

Options = Mapping[str, Any]
"""Raw options as a caller passes them (validated into the solver's `Options` model)."""


@dataclass(frozen=True)
class Capabilities:
    """What a solver can do, read by the registry (and listed by ``/allocate/solvers``).

    ``max_k`` bounds K (None: the service's max_uavs); ``max_candidates`` bounds the UAVs with
    value that an exact search enumerates; ``channel_forms`` the request's channel forms it
    accepts; ``objective`` is "memcen" (Σ η·QoM under the deadline) or the baseline's own.
    """

    max_k: int | None = None
    max_candidates: int | None = None
    channel_forms: tuple[str, ...] = ("gains", "vectors")
    supports_mu: bool = False
    learned: bool = False
    certified: bool = False
    objective: str = "memcen"


class Solver:
    """One allocation method. Subclasses set `name`, `Options`, `capabilities`, `solve`."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Options: ClassVar[type[SolverOptions]] = NoOptions
    capabilities: ClassVar[Capabilities] = Capabilities()

    def solve(self, problem: Instance, options: Any) -> Decision:  # pragma: no cover
        raise NotImplementedError

    def prepare(self) -> None:
        """One-time set-up outside the timed solve (a learned solver loads its weights)."""

    def describe(self) -> dict[str, Any]:
        """Name, summary, capabilities and the JSON schema of the options (for the API)."""
        return {
            "name": self.name,
            "summary": self.summary,
            "capabilities": {k: _listify(v) for k, v in asdict(self.capabilities).items()},
            "options": self.Options.model_json_schema(),
        }


def _listify(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


SOLVERS: dict[str, Solver] = {}

_A = "services.allocation."
MODULE_OF: dict[str, str] = {
    "auto": _A + "auto",
    "exact": _A + "exact",
    "pso": _A + "pso",
    "pso_warm": _A + "pso_warm",
    "waterfilling": _A + "waterfilling",
    "tradeoff": _A + "tradeoff",
    "relax_round": _A + "relax_round",
    "l2m": _A + "learned.l2m",
    "l2m_set": _A + "learned.set_l2m",
    "dqn": _A + "learned.dqn",
    **{b: _A + "baselines" for b in ("remember", "comcen", "sencen", "faircen", "greedy")},
    "semcom": _A + "baselines",
}
"""Where each built-in solver lives: one request imports only its solver's module."""
_loaded = False


def register(cls: type[Solver]) -> type[Solver]:
    """Class decorator: make a solver available as ``solve(instance, cls.name)``."""
    if not cls.name:
        raise TypeError(f"{cls.__name__} has no name")
    SOLVERS[cls.name] = cls()
    return cls


def load_solvers() -> dict[str, Solver]:
    """Import every solver module once; modules that do not exist yet are skipped."""
    global _loaded
    if not _loaded:
        _loaded = True
        for mod in dict.fromkeys(MODULE_OF.values()):
            importlib.import_module(mod)
    return SOLVERS


def available_solvers() -> list[str]:
    return sorted(load_solvers())


def get_solver(name: str) -> Solver:
    """The registered solver called `name`, or a 422 naming ``solver``."""
    if name not in SOLVERS and name in MODULE_OF:
        importlib.import_module(MODULE_OF[name])
    solvers = SOLVERS if name in SOLVERS else load_solvers()
    if name not in solvers:
        raise InvalidInput(
            f"solver: unknown solver {name!r}; available: {sorted(solvers)}",
            details={"field": "solver", "available": sorted(solvers)},
        )
    return solvers[name]


def parse_options(name: str, raw: Options | SolverOptions | None) -> SolverOptions:
    """Raw options validated into solver `name`'s model; a 422 naming ``options.<option>``."""
    model = get_solver(name).Options
    if isinstance(raw, model):
        return raw
    if isinstance(raw, SolverOptions):
        raw = raw.model_dump(exclude_unset=True)
    try:
        return model.model_validate(dict(raw or {}))
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "options"
        msg = "unknown option" if err["type"] == "extra_forbidden" else err["msg"]
        raise InvalidInput(
            f"options.{where}: {msg} (solver {name!r}; options: {sorted(model.model_fields)})",
            details={"field": f"options.{where}", "options": sorted(model.model_fields)},
        ) from None


class InvalidDecision(AppError):
    """A solver produced a decision the service must not return (NaN, a 0-W upload)."""

    status_code = 500
    code = "invalid_decision"


def check_sane(instance: Instance, decision: Decision) -> None:
    """The last guard: finite powers and x, and no selected UAV left at 0 W that needs a rate.

    Valid input never reaches it (tests/allocation/test_input_rules.py); if a solver ever
    breaks, the caller gets a clear error instead of a decision with NaN in it.
    """
    p = np.asarray(decision.power_w, dtype=np.float64)
    bad = []
    if p.shape != (instance.k,) or not np.all(np.isfinite(p)):
        bad.append("a power that is not a finite number")
    if not np.all(np.isfinite(np.asarray(decision.x, dtype=np.float64))):
        bad.append("a selection value x that is not finite")
    if not np.isfinite(decision.objective):
        bad.append("a non-finite objective")
    need = instance.required_rate_bps > 0
    # /allocate/power keeps a requested set and names who had to be dropped: those may be 0 W
    dropped = set(decision.diagnostics.get("dropped", ()))
    told = np.array([u in dropped for u in instance.ids], dtype=bool)
    zero = np.flatnonzero(np.asarray(decision.selected, bool) & need & ~(p > 0) & ~told)
    if zero.size:
        bad.append(f"selected UAVs at 0 W: {[instance.ids[i] for i in zero[:5]]}")
    if bad:
        raise InvalidDecision(
            f"solver {decision.solver!r} produced an invalid decision ({'; '.join(bad)}); "
            "nothing was returned. Please report the request.",
            details={"solver": decision.solver, "problems": bad},
        )


def run(instance: Instance, name: str, options: Options | SolverOptions | None = None) -> Decision:
    """Run solver `name` with validated options; the Decision with `solver`, `solve_time_s`,
    the re-checked `feasible` and `objective` set.

    `diagnostics["delivered"]` lists the indices of UAVs whose rate meets the requirement,
    whether selected or not.
    """
    solver = get_solver(name)
    opts = parse_options(name, options)
    cap = solver.capabilities
    if cap.max_k is not None and instance.k > cap.max_k:
        raise InvalidInput(
            f"uavs: solver {name!r} handles at most K_max = {cap.max_k} UAVs, got {instance.k}; "
            "'auto' handles any fleet size",
            details={"field": "uavs", "limit": cap.max_k, "k": instance.k},
        )
    solver.prepare()
    t0 = time.perf_counter()
    decision = solver.solve(instance, opts)
    decision.solve_time_s = time.perf_counter() - t0
    decision.solver = decision.solver or name
    if decision.solver != name:  # a fallback (water-filling → auto) keeps the asked name
        decision.diagnostics.setdefault("ran", decision.solver)
        decision.solver = name
    got = delivered(instance, decision.power_w) & ((decision.power_w > 0) | decision.selected)
    decision.feasible = within_budget(instance, decision.power_w) and bool(
        got[decision.selected].all()
    )
    decision.objective = float(instance.weights[decision.selected].sum())
    decision.diagnostics.setdefault("delivered", [int(i) for i in got.nonzero()[0]])
    check_sane(instance, decision)
    return decision


def solve(instance: Instance, solver: str = "pso", **options: Any) -> Decision:
    """:func:`run` with options as keywords: ``solve(inst, "pso", beta=0.5)``.

    The default stays ``pso`` for the harnesses that reproduce the paper's tables; the API's
    default (``auto``) is set in the request model.
    """
    return run(instance, solver, options)
