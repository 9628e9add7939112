"""Town05's two timescales (Table V / VI): select before the flight on channel statistics,
re-allocate power on each CSI snapshot during it, on the same forecast channel for every method.

A UAV whose delivered bits by the window's end fall short of its payload is *incomplete* and
its memory does not count.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchmarks.e2e import Trial, allocation_request, gains_of, score_memory
from demo.evaluation import MethodResult
from services.allocation.planned import PLANNED_CHECK_SOLVERS
from services.allocation.statistics import series_path_gain, statistical_gains
from services.config import get_settings
from services.orchestrator.fleet import stable_seed


def _drop_priority(trial: Trial, solver: str, path_gain: np.ndarray) -> dict[str, float]:
    """What a method gives up first when a snapshot cannot carry its whole set.

    Each method keeps its own notion of value on the fast timescale: MemCen and Greedy the GAE
    value, SenCen coverage, SemCom dissimilarity to M0, ComCen / FairCen the link itself (the
    statistical gain ``path_gain`` (K,), in ``trial.ids`` order, so the weakest link goes
    first). Only the order matters.
    """
    if solver in ("sencen",):
        return {u: trial.coverage_m2[u] for u in trial.ids}
    if solver in ("semcom",):
        return {u: 1.0 - trial.similarity[u] for u in trial.ids}
    if solver in ("comcen", "faircen"):
        return {u: float(path_gain[i]) for i, u in enumerate(trial.ids)}
    return {u: trial.eta[u] * trial.qoms[u] for u in trial.ids}


def mission_window_s(trial: Trial) -> float:
    """The upload window of the fast timescale: the flight itself (§V-D).

    The paper's Town05 mission lasts 200 s and MemCen "adapts transmit power using
    instantaneous CSI" *during flight*, with the set chosen *before flight*; the channel series
    covers exactly the flight (1-s snapshots). So uploads run over the flight's snapshots and
    end with it; a static scenario keeps its collection budget T.
    """
    span = trial.scenario.channels.span_s
    return float(trial.comm.collection_time_s) if span is None else span


FORECAST_SIGMA_DB = 3.0
FORECAST_RHO = 0.9
"""Forecast-error model (``prereg.md``): the planned large-scale gain times a log-normal
error per link, AR(1) in dB over the 1-s snapshots (σ, correlation per snapshot)."""

CHECK_BACKOFF_DB = 1.5
"""MemCen's pre-flight check replays on the forecast this many dB weaker (half the forecast
error σ): with the 5 % payload margin alone, a 3-dB forecast error lost 1–2 of its uploads
in flight on 5 of 6 development seeds (``docs/reproducing-the-paper.md``)."""

NO_PLAN = "MemCen (no plan)"
"""The row that runs MemCen's solver on channel statistics only, as the baselines decide."""


def planned_gains(
    trial: Trial, *, sigma_db: float = FORECAST_SIGMA_DB, rho: float = FORECAST_RHO
) -> list[np.ndarray]:
    """Per-snapshot effective gains the server forecasts before the flight (every method's).

    Distance and blockage along the planned trajectories give the large-scale gain g_k(t)
    (``simulator.channels.planned_path_gains``); small-scale fading is not known, and
    its expectation gives the MRC statistics E‖h_k‖² = N·g_k(t), interference ≈ g_j(t)
    (:func:`~services.allocation.statistics.statistical_gains`). With N = 256 antennas the
    fading hardens. The trajectories are not flown exactly as planned, so the forecast carries
    an error: g_k(t)·10^(e_k(t)/10), e an AR(1) process in dB with standard deviation
    ``sigma_db`` and lag-1 correlation ``rho``, seeded by the trial (``sigma_db=0``: exact).
    One (K, K) matrix per snapshot.
    """
    from simulator.channels import planned_path_gains

    ch = trial.scenario.channels
    g = planned_path_gains(ch, trial.comm, [ch.uav_ids.index(u) for u in trial.ids])
    if sigma_db > 0:
        rng = np.random.default_rng(stable_seed("forecast", trial.preset, trial.seed))
        e = np.empty(g.shape)
        e[0] = rng.normal(0.0, sigma_db, g.shape[1])
        for s in range(1, g.shape[0]):
            e[s] = rho * e[s - 1] + np.sqrt(1 - rho**2) * rng.normal(0.0, sigma_db, g.shape[1])
        g = g * 10.0 ** (e / 10.0)
    n = int(np.asarray(ch.h_series).shape[-1])
    return [statistical_gains(g[s], n) for s in range(g.shape[0])]


def _vec(trial: Trial, values: dict[str, float]) -> np.ndarray:
    return np.array([float(values[u]) for u in trial.ids])


def _radio(trial: Trial, noise_power_w: float) -> dict[str, float]:
    c = trial.comm
    return {
        "bandwidth_hz": float(c.bandwidth_hz),
        "noise_power_w": float(noise_power_w),
        "p_max_w": float(c.power_max_w),
        "p_sum_w": float(c.power_sum_w),
    }


