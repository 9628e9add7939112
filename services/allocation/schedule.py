"""The fast time scale over an upload window, and a selection check on a planned channel.

MemCen runs at two time scales (paper §V-D): the set is chosen before the flight from channel
statistics, and during the flight the powers follow each channel-state update with the set
fixed. This module holds the fast-timescale rule as plain array code, so the same rule can
replay an upload window on the *realised* per-second channel (what a benchmark measures) or on
the channel the planned trajectories *predict* (what the server knows before take-off), and
:func:`deliverable_subset` uses the latter to keep only a set that finishes by the deadline.

The rule at each snapshot t (window end W): members that have finished stop; the others get
the minimal powers meeting SINR 2^λ − 1 with λ = remaining bits / ((W − t) B), so a UAV that
fell behind during a blockage catches up later; members this snapshot cannot serve even alone
pause, then the lowest-priority ones until the rest fits P_max and P_sum; ``policy="eager"``
then spends the leftover budget with one common factor (every SINR rises, uploads run ahead
while the link is good). It is the rule of ``/allocate/power`` (mode ``min``) followed by that
scaling, without a request per snapshot.

Pacing. The flat rule spreads what is left evenly over the time that is left, which suits a
link whose quality holds. A planned trajectory says more: a link that will be blocked for the
last minute must upload its share before it. :func:`pacing_horizons_s` turns the predicted
channel into each member's *horizon*, the seconds of link as good as the present one that the
rest of the window holds (Σ_τ≥t c_k(τ) Δτ / c_k(t), c_k the predicted rate alone at P_max), and
the replay then asks for remaining bits / horizon instead of remaining / (W − t): more while the
link is better than what lies ahead, less while it is worse.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from services.allocation.feasibility import min_power_dropping
from services.allocation.problem import FloatArray, Instance
from services.errors import InvalidInput

POLICIES = ("eager", "jit")
PACINGS = ("planned", "flat")
"""How a member's rate target spreads what is left: by the predicted channel, or evenly."""
DONE_RTOL = 1e-5
"""An upload counts as finished when less than this share of its bits is missing."""


def spend_budget(power_w: FloatArray, p_max_w: float, p_sum_w: float) -> FloatArray:
    """Scale powers up by one common factor until P_sum or some P_max binds.

    A common factor raises every active SINR (H p c / (Σ I p c + σ²) grows with c), so every
    member still meets its just-in-time rate and uploads ahead of it while the link is good.
    """
    p = np.asarray(power_w, dtype=float)
    if p.max(initial=0.0) <= 0:
        return p
    c = min(p_sum_w / p.sum(), p_max_w / p.max())
    return p * max(c, 1.0)


def rates_bps(
    gains: FloatArray, power_w: FloatArray, bandwidth_hz: float, noise_power_w: float
) -> FloatArray:
    """Per-UAV Shannon rates B log2(1 + SINR) of effective gains (K, K) at powers (K,)."""
    h = np.diag(gains)
    interference = gains @ power_w - h * power_w
    return bandwidth_hz * np.log2(1.0 + h * power_w / (interference + noise_power_w))


