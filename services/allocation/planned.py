"""MemCen's deadline on a dynamic channel: check a decision on the planned channel.

Before the flight MemCen selects on channel *statistics* (``services.allocation.statistics``),
one number per link. On a channel that moves in and out of building shadow that number cannot
tell a link blocked for the second half of the flight from a steady one, so a set chosen on
it can miss the deadline that is a constraint of MemCen's problem. The planned trajectories do
fix each link's distance and blockage at every second, so the server can *predict* the
per-second effective gains before take-off (fading at its mean) and replay the fast timescale
over them (``services.allocation.schedule``). :func:`check_decision` keeps the part of the
decision that finishes there, then adds back what still fits.

Only MemCen's solvers take the check: the baselines run as the paper runs them, on their own
objective (some of SenCen's uploads "fail to complete" in its Table V).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from services.allocation.feasibility import min_power_fitting
from services.allocation.problem import Decision, FloatArray, Instance, make_decision
from services.allocation.problem import delivered as delivered_mask
from services.allocation.schedule import (
    PACINGS,
    POLICIES,
    best_deliverable_subset,
    deliverable_subset,
    fill_deliverable,
    finished,
    pacing_horizons_s,
    replay_window,
)
from services.errors import InvalidInput

PLANNED_CHECK_SOLVERS = frozenset(
    {"auto", "pso", "exact", "l2m", "l2m_set", "dqn", "relax_round", "waterfilling", "tradeoff"}
)
"""MemCen's solvers: the ones whose set the planned-channel check applies to."""

SEARCHES = ("repair", "exact")
DEFAULT_MARGIN = 0.05
"""Payload padding of the check, for the fading the prediction leaves out."""


def validate_series(
    instance: Instance, gains_series: Sequence[FloatArray], times_s: FloatArray
) -> tuple[list[FloatArray], FloatArray]:
    """The series as arrays, checked against the instance: (S, K, K) gains.

    ``times_s`` count from the start of the upload window (the end of the pilot phase), so
    the window is [0, T − T_Pilot); snapshots from its end on are a plan that outlasts the
    upload and are not replayed (``snapshots_in_window`` says how many were). InvalidInput
    names the ``planned`` field at fault.
    """
    k = instance.k
    times = np.asarray(times_s, dtype=float)
    gs = [np.asarray(g, dtype=float) for g in gains_series]
    if any(g.shape != (k, k) for g in gs):
        raise InvalidInput(
            f"planned.gains: every snapshot must be a {k}×{k} matrix (one row and column per "
            "UAV, in the order of uavs)",
            details={"field": "planned.gains"},
        )
    return gs, times


def _check_options(policy: str, search: str, pacing: str) -> None:
    """Reject an unknown policy, search or pacing before any work is done."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    if search not in SEARCHES:
        raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
    if pacing not in PACINGS:
        raise ValueError(f"pacing must be one of {PACINGS}, got {pacing!r}")


def _radio(instance: Instance) -> dict[str, float]:
    """The instance's radio parameters, as the schedule functions take them."""
    return {
        "bandwidth_hz": instance.bandwidth_hz,
        "noise_power_w": instance.noise_power_w,
        "p_max_w": instance.p_max_w,
        "p_sum_w": instance.p_sum_w,
    }


def _planned_report(
    ids: Sequence[str],
    masks: dict[str, np.ndarray],
    left: FloatArray,
    need: FloatArray,
    margin: float,
    policy: str,
    pacing: str,
    searched: str,
    gs: list[FloatArray],
    times: FloatArray,
    window: float,
) -> dict:
    """``diagnostics["planned_check"]`` (less ``time_s``): what the check changed and predicts."""
    start, keep, filled = masks["start"], masks["keep"], masks["filled"]
    return {
        "selected_on_statistics": [ids[i] for i in np.flatnonzero(start)],
        "dropped": [ids[i] for i in np.flatnonzero(start & ~keep)],
        "added": [ids[i] for i in np.flatnonzero(keep & ~start & ~filled)],
        "filled": [ids[i] for i in np.flatnonzero(filled)],
        "finishes_on_planned": [ids[i] for i in np.flatnonzero(keep & finished(left, need))],
        "planned_left_bits": {ids[i]: float(max(left[i], 0.0)) for i in np.flatnonzero(keep)},
        "margin": float(margin),
        "policy": policy,
        "pacing": pacing,
        "search": searched,
        "snapshots": len(gs),
        "snapshots_in_window": int(np.sum(times < window)),
    }


