"""Random MemCen instances with the paper's Town04 parameters (§V), for tests, benchmarks and
training data of the learned solvers.

d_k ~ U[50, 250] m, h0 = −30 dB, ω = −20 dB, α = 3, N = 256 antennas, σ² = −70 dBm,
B = 10 MHz, T = 600 s, P_sum = 300 mW, P_max = 100 mW, 1050 frames × 1.6 Mbit per UAV,
10 pilot frames; η_k and QoM_k ~ U[0, 1] ("uniform") or QoM_k on the grid k/10 with η_k = 1
("grid", like GAE scores of 10-question exams).
"""

from __future__ import annotations

import numpy as np

from services.allocation.channel import effective_gains, rayleigh_channels
from services.allocation.problem import Instance

FRAME_BITS = 1.6e6
FRAMES = 1050
PILOT_FRAMES = 10
NOISE_POWER_W = 10 ** (-70 / 10) * 1e-3


def town04_instance(
    k: int,
    rng: np.random.Generator,
    *,
    n_antennas: int = 256,
    receiver: str = "mrc",
    qom: str = "uniform",
    p_sum_w: float = 0.3,
    p_max_w: float = 0.1,
    noise_power_w: float = NOISE_POWER_W,
    bandwidth_hz: float = 1e7,
    deadline_s: float = 600.0,
) -> Instance:
    """One random instance; `qom` is "uniform" or "grid" (see module doc)."""
    d = rng.uniform(50.0, 250.0, k)
    h = rayleigh_channels(d, n_antennas, rng)
    gains = effective_gains(h, receiver, noise_power_w)
    if qom == "uniform":
        q, eta = rng.uniform(0, 1, k), rng.uniform(0, 1, k)
    elif qom == "grid":
        q, eta = rng.integers(0, 11, k) / 10.0, np.ones(k)
    else:
        raise ValueError(f"qom must be 'uniform' or 'grid', got {qom!r}")
    return Instance(
        ids=tuple(f"uav-{i:02d}" for i in range(k)),
        qom=q,
        eta=eta,
        payload_bits=np.full(k, FRAMES * FRAME_BITS),
        pilot_bits=np.full(k, PILOT_FRAMES * FRAME_BITS),
        gains=gains,
        bandwidth_hz=bandwidth_hz,
        noise_power_w=noise_power_w,
        deadline_s=deadline_s,
        p_max_w=p_max_w,
        p_sum_w=p_sum_w,
        coverage_m2=rng.uniform(1e4, 1e5, k),
        similarity=rng.uniform(0, 1, k),
        gae_score=q * 10.0,
    )
