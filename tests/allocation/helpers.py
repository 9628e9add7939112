"""Small random MemCen instances for the allocation tests (real Town04 physics, small K)."""

from __future__ import annotations

import numpy as np

from services.allocation.problem import Instance
from services.allocation.town04 import town04_instance


def small_instance(k: int, seed: int, **kw: object) -> Instance:
    return town04_instance(k, np.random.default_rng(seed), **kw)  # type: ignore[arg-type]


def tight_instance(k: int, seed: int) -> Instance:
    """A budget that binds (P_sum = 100 mW), so solvers must choose."""
    return town04_instance(k, np.random.default_rng(seed), p_sum_w=0.1, n_antennas=64)