def pacing_horizons_s(
    forecast_series: Sequence[FloatArray],
    times_s: FloatArray,
    window_s: float,
    *,
    bandwidth_hz: float,
    noise_power_w: float,
    p_max_w: float,
) -> FloatArray:
    """Per snapshot and UAV (S, K), the seconds of present-quality link left in the window.

    ``forecast_series`` holds the predicted (K, K) effective gains per snapshot (the planned
    channel); only their diagonals matter: c_k(t) = B log2(1 + H_k(t) P_max / σ²) is what the
    link could carry alone. The horizon at t is Σ_τ≥t c_k(τ) Δτ / c_k(t), at least the snapshot's
    own span: equal to W − t on a steady link, shorter before a blockage, longer during one.
    """
    times = np.asarray(times_s, dtype=float)
    h = np.array([np.diag(np.asarray(g, dtype=float)) for g in forecast_series])
    cap = bandwidth_hz * np.log2(1.0 + h * p_max_w / noise_power_w)
    ends = np.minimum(np.append(times[1:], window_s), window_s)
    spans = np.clip(ends - times, 0.0, None)
    ahead = np.cumsum((cap * spans[:, None])[::-1], axis=0)[::-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        horizon = np.where(cap > 0, ahead / cap, np.inf)
    return np.maximum(horizon, spans[:, None])


def horizon_at(horizons_s: FloatArray, times_s: FloatArray, at_s: float) -> FloatArray:
    """The pacing horizons (K,) at time ``at_s`` of the window, from :func:`pacing_horizons_s`.

    Within a snapshot the link is the snapshot's, so the horizon shrinks one second a second;
    before the first snapshot the first one's holds. Never below a millisecond.
    """
    times = np.asarray(times_s, dtype=float)
    s = max(int(np.searchsorted(times, at_s, side="right")) - 1, 0)
    into = max(float(at_s) - float(times[s]), 0.0)
    return np.maximum(np.asarray(horizons_s, dtype=float)[s] - into, 1e-3)


def paced(instance: Instance, horizons_s: dict[int, float]) -> Instance:
    """The instance whose rate targets are paced: remaining bits / horizon for the given UAVs.

    Its payloads grow or shrink so that λ_k = (S_k − S̃_k) / (horizon_k B) while the window
    (and so every other quantity) stays the request's, and every feasibility test, power rule
    and ``feasible`` flag then reads the paced targets. ``horizons_s`` maps instance indices.
    """
    if not horizons_s:
        return instance
    scale = np.ones(instance.k)
    for i, h in horizons_s.items():
        scale[i] = instance.remaining_time_s / float(h)
    need = instance.payload_bits - instance.pilot_bits
    with np.errstate(over="ignore"):
        payload = instance.pilot_bits + need * scale
    if not np.all(np.isfinite(payload)):
        raise InvalidInput(
            "horizon_s: too short for what is left of the payload (the rate overflows)",
            details={"field": "horizon_s"},
        )
    return replace(instance, payload_bits=payload)


def snapshot_powers(
    gains: FloatArray,
    left_bits: FloatArray,
    remaining_s: float | FloatArray,
    active: FloatArray,
    priority: FloatArray,
    *,
    bandwidth_hz: float,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
    policy: str = "eager",
) -> FloatArray:
    """Powers (K,) of one fast-timescale step: finish ``left_bits`` in ``remaining_s``.

    ``active`` (K,) bool are the members still uploading; ``priority`` (K,) orders who pauses
    first when the snapshot cannot carry them all (lowest first, after the hopeless ones).
    ``remaining_s`` is the time left, or per member (K,) its pacing horizon.
    """
    keep = np.asarray(active, dtype=bool)
    if not keep.any():
        return np.zeros(len(left_bits))
    lam = np.where(keep, np.maximum(left_bits, 0.0), 0.0) / (
        np.asarray(remaining_s, dtype=float) * bandwidth_hz
    )
    with np.errstate(over="ignore"):
        gamma = np.expm1(lam * np.log(2.0))
    p, _ = min_power_dropping(
        gains,
        gamma,
        keep,
        np.asarray(priority, dtype=float),
        noise_power_w=noise_power_w,
        p_max_w=p_max_w,
        p_sum_w=p_sum_w,
    )
    if policy == "eager":
        p = spend_budget(p, p_max_w, p_sum_w)
    return p


def replay_window(
    gains_series: Sequence[FloatArray],
    times_s: FloatArray,
    window_s: float,
    selected: FloatArray,
    need_bits: FloatArray,
    priority: FloatArray,
    *,
    bandwidth_hz: float,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
    policy: str = "eager",
    horizons_s: FloatArray | None = None,
) -> tuple[FloatArray, list[float]]:
    """Run the fast timescale over one window: bits still missing (K,), sum rate per step.

    ``gains_series`` holds one (K, K) effective-gain matrix per snapshot, snapshot s holding
    from ``times_s[s]`` to the next (the last to ``window_s``); ``selected`` (K,) bool is the
    fixed set. Bits integrate each snapshot's rate over its span. ``horizons_s`` (S, K), from
    :func:`pacing_horizons_s`, paces each member by the planned channel; None paces evenly.
    """
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    need = np.asarray(need_bits, dtype=float)
    left = need.copy()
    sel = np.asarray(selected, dtype=bool)
    prio = np.asarray(priority, dtype=float)
    sums: list[float] = []
    if not sel.any():
        return left, sums
    times = np.asarray(times_s, dtype=float)
    ends = np.append(times[1:], window_s)
    for s, t_now in enumerate(times):
        dt = float(min(ends[s], window_s) - t_now)
        active = sel & (left > need * 1e-6)
        if dt <= 0 or not active.any():
            continue
        g = np.asarray(gains_series[s], dtype=float)
        p = snapshot_powers(
            g,
            left,
            float(window_s - t_now) if horizons_s is None else np.asarray(horizons_s)[s],
            active,
            prio,
            bandwidth_hz=bandwidth_hz,
            noise_power_w=noise_power_w,
            p_max_w=p_max_w,
            p_sum_w=p_sum_w,
            policy=policy,
        )
        rate = rates_bps(g, p, bandwidth_hz, noise_power_w)
        left = np.where(active, left - rate * dt, left)
        sums.append(float(rate.sum()))
    return left, sums


def finished(left_bits: FloatArray, need_bits: FloatArray) -> FloatArray:
    """Boolean (K,): uploads with less than :data:`DONE_RTOL` of their bits missing."""
    return np.asarray(left_bits) <= np.asarray(need_bits) * DONE_RTOL


def _replayer(
    gains_series: Sequence[FloatArray],
    times_s: FloatArray,
    window_s: float,
    need_bits: FloatArray,
    priority: FloatArray,
    policy: str,
    radio: dict[str, float],
    horizons_s: FloatArray | None,
) -> Callable[[FloatArray], FloatArray]:
    """``mask → bits still missing`` over one window: the replay both set searches repeat."""

    def left_of(mask: FloatArray) -> FloatArray:
        left, _ = replay_window(
            gains_series,
            times_s,
            window_s,
            mask,
            need_bits,
            priority,
            policy=policy,
            horizons_s=horizons_s,
            **radio,
        )
        return left

    return left_of


def deliverable_subset(
    gains_series: Sequence[FloatArray],
    times_s: FloatArray,
    window_s: float,
    selected: FloatArray,
    need_bits: FloatArray,
    value: FloatArray,
    priority: FloatArray,
    *,
    bandwidth_hz: float,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
    policy: str = "eager",
    margin: float = 0.05,
    horizons_s: FloatArray | None = None,
) -> FloatArray:
    """A set (K,) bool close to ``selected`` whose every upload finishes on this channel.

    Meant for the planned channel (distance and blockage along the planned trajectories,
    fading at its mean): one statistic per link cannot tell a link blocked for the second half
    of the flight from a steady one, and an upload that misses the deadline only takes power
    from the others. Payloads are padded by ``margin`` for the fading the prediction leaves
    out. While some member would not finish, drop the member whose removal keeps the most
    ``value`` of finished uploads; on a tie the least valuable member goes (a zero-value upload
    that only takes power first, not the valuable late one whose removal merely hides its
    missing bits), then the one leaving the fewest missing bits. Then add each left-out UAV
    with positive value, best first, if everyone still finishes. ``horizons_s``: as in
    :func:`replay_window`.
    """
    val = np.asarray(value, dtype=float)
    padded = np.asarray(need_bits, dtype=float) * (1.0 + margin)
    radio = {
        "bandwidth_hz": bandwidth_hz,
        "noise_power_w": noise_power_w,
        "p_max_w": p_max_w,
        "p_sum_w": p_sum_w,
    }
    left_of = _replayer(
        gains_series, times_s, window_s, padded, priority, policy, radio, horizons_s
    )

    def replay(mask: FloatArray) -> tuple[float, float, FloatArray]:
        left = left_of(mask)
        late = mask & ~finished(left, padded)
        missing = float(np.sum(np.maximum(left[late], 0.0) / padded[late]))
        return float(val[mask & ~late].sum()), missing, late

    members = np.asarray(selected, dtype=bool).copy()
    _, _, late = replay(members)
    while late.any():
        best: tuple[tuple[float, float, float], FloatArray, int] | None = None
        for i in np.flatnonzero(members):
            trial = members.copy()
            trial[i] = False
            done, missing, lt = replay(trial)
            key = (done, -float(val[i]), -missing)
            if best is None or key > best[0]:
                best = (key, lt, int(i))
        assert best is not None  # members is non-empty while some member is late
        members[best[2]] = False
        late = best[1]
    best_first = [int(i) for i in np.argsort(-val, kind="stable") if val[i] > 0]
    return fill_deliverable(
        gains_series,
        times_s,
        window_s,
        members,
        need_bits,
        best_first,
        priority,
        policy=policy,
        margin=margin,
        horizons_s=horizons_s,
        **radio,
    )


def fill_deliverable(
    gains_series: Sequence[FloatArray],
    times_s: FloatArray,
    window_s: float,
    selected: FloatArray,
    need_bits: FloatArray,
    order: Sequence[int],
    priority: FloatArray,
    *,
    bandwidth_hz: float,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
    policy: str = "eager",
    margin: float = 0.05,
    horizons_s: FloatArray | None = None,
) -> FloatArray:
    """``selected`` (K,) bool plus each UAV of ``order`` whose addition lets everyone finish.

    For the capacity a deliverable set leaves: an upload the objective values at zero adds
    nothing to it, yet more memory can only help the questions (an exam samples a few pilot
    frames and can miss what a UAV holds). Taken one at a time in ``order``, each kept only if
    every member, old and new, still finishes with payloads padded by ``margin``; with
    ``priority`` zero for them they are also the first to pause when a snapshot cannot carry
    the set.
    """
    padded = np.asarray(need_bits, dtype=float) * (1.0 + margin)
    radio = {
        "bandwidth_hz": bandwidth_hz,
        "noise_power_w": noise_power_w,
        "p_max_w": p_max_w,
        "p_sum_w": p_sum_w,
    }
    left_of = _replayer(
        gains_series, times_s, window_s, padded, priority, policy, radio, horizons_s
    )
    members = np.asarray(selected, dtype=bool).copy()
    for i in order:
        if members[i]:
            continue
        trial = members.copy()
        trial[i] = True
        if finished(left_of(trial), padded)[trial].all():
            members = trial
    return members


def best_deliverable_subset(
    gains_series: Sequence[FloatArray],
    times_s: FloatArray,
    window_s: float,
    need_bits: FloatArray,
    value: FloatArray,
    priority: FloatArray,
    *,
    bandwidth_hz: float,
    noise_power_w: float,
    p_max_w: float,
    p_sum_w: float,
    policy: str = "eager",
    margin: float = 0.05,
    horizons_s: FloatArray | None = None,
    incumbent: FloatArray | None = None,
    max_candidates: int = 14,
    max_replays: int = 4096,
) -> FloatArray | None:
    """The most valuable set (K,) bool whose every upload finishes on this channel.

    Exact over the UAVs with positive ``value`` (a zero-value upload only takes power): sets
    grow one member at a time from deliverable ones only, since adding a member never helps
    the others finish (more interference, less of P_sum). Among sets of equal value the one
    with fewer members, then fewer bits, wins: it leaves the most room for the fading the
    prediction leaves out. ``incumbent`` (e.g. :func:`deliverable_subset`'s answer) is kept
    unless a set of strictly higher value exists. Returns None when more than
    ``max_candidates`` UAVs have value or the search would replay the window more than
    ``max_replays`` times (a channel where most sets fit; use the repair then). When every UAV
    with value fits at once, that set is the answer after one replay.
    """
    val = np.asarray(value, dtype=float)
    padded = np.asarray(need_bits, dtype=float) * (1.0 + margin)
    cand = [int(i) for i in np.argsort(-val, kind="stable") if val[i] > 0]
    if len(cand) > max_candidates:
        return None
    k = len(val)
    replays = [0]
    radio = {
        "bandwidth_hz": bandwidth_hz,
        "noise_power_w": noise_power_w,
        "p_max_w": p_max_w,
        "p_sum_w": p_sum_w,
    }
    left_of = _replayer(
        gains_series, times_s, window_s, padded, priority, policy, radio, horizons_s
    )

    def fits(members: tuple[int, ...]) -> bool:
        replays[0] += 1
        mask = np.zeros(k, dtype=bool)
        mask[list(members)] = True
        return bool(finished(left_of(mask), padded)[mask].all())

    def key(members: tuple[int, ...]) -> tuple[float, int, float]:
        return (float(val[list(members)].sum()), -len(members), -float(padded[list(members)].sum()))

    best: tuple[int, ...] = ()
    if cand and fits(tuple(cand)):  # everyone with value fits: nothing is worth more
        best = tuple(cand)
        level: list[tuple[int, ...]] = []
    else:
        level = [(i,) for i in range(len(cand)) if fits((cand[i],))]
    while level:
        for pos in level:
            members = tuple(cand[i] for i in pos)
            if key(members) > key(best):
                best = members
        nxt = []
        for pos in level:
            for j in range(pos[-1] + 1, len(cand)):
                grown = (*pos, j)
                if replays[0] >= max_replays:
                    return None
                if fits(tuple(cand[i] for i in grown)):
                    nxt.append(grown)
        level = nxt
    out = np.zeros(k, dtype=bool)
    out[list(best)] = True
    if incumbent is not None:
        inc = np.asarray(incumbent, dtype=bool)
        if float(val[inc].sum()) >= float(val[out].sum()) - 1e-12:
            return inc.copy()
    return out


__all__ = [
    "best_deliverable_subset",
    "deliverable_subset",
    "fill_deliverable",
    "finished",
    "horizon_at",
    "paced",
    "pacing_horizons_s",
    "rates_bps",
    "replay_window",
    "snapshot_powers",
    "spend_budget",
]
