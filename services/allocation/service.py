"""The allocation service: request models in, response models out, no HTTP.

`allocate`, `allocate_power` and `allocate_region` are what `api/allocation.py` and
`laqa allocate` call. They build one validated `Instance` from the request (computing gains
from channel vectors when given), run the solver, and express the decision per UAV id.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from services.allocation.auto import certify
from services.allocation.feasibility import min_power_fitting
from services.allocation.options import SolverOptions, TradeoffOptions
from services.allocation.planned import PLANNED_CHECK_SOLVERS, check_decision
from services.allocation.power import max_rate_power
from services.allocation.problem import Decision, Instance, evaluate, make_decision
from services.allocation.radio import Radio
from services.allocation.schemas import (
    AllocateRequest,
    AllocateResponse,
    PowerRequest,
    RegionPoint,
    RegionRequest,
    RegionResponse,
    SolverInfo,
    SolverList,
)
from services.allocation.solvers import check_sane, get_solver, load_solvers, parse_options, run
from services.allocation.tradeoff import solve_q, sweep
from services.config import Settings
from services.errors import InvalidInput

_FIELD_NAMES = {
    "ids": "uavs[].id",
    "gains": "channel.gains",
    "qom": "uavs[].qom",
    "eta": "uavs[].eta",
    "payload_bits": "uavs[].payload_bits",
    "pilot_bits": "uavs[].pilot_bits",
    "coverage_m2": "uavs[].coverage_m2",
    "similarity": "uavs[].similarity",
    "gae_score": "uavs[].gae_score",
}


def _optional(values: list[float | None], name: str) -> np.ndarray | None:
    if all(v is None for v in values):
        return None
    if any(v is None for v in values):
        raise InvalidInput(
            f"uavs[].{name}: give it for every UAV or for none", details={"field": name}
        )
    return np.array(values, dtype=np.float64)


def build_instance(req: AllocateRequest, settings: Settings) -> Instance:
    """Validated Instance from a request; InvalidInput names the request field at fault."""
    k = len(req.uavs)
    if k > settings.max_uavs:
        raise InvalidInput(
            f"uavs: {k} UAVs exceed the limit of {settings.max_uavs} (max_uavs)",
            details={"field": "uavs", "limit": settings.max_uavs},
        )
    ch = req.channel
    if ch.vectors is not None:
        if len(ch.vectors) != k:
            raise InvalidInput(
                f"channel.vectors: {len(ch.vectors)} vectors for {k} UAVs",
                details={"field": "channel.vectors"},
            )
        h = np.array([np.asarray(v.real) + 1j * np.asarray(v.imag) for v in ch.vectors])
        radio = Radio(req.bandwidth_hz, req.noise_power_w, ch.receiver, vectors=h)
    else:
        if len(ch.gains) != k or any(len(row) != k for row in ch.gains):
            raise InvalidInput(
                f"channel.gains: must be a {k}×{k} matrix (one row and column per UAV)",
                details={"field": "channel.gains"},
            )
        radio = Radio(req.bandwidth_hz, req.noise_power_w, ch.receiver, gains=np.array(ch.gains))
    u = req.uavs
    try:
        return Instance.from_radio(
            radio,
            ids=tuple(x.id for x in u),
            qom=[x.qom for x in u],
            eta=[x.eta for x in u],
            payload_bits=[x.payload_bits for x in u],
            pilot_bits=[x.pilot_bits for x in u],
            deadline_s=req.deadline_s,
            p_max_w=req.p_max_w,
            p_sum_w=req.p_sum_w,
            pilot_time_s=req.pilot_time_s,
            coverage_m2=_optional([x.coverage_m2 for x in u], "coverage_m2"),
            similarity=_optional([x.similarity for x in u], "similarity"),
            gae_score=_optional([x.gae_score for x in u], "gae_score"),
            mu=req.mu,
        )
    except InvalidInput as exc:
        field = (exc.details or {}).get("field") if isinstance(exc.details, dict) else None
        if field in _FIELD_NAMES:
            message = exc.message.replace(f"{field}:", f"{_FIELD_NAMES[field]}:", 1)
            details = {**exc.details, "field": _FIELD_NAMES[field]}
            raise InvalidInput(message, details=details) from None
        raise


def _jsonable(value: Any) -> Any:
    """Diagnostics as plain JSON: numpy → Python, non-finite floats → None."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