def check_decision(
    instance: Instance,
    decision: Decision,
    gains_series: Sequence[FloatArray],
    times_s: FloatArray,
    *,
    margin: float = DEFAULT_MARGIN,
    policy: str = "eager",
    search: str = "exact",
    pacing: str = "planned",
    fill: bool = True,
    backoff_db: float = 0.0,
) -> Decision:
    """The decision made deliverable on the planned channel (value and priority η·QoM).

    The solver's set, less what it cannot deliver even on its statistics, is replayed over
    the window with payloads padded by ``margin``; members that would miss the deadline go
    (``schedule.deliverable_subset``), UAVs with value that still fit come back. ``search=
    "exact"`` then looks for a more valuable deliverable set among all of them
    (``schedule.best_deliverable_subset``; the repair stands when too many UAVs have value).
    ``pacing="planned"`` replays each member's rate target against its pacing horizon on this
    channel (``schedule.pacing_horizons_s``), ``"flat"`` against the time left. ``fill`` then
    adds UAVs without value, highest η first, while every upload still finishes
    (``schedule.fill_deliverable``): the objective is indifferent to them, the questions not.
    ``backoff_db`` replays on every gain that much weaker than predicted (the pacing horizons
    stay the prediction's, as the flight paces on it): a forecast with a dB-scale error is
    checked on a pessimistic version of itself, where a payload margin alone is too small.
    The returned decision has the minimal powers of the kept set on the request's
    (statistical) gains, and ``diagnostics["planned_check"]`` says what changed and what the
    replay predicts:
    ``selected_on_statistics`` (the solver's set that its powers deliver on the statistics),
    ``dropped``, ``added``, ``finishes_on_planned``, ``planned_left_bits`` (unpadded) and
    ``time_s`` (also counted in the decision's ``solve_time_s``).
    """
    _check_options(policy, search, pacing)
    t0 = time.perf_counter()
    gs, times = validate_series(instance, gains_series, times_s)
    if not (np.isfinite(backoff_db) and backoff_db >= 0):
        raise ValueError(f"backoff_db must be a finite number >= 0, got {backoff_db!r}")
    ids = instance.ids
    need = instance.payload_bits - instance.pilot_bits
    w = instance.weights
    radio = _radio(instance)
    window = instance.remaining_time_s
    horizons = (
        pacing_horizons_s(
            gs,
            times,
            window,
            bandwidth_hz=instance.bandwidth_hz,
            noise_power_w=instance.noise_power_w,
            p_max_w=instance.p_max_w,
        )
        if pacing == "planned"
        else None
    )
    paced = {"policy": policy, "margin": margin, "horizons_s": horizons}
    gs = [g * 10.0 ** (-backoff_db / 10.0) for g in gs]  # checked on the pessimistic forecast
    chosen = decision.selected.copy()
    on_stats = decision.diagnostics.get("delivered", np.flatnonzero(chosen).tolist())
    start = chosen & np.isin(np.arange(instance.k), list(on_stats))
    keep = deliverable_subset(gs, times, window, start, need, w, w, **paced, **radio)
    searched = "repair"
    if search == "exact":
        exact = best_deliverable_subset(
            gs, times, window, need, w, w, incumbent=keep, **paced, **radio
        )
        if exact is not None:
            keep, searched = exact, "exact"
    filled = np.zeros(instance.k, dtype=bool)
    if fill:
        order = [int(i) for i in np.argsort(-instance.eta, kind="stable") if w[i] <= 0]
        grown = fill_deliverable(gs, times, window, keep, need, order, w, **paced, **radio)
        filled, keep = grown & ~keep, grown
    left, _ = replay_window(
        gs, times, window, keep, need, w, policy=policy, horizons_s=horizons, **radio
    )
    p, drops = min_power_fitting(instance, keep)
    masks = {"start": start, "keep": keep, "filled": filled}
    report = _planned_report(
        ids, masks, left, need, margin, policy, pacing, searched, gs, times, window
    )
    report["backoff_db"] = float(backoff_db)
    diagnostics = {**decision.diagnostics, "planned_check": report}
    diagnostics.pop("delivered", None)
    if drops:
        diagnostics["warnings"] = [
            *diagnostics.get("warnings", []),
            "the set that finishes on the planned channel does not fit the request's statistical "
            f"gains: {[ids[i] for i in drops]} get no power there",
        ]
        # the set still flies (its powers come per snapshot); named, so the 0 W is not a bug
        diagnostics["dropped"] = [ids[i] for i in drops]
    report["time_s"] = time.perf_counter() - t0
    out = make_decision(instance, keep, p, diagnostics=diagnostics)
    got = delivered_mask(instance, p) & keep
    out.diagnostics["delivered"] = [int(i) for i in np.flatnonzero(got)]
    out.solver = decision.solver
    out.solve_time_s = decision.solve_time_s + report["time_s"]  # the check is part of the solve
    return out


__all__ = [
    "DEFAULT_MARGIN",
    "PLANNED_CHECK_SOLVERS",
    "SEARCHES",
    "check_decision",
    "validate_series",
]
