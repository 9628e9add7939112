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
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from services.allocation.feasibility import min_power_dropping
from services.allocation.problem import FloatArray

POLICIES = ("eager", "jit")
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


def snapshot_powers(
    gains: FloatArray,
    left_bits: FloatArray,
    remaining_s: float,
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
    """
    keep = np.asarray(active, dtype=bool)
    if not keep.any():
        return np.zeros(len(left_bits))
    lam = np.where(keep, np.maximum(left_bits, 0.0), 0.0) / (remaining_s * bandwidth_hz)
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
) -> tuple[FloatArray, list[float]]:
    """Run the fast timescale over one window: bits still missing (K,), sum rate per step.

    ``gains_series`` holds one (K, K) effective-gain matrix per snapshot, snapshot s holding
    from ``times_s[s]`` to the next (the last to ``window_s``); ``selected`` (K,) bool is the
    fixed set. Bits integrate each snapshot's rate over its span.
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
            float(window_s - t_now),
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
) -> Callable[[FloatArray], FloatArray]:
    """``mask → bits still missing`` over one window: the replay both set searches repeat."""

    def left_of(mask: FloatArray) -> FloatArray:
        left, _ = replay_window(
            gains_series, times_s, window_s, mask, need_bits, priority, policy=policy, **radio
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
    with positive value, best first, if everyone still finishes.
    """
    val = np.asarray(value, dtype=float)
    padded = np.asarray(need_bits, dtype=float) * (1.0 + margin)
    radio = {
        "bandwidth_hz": bandwidth_hz,
        "noise_power_w": noise_power_w,
        "p_max_w": p_max_w,
        "p_sum_w": p_sum_w,
    }
    left_of = _replayer(gains_series, times_s, window_s, padded, priority, policy, radio)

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
    for i in np.argsort(-val, kind="stable"):
        if members[i] or val[i] <= 0:
            continue
        trial = members.copy()
        trial[i] = True
        if not replay(trial)[2].any():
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
    left_of = _replayer(gains_series, times_s, window_s, padded, priority, policy, radio)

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
    "finished",
    "rates_bps",
    "replay_window",
    "snapshot_powers",
    "spend_budget",
]