def upload_window(
    trial: Trial,
    selected: Sequence[str],
    gains: Sequence[np.ndarray],
    *,
    times: np.ndarray,
    window_s: float,
    need: dict[str, float],
    priority: dict[str, float],
    noise_power_w: float,
    policy: str = "eager",
    horizons_s: np.ndarray | None = None,
) -> tuple[dict[str, float], list[float]]:
    """The fast timescale over the trial's upload window (``services.allocation.schedule``):
    bits still missing per UAV, and the sum rate of each snapshot. ``horizons_s`` (S, K)
    paces each member by the planned channel (``schedule.pacing_horizons_s``)."""
    from services.allocation.schedule import replay_window

    left, sums = replay_window(
        gains,
        times,
        window_s,
        np.isin(trial.ids, list(selected)),
        _vec(trial, need),
        _vec(trial, priority),
        policy=policy,
        horizons_s=horizons_s,
        **_radio(trial, noise_power_w),
    )
    return dict(zip(trial.ids, left.tolist(), strict=True)), sums


def two_timescale(
    trial: Trial,
    *,
    methods: Sequence[tuple[str, str]],
    with_qa: bool = True,
    policy: str = "eager",
    window_s: float | None = None,
    noise_power_w: float | None = None,
    details: list[dict[str, Any]] | None = None,
    statistic: str = "rate",
    search: str = "exact",
    margin: float | None = None,
    pacing: str = "planned",
    fill: bool = True,
    forecast_sigma_db: float = FORECAST_SIGMA_DB,
    backoff_db: float = CHECK_BACKOFF_DB,
) -> list[MethodResult]:
    """Select from channel statistics before the flight, re-allocate power during it.

    Slow timescale (before flight): the pilots go up first, at equal power on the statistical
    gains (eq. pilot-overhead gives T_Pilot); then each method decides on the expected gains
    with T − T_Pilot = the upload window (the flight, :func:`mission_window_s`). Its set is
    the UAVs that decision delivers (FairCen's equal-rate powers may deliver none).

    Fast timescale (during flight): at each snapshot t the set stays fixed; members that have
    finished stop transmitting, the others get the minimal powers for the rate that finishes
    their *remaining* bits by the window's end (remaining / (W − t)), so a UAV that fell
    behind during a blockage catches up later. ``policy="eager"`` then spends the rest of the
    budget with one common scale factor (``schedule.spend_budget``); ``"jit"`` keeps the minimal
    powers. When a snapshot cannot carry the whole set, members it cannot serve even alone
    pause first, then the method's own lowest-priority members (:func:`_drop_priority`).
    Delivered bits integrate each snapshot's rate until the next one. Uploads short of their
    payload at the window's end are incomplete: dropped from the memory and the UAV count.
    MemCen's solvers (:data:`PLANNED_CHECK_SOLVERS`) also send the planned trajectory's
    predicted channel (:func:`planned_gains`) with their request, so ``/allocate`` replays
    their set on it before the flight and keeps a deliverable one
    (``services.allocation.planned``): the deadline is a constraint of MemCen's problem, and
    on a dynamic channel one statistic per link cannot check it. The baselines keep the set their
    own objective picks, as the paper runs them.

    ``pacing="planned"`` (default) spreads each member's remaining bits by the planned channel,
    for every method alike: the server knows every UAV's planned trajectory, so a link that
    will be blocked late uploads its share before (``schedule.pacing_horizons_s``); ``"flat"``
    asks for remaining / (W − t). MemCen's planned check replays the same pacing; ``fill``
    lets it add UAVs without value while everyone still finishes (``planned.fill``).
    The planned channel is the forecast of :func:`planned_gains` (error ``forecast_sigma_db``),
    the same for every method; the row named :data:`NO_PLAN` skips MemCen's planned check.
    MemCen's check replays on that forecast ``backoff_db`` weaker (:data:`CHECK_BACKOFF_DB`).
    Sum rate: the payload of the completed uploads over the window (0 when none completes).
    """
    from services.allocation.schedule import PACINGS, POLICIES

    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    if pacing not in PACINGS:
        raise ValueError(f"pacing must be one of {PACINGS}, got {pacing!r}")
    noise = float(noise_power_w or trial.comm.noise_power_w)
    times, series, path_gain, stats, t_pilot = _slow_statistics(trial, noise, statistic)
    window = float(window_s or mission_window_s(trial))
    snapshot_gains = [gains_of(series[s], trial.comm.receiver, noise) for s in range(len(times))]
    plan = (
        planned_gains(trial, sigma_db=forecast_sigma_db)
        if trial.scenario.channels.is_dynamic
        else None
    )
    horizons = _pacing_horizons(trial, plan, times, window, noise, pacing)
    planned = _planned_body(plan, times, policy, pacing, fill, search, margin, backoff_db)
    need = {u: trial.payload_bits[u] - trial.pilot_bits[u] for u in trial.ids}
    fast = _FastTimescale(snapshot_gains, times, window, need, noise, policy, horizons)
    out = []
    for name, solver in methods:
        r = _run_method(trial, name, solver, stats, path_gain, t_pilot, planned, fast, details)
        if with_qa:
            score_memory(trial, r)
        out.append(r)
    return out


