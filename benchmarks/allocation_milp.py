"""Is auto's gap a loose bound or a poor solution? Both against MemCen's exact MILP.

At fixed SINR targets MemCen is a mixed-integer *linear* program: with p = P_max u and x ∈ {0,1}ᴷ,
maximise w·x s.t. u ≤ x, Σu ≤ P_sum/P_max and, per UAV k (rows divided by γ_k σ²),
(P_max/p⁰_k) u_k − Σ_j (I_kj P_max/σ²) u_j ≥ 1 − M_k (1 − x_k), where M_k − 1 bounds the
interference any feasible u can put on k (so the row is void when k is not selected). HiGHS
(scipy.optimize.milp) solves it; its primal set is re-checked with the exact test, and its dual
bound (up to HiGHS's tolerances) says how far auto's own bound and objective are from the optimum.

Run: ``python -m benchmarks.allocation_milp [--ks 30,100] [--seed 4242] [--time-limit 60]``.
Writes benchmarks/results/allocation_milp.md.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from benchmarks.allocation_scaling import FAMILIES, make_instance
from services.allocation.feasibility import min_power, single_feasible
from services.allocation.problem import Instance
from services.allocation.solvers import run

RESULTS = Path(__file__).resolve().parent / "results"


def milp(inst: Instance, time_limit_s: float) -> tuple[float, float, np.ndarray, str]:
    """(primal value checked by the exact test, HiGHS dual bound, mask, status)."""
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint
    from scipy.optimize import milp as scipy_milp

    w_all = inst.weights
    cand = np.flatnonzero(single_feasible(inst) & (w_all > 0))
    n = cand.size
    if n == 0:
        return 0.0, 0.0, np.zeros(inst.k, bool), "empty"
    w = w_all[cand]
    sig, pmax = inst.noise_power_w, inst.p_max_w
    p0 = inst.gamma[cand] * sig / inst.direct_gain[cand]
    f = inst.gains[np.ix_(cand, cand)].copy()
    np.fill_diagonal(f, 0.0)
    b = f * pmax / sig
    cap = inst.p_sum_w / pmax
    big_m = 1.0 + np.minimum(b.sum(axis=1), min(cap, n) * b.max(axis=1))
    # variables [u (n), x (n)]
    sinr = sp.hstack([sp.diags(pmax / p0) - sp.csr_matrix(b), sp.diags(-big_m)])
    link = sp.hstack([sp.identity(n), -sp.identity(n)])
    total = sp.hstack([sp.csr_matrix(np.ones((1, n))), sp.csr_matrix((1, n))])
    cons = [
        LinearConstraint(sinr.tocsr(), 1.0 - big_m, np.inf),
        LinearConstraint(link.tocsr(), -np.inf, 0.0),
        LinearConstraint(total.tocsr(), -np.inf, cap),
    ]
    c = np.concatenate([np.zeros(n), -w])
    res = scipy_milp(
        c,
        constraints=cons,
        integrality=np.concatenate([np.zeros(n), np.ones(n)]),
        bounds=Bounds(0.0, 1.0),
        options={"time_limit": time_limit_s, "mip_rel_gap": 1e-6, "disp": False},
    )
    dual = -float(getattr(res, "mip_dual_bound", np.nan))
    if res.x is None:
        return 0.0, dual, np.zeros(inst.k, bool), str(res.message)
    mask = np.zeros(inst.k, bool)
    mask[cand[res.x[n:] > 0.5]] = True
    value = float(w_all[mask].sum()) if min_power(inst, mask) is not None else -1.0
    return value, dual, mask, "optimal" if res.status == 0 else "time_limit"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="30,100")
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--auto-time", type=float, default=1.0)
    args = ap.parse_args()
    load0 = os.getloadavg()
    lines = [
        "| K | family | auto | auto gap | auto bound / MILP dual | auto / MILP best "
        "| MILP status |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in [int(v) for v in args.ks.split(",")]:
        for fam in FAMILIES:
            rng = np.random.default_rng([args.seed, k, FAMILIES.index(fam)])
            inst = make_instance(*fam, k, rng)
            d = run(inst, "auto", {"time_limit_s": args.auto_time})
            cert = d.diagnostics["certificate"]
            t0 = time.perf_counter()
            val, dual, _, status = milp(inst, args.time_limit)
            t = time.perf_counter() - t0
            best = max(val, d.objective)
            row = (
                f"| {k} | {'/'.join(fam)} | {d.objective:.4g} | {cert['gap']:.4f} | "
                f"{cert['upper_bound'] / dual:.4f} | {d.objective / best:.4f} | "
                f"{status} ({t:.0f} s, MILP set {'ok' if val >= 0 else 'FAILS exact test'}) |"
            )
            lines.append(row)
            print(row, flush=True)
    lines.append(
        f"\nseed {args.seed}; load average before {load0[0]:.1f}, after {os.getloadavg()[0]:.1f}. "
        "auto bound / MILP dual > 1: the certificate's looseness; auto / MILP best < 1: what the "
        "search leaves (MILP best = the better of the MILP's exact-checked set and auto's)."
    )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "allocation_milp.md").write_text("# auto vs the exact MILP\n\n" + "\n".join(lines))
    print("\n".join(lines[-1:]))


if __name__ == "__main__":
    main()