def to_response(instance: Instance, decision: Decision) -> AllocateResponse:
    """Express a Decision per UAV id with rates, upload times and totals."""
    ids = instance.ids
    sinr, rate = evaluate(instance, decision.power_w) if instance.k else (np.zeros(0),) * 2
    sel = decision.selected
    done = np.zeros(instance.k, dtype=bool)
    for i in decision.diagnostics.get("delivered", []):
        done[int(i)] = True
    remaining_bits = instance.payload_bits - instance.pilot_bits
    upload: dict[str, float | None] = {}
    for i in np.flatnonzero(sel):
        if remaining_bits[i] <= 0:
            upload[ids[i]] = float(instance.pilot_time_s)
        elif rate[i] > 0:
            upload[ids[i]] = float(instance.pilot_time_s + remaining_bits[i] / rate[i])
        else:
            upload[ids[i]] = None
    diag = dict(decision.diagnostics)
    diag.pop("delivered", None)  # given per id in `delivered`
    warnings = [str(w) for w in diag.pop("warnings", [])]
    if not decision.feasible:
        warnings.append("not every selected upload completes by the deadline with these powers")
    diag.setdefault("iterations", 0)
    cert = diag.pop("certificate", None)
    fallback = diag.pop("fallback", None)
    if cert is None and decision.solver and _memcen(decision.solver) and decision.feasible:
        cert = certify(instance, float(instance.weights[sel].sum())).as_dict()
    check_sane(instance, decision)
    x = decision.x
    diag.setdefault("zero_one_residual", float(np.sum(x * (1 - x))))
    return AllocateResponse(
        selected=[ids[i] for i in np.flatnonzero(sel)],
        x={ids[i]: float(x[i]) for i in range(instance.k)},
        power_w={ids[i]: float(decision.power_w[i]) for i in range(instance.k)},
        sinr={ids[i]: float(sinr[i]) for i in range(instance.k)},
        rate_bps={ids[i]: float(rate[i]) for i in range(instance.k)},
        objective=float(instance.weights[sel].sum()),
        delivered_objective=float(instance.weights[done].sum()),
        sum_rate_bps=float(rate.sum()),
        min_rate_bps=float(rate[sel].min()) if sel.any() else 0.0,
        upload_time_s=upload,
        feasible=bool(decision.feasible),
        delivered=[ids[i] for i in np.flatnonzero(done)],
        pilot_time_s=float(instance.pilot_time_s),
        solver=decision.solver,
        solve_time_s=float(decision.solve_time_s),
        warnings=warnings,
        certificate=cert,
        fallback=fallback,
        diagnostics=_jsonable(diag),
    )


def _memcen(solver: str) -> bool:
    """Whether `solver` is a registered solver of MemCen's objective (its bound applies)."""
    try:
        return get_solver(solver).capabilities.objective == "memcen"
    except InvalidInput:
        return False


def allocate(req: AllocateRequest, settings: Settings) -> AllocateResponse:
    """Solve problem P1 with `req.solver`, or problem Q when `req.mu` is set.

    With `req.planned` the slow timescale also checks MemCen's set on the planned channel
    (two time scales, §V-D): `channel` holds the statistics it selects on, `planned` the
    per-snapshot prediction its deadline is checked on (``services.allocation.planned``).
    """
    instance = build_instance(req, settings)
    solver = "tradeoff" if req.mu is not None else req.solver
    if req.planned is not None and solver not in PLANNED_CHECK_SOLVERS:
        raise InvalidInput(
            f"planned: the planned-channel check is MemCen's deadline constraint; solver "
            f"{solver!r} is a baseline, which runs on its own objective. MemCen's solvers: "
            f"{sorted(PLANNED_CHECK_SOLVERS)}",
            details={"field": "planned", "solvers": sorted(PLANNED_CHECK_SOLVERS)},
        )
    decision = run(instance, solver, _options(req, solver, settings))
    if req.planned is not None and instance.k:
        decision = check_decision(
            instance,
            decision,
            req.planned.gains,
            req.planned.times_s,
            margin=req.planned.margin,
            policy=req.planned.policy,
            search=req.planned.search,
            pacing=req.planned.pacing,
            fill=req.planned.fill,
            backoff_db=req.planned.backoff_db,
        )
    return to_response(instance, decision)


_LIMIT_OPTION = {"exact": "max_uavs", "sencen": "max_uavs", "tradeoff": "exact_max_uavs"}
"""The option each exact-search solver takes its candidate limit in (settings.exact_max_uavs)."""


def _options(req: AllocateRequest, solver: str, settings: Settings) -> SolverOptions:
    """The solver's options with the request's own search fields folded in (auto's) and the
    settings' exact-search limit where the request leaves it unset."""
    opts = _request_options(req, solver)
    key = _LIMIT_OPTION.get(solver)
    if key is not None and getattr(opts, key) is None:
        opts = opts.model_copy(update={key: settings.exact_max_uavs})
    return opts


