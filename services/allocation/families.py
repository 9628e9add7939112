"""Instance families of MemCen beyond the paper's Town04 draw, for benchmarks and training data.

All use the paper's radio (σ² = −70 dBm, B = 10 MHz, T = 600 s unless given, 1050 × 1.6 Mbit
payloads, 10 pilot frames, T_Pilot = 2.1 s given, MRC):

- geometry ``town04``: d ~ U[50, 250] m, Rayleigh, α = 3, h0 = −30 dB, N = 64 antennas (the
  paper's geometry with a smaller array, so interference matters);
- ``clustered``: UAVs in 5 tight clusters whose channels share a direction (strong
  intra-cluster interference after MRC);
- ``strong_one``: one link 20 dB stronger than the rest, the others far (150–400 m);
- budgets ``tight`` (P_sum = 0.05 W) and ``loose`` (P_sum = 3 W), P_max = 0.1 W, or any P_sum;
- weights η ``uniform`` (η, QoM ~ U[0, 1]) and ``skewed`` (η ~ Pareto(1.2), summing to one).

Why here and not in benchmarks/: the learned solvers train on a mixture of these families, and
product code may not import benchmarks. Pure synthetic draws; no simulator, no ground truth.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from services.allocation.channel import mrc_gains
from services.allocation.problem import Instance

NOISE_W = 1e-10
FRAME_BITS, FRAMES, PILOT_FRAMES = 1.6e6, 1050, 10


def _rayleigh(d: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    scale = np.sqrt(1e-3 * d**-3.0)
    cn = rng.standard_normal((d.size, n)) + 1j * rng.standard_normal((d.size, n))
    return scale[:, None] * cn / np.sqrt(2.0)


def channels_town04(k: int, rng: np.random.Generator, n: int = 64) -> np.ndarray:
    """Rayleigh channels at d ~ U[50, 250] m, shape (K, n)."""
    return _rayleigh(rng.uniform(50.0, 250.0, k), n, rng)


def channels_clustered(k: int, rng: np.random.Generator, n: int = 64) -> np.ndarray:
    """Five clusters sharing a channel direction each, shape (K, n)."""
    centre = rng.integers(0, 5, k)
    base = rng.standard_normal((5, n)) + 1j * rng.standard_normal((5, n))
    own = rng.standard_normal((k, n)) + 1j * rng.standard_normal((k, n))
    h = base[centre] + 0.5 * own
    h /= np.linalg.norm(h, axis=1, keepdims=True) / np.sqrt(n)
    d = rng.uniform(50.0, 250.0, k)
    return np.sqrt(1e-3 * d**-3.0)[:, None] * h


def channels_strong_one(k: int, rng: np.random.Generator, n: int = 64) -> np.ndarray:
    """One link 20 dB above a 50 m one, the rest at 150–400 m, shape (K, n)."""
    d = rng.uniform(150.0, 400.0, k)
    d[0] = 50.0 * 10 ** (-20 / 30)  # 20 dB above a 50 m link
    return _rayleigh(d, n, rng)


GEOMETRIES: dict[str, Callable[[int, np.random.Generator], np.ndarray]] = {
    "town04": channels_town04,
    "clustered": channels_clustered,
    "strong_one": channels_strong_one,
}
BUDGETS = {"tight": 0.05, "loose": 3.0}
FAMILIES = list(itertools.product(GEOMETRIES, BUDGETS, ("uniform", "skewed")))


def make_instance(
    geometry: str,
    budget: str | float,
    weights: str,
    k: int,
    rng: np.random.Generator,
    *,
    deadline_s: float = 600.0,
) -> Instance:
    """One instance of a family (module doc); ``budget`` is a name of BUDGETS or P_sum in W."""
    gains = mrc_gains(GEOMETRIES[geometry](k, rng))
    qom = rng.uniform(0, 1, k)
    if weights == "uniform":
        eta = rng.uniform(0, 1, k)
    else:
        eta = rng.pareto(1.2, k) + 1e-3
        eta /= eta.sum()
    p_sum = BUDGETS[budget] if isinstance(budget, str) else float(budget)
    return Instance(
        ids=tuple(f"uav-{i:05d}" for i in range(k)),
        qom=qom,
        eta=eta,
        payload_bits=np.full(k, FRAMES * FRAME_BITS),
        pilot_bits=np.full(k, PILOT_FRAMES * FRAME_BITS),
        gains=gains,
        bandwidth_hz=1e7,
        noise_power_w=NOISE_W,
        deadline_s=deadline_s,
        p_max_w=0.1,
        p_sum_w=p_sum,
        pilot_time_s=2.1,
    )
