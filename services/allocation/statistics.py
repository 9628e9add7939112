"""Channel statistics for the slow time scale: what MemCen selects on before the flight.

Paper §V-D: the UAV set is chosen from channel *statistics* before take-off, and the powers
follow the instantaneous channel during the flight. On a dynamic channel (links that move in
and out of building shadow) the statistic matters: the gain at take-off says nothing about a
link blocked for the second half of the flight, and the mean gain, set by the unblocked
seconds, overstates what a blocked second carries. These functions turn a channel series into
the (K, K) effective gains of the allocation problem; the planned-channel check of
``services.allocation.schedule.deliverable_subset`` then catches what one number per link
still cannot see.
"""

from __future__ import annotations

import numpy as np

from services.allocation.problem import FloatArray

STATISTICS = ("rate", "mean")


def mean_path_gain(h_series: FloatArray) -> FloatArray:
    """Large-scale gain of each link averaged over the window, from channel vectors.

    The per-antenna power averaged over all snapshots: (S, K, N) complex → (K,).
    """
    return np.mean(np.abs(np.asarray(h_series)) ** 2, axis=(0, 2))


def rate_equivalent_path_gain(
    h_series: FloatArray, *, power_w: float, noise_power_w: float
) -> FloatArray:
    """Per-link gain whose rate equals the link's mean rate over the window.

    With 20-dB blockage the mean gain (:func:`mean_path_gain`) is set by the unblocked
    snapshots, yet a blocked second carries almost nothing: by Jensen, the rate of the mean
    gain overstates the mean rate, and a set chosen on it misses its deadline. The statistic
    here is g_eq with log2(1 + N g_eq p/σ²) = mean_t log2(1 + ‖h_k(t)‖² p/σ²) at the pilot
    power p = p̄ = min(P_max, P_sum/K) of eq. (pilot-overhead), interference left out (it
    depends on the other links' powers). Shapes: (S, K, N) complex → (K,).
    """
    hs = np.asarray(h_series)
    n = hs.shape[-1]
    snr = np.sum(np.abs(hs) ** 2, axis=2) * power_w / noise_power_w  # (S, K)
    mean_rate = np.mean(np.log2(1.0 + snr), axis=0)
    return np.expm1(mean_rate * np.log(2.0)) * noise_power_w / (n * power_w)


def statistical_gains(path_gain: FloatArray, n_antennas: int) -> FloatArray:
    """Expected MRC gains from large-scale fading only: (K,) → (K, K).

    E‖h_k‖² = N·g_k and E|h_kᴴh_j|²/‖h_k‖² ≈ g_j for independent Rayleigh vectors, so the
    effective gain matrix has N·g_k on its diagonal and g_j off it. With N = 256 antennas the
    fading hardens and these predict the per-snapshot rates closely.
    """
    g = np.asarray(path_gain, dtype=float)
    out = np.tile(g[None, :], (g.size, 1))
    np.fill_diagonal(out, n_antennas * g)
    return out


def series_path_gain(
    h_series: FloatArray,
    *,
    statistic: str,
    p_max_w: float,
    p_sum_w: float,
    noise_power_w: float,
) -> FloatArray:
    """One large-scale gain per link (K,) of a channel series (S, K, N) by ``statistic``.

    ``"rate"``: :func:`rate_equivalent_path_gain` at the pilot power min(P_max, P_sum/K);
    ``"mean"``: :func:`mean_path_gain`.
    """
    hs = np.asarray(h_series)
    if statistic == "rate":
        p_bar = min(p_max_w, p_sum_w / hs.shape[1])
        return rate_equivalent_path_gain(hs, power_w=p_bar, noise_power_w=noise_power_w)
    if statistic == "mean":
        return mean_path_gain(hs)
    raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")


__all__ = [
    "STATISTICS",
    "mean_path_gain",
    "rate_equivalent_path_gain",
    "series_path_gain",
    "statistical_gains",
]