def _request_options(req: AllocateRequest, solver: str) -> SolverOptions:
    if solver == "tradeoff" and req.mu is not None:
        return TradeoffOptions(mu=req.mu)
    extra = {
        k: v
        for k, v in (("time_limit_s", req.time_limit_s), ("gap_tolerance", req.gap_tolerance))
        if v is not None
    }
    if extra and solver != "auto":
        field = next(iter(extra))
        raise InvalidInput(
            f"{field}: only solver 'auto' takes {', '.join(extra)} (solver {solver!r})",
            details={"field": field},
        )
    options = req.options if solver == req.solver else None
    opts = parse_options(solver, options)
    return opts.model_copy(update=extra) if extra else opts


def _no_planned(req: AllocateRequest, endpoint: str) -> None:
    if req.planned is not None:
        raise InvalidInput(
            f"planned: only /allocate checks a set on a planned channel, not {endpoint}",
            details={"field": "planned"},
        )


def allocate_power(req: PowerRequest, settings: Settings) -> AllocateResponse:
    """Fixed selected set, new channel: minimal (mode "min"), rate-maximising ("max") or
    minimal powers spent up to the budget ("eager", the fast timescale's rule).

    If the set no longer fits, the lowest-weight members are dropped until it does; the
    response keeps the requested set as `selected`, reports `feasible: false` and names the
    dropped UAVs in diagnostics, so the fleet manager decides. ``horizon_s`` paces members by
    the planned channel (``schedule.paced``): their targets, and ``feasible``, are the paced
    ones.
    """
    t0 = time.perf_counter()
    _no_planned(req, "/allocate/power")
    instance = build_instance(req, settings)
    index = {u: i for i, u in enumerate(instance.ids)}
    unknown = [u for u in req.selected if u not in index]
    if unknown:
        raise InvalidInput(
            f"selected: unknown UAV ids {unknown}", details={"field": "selected", "ids": unknown}
        )
    if len(set(req.selected)) != len(req.selected):
        raise InvalidInput("selected: duplicate UAV ids", details={"field": "selected"})
    mask = np.zeros(instance.k, dtype=bool)
    mask[[index[u] for u in req.selected]] = True
    if req.horizon_s:
        from services.allocation.schedule import paced

        strays = sorted(set(req.horizon_s) - set(req.selected))
        if strays:
            raise InvalidInput(
                f"horizon_s: {strays} are not in selected",
                details={"field": "horizon_s", "ids": strays},
            )
        instance = paced(instance, {index[u]: h for u, h in req.horizon_s.items()})
    p, drops = min_power_fitting(instance, mask)
    keep = mask.copy()
    keep[drops] = False
    dropped = [instance.ids[i] for i in drops]
    if req.mode == "max":
        p = max_rate_power(instance, keep, deliver=keep, start_power_w=p)
    elif req.mode == "eager":
        from services.allocation.schedule import spend_budget

        p = spend_budget(p, instance.p_max_w, instance.p_sum_w)
    decision = make_decision(
        instance, mask, p, diagnostics={"mode": req.mode, "dropped": dropped, "iterations": 1}
    )
    from services.allocation.problem import delivered

    got = delivered(instance, p) & ((p > 0) | mask)
    decision.diagnostics["delivered"] = [int(i) for i in np.flatnonzero(got)]
    decision.solver = f"power-{req.mode}"
    decision.solve_time_s = time.perf_counter() - t0
    return to_response(instance, decision)


def solver_list() -> SolverList:
    """The registry as the API lists it."""
    solvers = load_solvers()
    names = sorted(solvers)
    return SolverList(solvers=names, catalog=[SolverInfo(**solvers[n].describe()) for n in names])


def allocate_region(req: RegionRequest, settings: Settings) -> RegionResponse:
    """Sweep μ and return the accuracy–rate boundary points of problem Q."""
    t0 = time.perf_counter()
    _no_planned(req, "/allocate/region")
    instance = build_instance(req, settings)
    rows = sweep(instance, req.mus, exact_max_uavs=settings.exact_max_uavs)
    points = [RegionPoint(**{k: v for k, v in r.items() if k != "power_w"}) for r in rows]
    return RegionResponse(points=points, solve_time_s=time.perf_counter() - t0)


__all__ = ["allocate", "allocate_power", "allocate_region", "build_instance", "solve_q"]
