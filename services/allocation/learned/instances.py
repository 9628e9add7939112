"""Reproducible data sets of random Town04 instances for training and testing the learned solvers.

The distribution itself (paper §V: d ~ U[50, 250] m, h0 −30 dB, ω −20 dB, α 3, N 256 antennas,
MRC, σ² −70 dBm, B 10 MHz, T 600 s, P_sum 300 mW, P_max 100 mW, 1050 × 1.6 Mbit frames of which
10 are pilots, η and QoM ~ U[0, 1]) lives in ``services.allocation.town04`` and is shared with the
PSO tests and benchmarks; this module only fixes how seeds map to data sets, so that
``laqa train-l2m --seed S`` and the benchmarks draw exactly the same instances every run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.allocation.problem import Instance
from services.allocation.town04 import town04_instance


def random_instance(rng: np.random.Generator, k: int, **town04: Any) -> Instance:
    """One Town04 instance with K UAVs; keyword arguments go to ``town04_instance``."""
    return town04_instance(k, rng, **town04)


def random_instances(seed: int, k: int, n: int, **town04: Any) -> list[Instance]:
    """``n`` independent instances with K UAVs from one seed.

    Seeds are mixed with K, so the K = 10 training set of seed 0 and the K = 20 test set of seed
    0 share no random stream.
    """
    rng = np.random.default_rng([int(seed), int(k), 0x1A0A])
    return [town04_instance(k, rng, **town04) for _ in range(n)]


TRAIN_GEOMETRIES = ("town04", "clustered")
"""Geometries of the set-L2M training mixture; ``strong_one`` and the paper's N = 256 Town04
are held out (benchmarks/l2m_families.py tests on them)."""
TRAIN_DEADLINE_S = (100.0, 600.0)
TRAIN_P_SUM_W = (0.02, 5.0)


def mixture_instances(seed: int, ks: tuple[int, ...], n_per_k: int) -> list[Instance]:
    """A training mixture: for each K, ``n_per_k`` instances of random families.

    Each instance draws its geometry from TRAIN_GEOMETRIES, P_sum log-uniformly from
    TRAIN_P_SUM_W, the deadline uniformly from TRAIN_DEADLINE_S and the weight law (uniform or
    skewed) at random, so one network sees many budgets, SINR regimes and sizes.
    """
    from services.allocation.families import make_instance

    out = []
    for k in ks:
        rng = np.random.default_rng([int(seed), int(k), 0x5E7])
        for _ in range(n_per_k):
            geometry = TRAIN_GEOMETRIES[int(rng.integers(len(TRAIN_GEOMETRIES)))]
            p_sum = float(np.exp(rng.uniform(*np.log(TRAIN_P_SUM_W))))
            weights = ("uniform", "skewed")[int(rng.integers(2))]
            deadline = float(rng.uniform(*TRAIN_DEADLINE_S))
            out.append(make_instance(geometry, p_sum, weights, k, rng, deadline_s=deadline))
    return out
