"""GAE overhead accounting (§III-B): call counts, latencies, and the T_Comp model.

``N_LLM = K + Σ Z_kl`` and ``N_ret = Σ Z_kl`` (eq. gae-call-count);
``T_Comp ≈ T_cap + ⌈K / N_inf⌉ T_gen + ⌈Σ Z_kl / N_inf⌉ T_0`` (eq. gae-computation), where
``T_gen`` is the mean latency of one exam-generation call and ``T_0`` that of one
retrieval-and-answering round, both measured in the same exam. The report keeps the measured
wall time next to the model so the gap is visible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Overheads:
    k: int
    n_llm: int
    n_ret: int
    n_inf: int
    t_cap_s: float
    t_gen_s: float
    t0_s: float
    t_comp_model_s: float
    t_comp_measured_s: float
    pilot_bits: int
    invalid_runs: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def modelled_t_comp_s(
    *, k: int, n_ret: int, n_inf: int, t_cap_s: float, t_gen_s: float, t0_s: float
) -> float:
    """eq. gae-computation."""
    n_inf = max(1, int(n_inf))
    return t_cap_s + math.ceil(k / n_inf) * t_gen_s + math.ceil(n_ret / n_inf) * t0_s


def account(
    *,
    rounds_per_question: Sequence[int],
    gen_latencies_s: Sequence[float],
    answer_latencies_s: Sequence[float],
    k: int,
    n_inf: int,
    t_cap_s: float,
    t_comp_measured_s: float,
    pilot_bits: int = 0,
    invalid_runs: int = 0,
) -> Overheads:
    """Overheads of one exam from what was measured while running it."""
    n_ret = int(sum(rounds_per_question))
    t_gen_s = float(np.mean(gen_latencies_s)) if len(gen_latencies_s) else 0.0
    t0_s = float(sum(answer_latencies_s)) / n_ret if n_ret else 0.0
    return Overheads(
        k=k,
        n_llm=k + n_ret,
        n_ret=n_ret,
        n_inf=n_inf,
        t_cap_s=t_cap_s,
        t_gen_s=t_gen_s,
        t0_s=t0_s,
        t_comp_model_s=modelled_t_comp_s(
            k=k, n_ret=n_ret, n_inf=n_inf, t_cap_s=t_cap_s, t_gen_s=t_gen_s, t0_s=t0_s
        ),
        t_comp_measured_s=t_comp_measured_s,
        pilot_bits=pilot_bits,
        invalid_runs=invalid_runs,
    )


def pilot_upload_time_s(
    pilot_bits: np.ndarray,
    gain: np.ndarray,
    interference: np.ndarray,
    *,
    power_w: float,
    noise_power_w: float,
    bandwidth_hz: float,
) -> float:
    """T_Pilot (eq. pilot-overhead) under an equal-power pilot uplink ``p̄ = power_w``.

    Parameters
    ----------
    pilot_bits : (K,) S̃_k.
    gain : (K,) H_k.
    interference : (K, K) I_kj (diagonal ignored).
    """
    s = np.asarray(pilot_bits, dtype=np.float64)
    h = np.asarray(gain, dtype=np.float64)
    i_kj = np.array(interference, dtype=np.float64)
    np.fill_diagonal(i_kj, 0.0)
    sinr = h * power_w / (i_kj.sum(axis=1) * power_w + noise_power_w)
    rate_bps = bandwidth_hz * np.log2(1.0 + sinr)
    return float(np.max(s / rate_bps)) if len(s) else 0.0