@dataclass(frozen=True)
class _FastTimescale:
    """The fast timescale every method's uploads share: snapshots, window, payloads, pacing."""

    snapshot_gains: list[np.ndarray]
    times: np.ndarray
    window: float
    need: dict[str, float]
    noise: float
    policy: str
    horizons: np.ndarray | None


def _slow_statistics(
    trial: Trial, noise: float, statistic: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Snapshot times, the (S, K, N) channel series, its per-link statistic and T_Pilot."""
    from services.allocation.problem import pilot_time

    sc, c = trial.scenario, trial.comm
    ch = sc.channels
    rows = [ch.uav_ids.index(u) for u in trial.ids]
    times = np.asarray(ch.times_s, dtype=float) if ch.is_dynamic else np.array([0.0])
    series = np.asarray(ch.h_series)[:, rows] if ch.is_dynamic else trial.h[None]
    path_gain = series_path_gain(
        series,
        statistic=statistic,
        p_max_w=c.power_max_w,
        p_sum_w=c.power_sum_w,
        noise_power_w=noise,
    )
    stats = statistical_gains(path_gain, int(series.shape[-1]))
    t_pilot = pilot_time(
        stats,
        np.array([trial.pilot_bits[u] for u in trial.ids]),
        bandwidth_hz=c.bandwidth_hz,
        noise_power_w=noise,
        p_max_w=c.power_max_w,
        p_sum_w=c.power_sum_w,
    )
    return times, series, path_gain, stats, t_pilot


def _pacing_horizons(
    trial: Trial,
    plan: list[np.ndarray] | None,
    times: np.ndarray,
    window: float,
    noise: float,
    pacing: str,
) -> np.ndarray | None:
    """Each member's pacing horizon on the planned channel (None: paced evenly)."""
    from services.allocation.schedule import pacing_horizons_s

    c = trial.comm
    return (
        pacing_horizons_s(
            plan,
            times,
            window,
            bandwidth_hz=c.bandwidth_hz,
            noise_power_w=noise,
            p_max_w=c.power_max_w,
        )
        if plan is not None and pacing == "planned"
        else None
    )


def _planned_body(
    plan: list[np.ndarray] | None,
    times: np.ndarray,
    policy: str,
    pacing: str,
    fill: bool,
    search: str,
    margin: float | None,
    backoff_db: float = 0.0,
) -> dict[str, Any] | None:
    """The request's ``planned`` channel for MemCen's pre-flight deadline check."""
    return (
        {
            "times_s": times.tolist(),
            "gains": [g.tolist() for g in plan],
            "policy": policy,
            "pacing": pacing,
            "fill": fill,
            "search": search,
            "backoff_db": float(backoff_db),
            **({"margin": margin} if margin is not None else {}),
        }
        if plan is not None
        else None
    )


def _run_method(
    trial: Trial,
    name: str,
    solver: str,
    stats: np.ndarray,
    path_gain: np.ndarray,
    t_pilot: float,
    planned: dict[str, Any] | None,
    fast: _FastTimescale,
    details: list[dict[str, Any]] | None,
) -> MethodResult:
    """One method: its decision before the flight, then its uploads over the window."""
    from services.allocation.service import allocate

    need, window = fast.need, fast.window
    checked = planned is not None and solver in PLANNED_CHECK_SOLVERS and name != NO_PLAN
    req = allocation_request(
        trial,
        solver=solver,
        gains=stats,
        deadline_s=t_pilot + window,
        pilot_time_s=t_pilot,
        noise_power_w=fast.noise,
        planned=planned if checked else None,
    )
    dec = allocate(req, get_settings())
    prio = _drop_priority(trial, solver, path_gain)
    if checked:  # its deadline was checked on the planned channel: that set flies
        chosen = list(dec.diagnostics["planned_check"]["selected_on_statistics"])
        sel = list(dec.selected)
    else:
        sel = [u for u in dec.selected if u in set(dec.delivered)]
        chosen = list(sel)
    left, rate_sum = upload_window(
        trial,
        sel,
        fast.snapshot_gains,
        times=fast.times,
        window_s=window,
        need=need,
        priority=prio,
        noise_power_w=fast.noise,
        policy=fast.policy,
        horizons_s=fast.horizons,
    )
    complete = [u for u in sel if left[u] <= need[u] * 1e-5]
    r = MethodResult(
        name=name,
        solver=solver,
        selected=complete,
        sum_score=float(sum(trial.scores[u] for u in complete)),
        sum_qom=float(sum(trial.qoms[u] for u in complete)),
        sum_rate_bps=float(sum(need[u] for u in complete)) / window,
        feasible=len(complete) == len(dec.selected),
    )
    if details is not None:
        details.append(
            {
                "method": name,
                "slow_set": sel,
                "chosen_on_statistics": chosen,
                "complete": complete,
                "left_bits": {u: max(left[u], 0.0) for u in sel},
                "pilot_time_s": t_pilot,
                "window_s": window,
                "mean_sum_rate_bps": float(np.mean(rate_sum)) if rate_sum else 0.0,
            }
        )
    return r
