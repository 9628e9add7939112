"""An upper bound on MemCen's optimum that sees the SINR coupling (``coupling_bound``).

For a feasible set S with minimal powers p (``feasibility.py``), every member k has
p_k = p⁰_k + Σ_j M_kj p_j (M = D F, p⁰ = d σ²), so r_kj = M_kj p_j / p_k sums over j to
R_k = 1 − p⁰_k / p_k ≤ 1 − p⁰_k / P_max. Two consequences, each a quadratic in the indicator x:

1. AM–GM on r_kj r_jk = M_kj M_jk: G_kj = √(M_kj M_jk) ≤ (r_kj + r_jk)/2, so
   x'Gx ≤ Σ_k R_k ≤ Σ_k x_k (1 − p⁰_k / P_max)  (at most ~1/(γ·a) UAVs share a direction);
2. Cauchy–Schwarz on p_k = p⁰_k / (1 − R_k):
   Σ p_k ≥ (Σ √p⁰_k)² / (|S| − Σ R_k) ≥ (√p⁰·x)² / (Σx − x'Gx), and Σ p_k ≤ P_sum
   (every order of interference, where a second-order power bound sees only the first);
3. AM–GM weighted by √p⁰ and 1/(1 − R) ≥ 1 + R: Σ p_k ≥ p⁰·x + Σ_k p⁰_k R_k ≥ p⁰·x + x'G̃x,
   G̃ = diag(√p⁰) G diag(√p⁰) (the second-order bound, symmetric and with the same floor).

With x_k² = x_k and any s ≥ −λ_min(G), x'Gx ≥ ‖U'x‖² − s Σx for every U with UU' ≼ G + sI
(Nyström's approximation A V (V'AV)⁻¹ V'A ≼ A for any V, taken on a randomised top subspace),
so relaxing x to [0, 1]ᴷ leaves a convex second-order cone program (Clarabel): its optimum, or
its dual value, bounds every feasible set's Σ η·QoM from above.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from services.allocation.problem import POWER_RTOL, FloatArray, Instance

COUPLING_MAX_K = 2000
"""Above this many candidates the relaxation covers only this many (its dense factorisation is
O(K³)) and the rest enter by knapsack (`split_relaxation`)."""
SPLIT_LEVELS = 3
"""Dyadic refinements of the budget split past `COUPLING_MAX_K` (2³ cells, 8 cone solves)."""
RANK = 24
"""Columns of the Nyström factor U (the clusters of shared directions it resolves)."""
SAFETY = 1e-6
"""Relative margin on the solver's value (its tolerances are ~1e-8)."""


def coupling_matrix(instance: Instance, cand: FloatArray) -> tuple[FloatArray, FloatArray]:
    """G (m, m) = √(M_kj M_jk) on the candidates, and p⁰ (m,) (M = D F, zero diagonal)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        d = instance.gamma[cand] / instance.direct_gain[cand]
    f = instance.gains[np.ix_(cand, cand)].copy()
    np.fill_diagonal(f, 0.0)
    m = d[:, None] * f
    return np.sqrt(m * m.T), d * instance.noise_power_w


def psd_floor(g: FloatArray, rank: int, seed: int = 0) -> tuple[FloatArray, float]:
    """(U, s) with UU' ≼ G + sI ≽ 0: s from a Lanczos estimate of λ_min(G) with a margin,
    certified by a Cholesky factorisation of G + sI (raised until it succeeds), and U the
    Nyström factor of A = G + sI on a randomised range of A (valid for any range)."""
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    n = g.shape[0]
    scale = float(np.abs(g).max()) if n else 0.0
    if n == 0 or scale == 0.0:
        return np.zeros((n, 0)), 0.0
    try:
        lam = float(eigsh(g, k=1, which="SA", tol=1e-2, maxiter=60, return_eigenvectors=False)[0])
    except ArpackNoConvergence as exc:  # a Ritz value (≥ λ_min): Cholesky raises it if needed
        found = getattr(exc, "eigenvalues", None)
        lam = float(np.min(found)) if found is not None and len(found) else -scale
    s = max(0.0, -lam) * 1.05 + 1e-9 * scale * n
    a = g + s * np.eye(n)
    for _ in range(60):
        try:
            np.linalg.cholesky(a)  # succeeds only for a positive definite A (up to rounding)
            break
        except np.linalg.LinAlgError:
            bump = max(0.25 * s, 1e-9 * scale * n)
            s += bump
            a[np.diag_indices(n)] += bump
    rank = min(rank, n)
    y = a @ np.random.default_rng(seed).standard_normal((n, rank))
    q, _ = np.linalg.qr(a @ y)  # one power step sharpens the top subspace
    aq = a @ q
    ev, vec = np.linalg.eigh(q.T @ aq)
    keep = ev > ev.max() * 1e-10
    u = aq @ (vec[:, keep] / np.sqrt(ev[keep]))
    return u, s


def coupling_bound(instance: Instance, cand: FloatArray, *, rank: int = RANK) -> float:
    """Upper bound on Σ η·QoM over feasible subsets of `cand` (single-feasible UAVs of value);
    ``inf`` when the cone program does not solve (the caller keeps its other bounds)."""
    return coupling_relaxation(instance, cand, rank=rank)[0]


def coupling_relaxation(
    instance: Instance, cand: FloatArray, *, rank: int = RANK, deadline: float | None = None
) -> tuple[float, FloatArray | None]:
    """`coupling_bound` and the relaxation's fractional selection x (per candidate; None when
    not solved): an admission order that already sees the coupling."""
    cand = np.asarray(cand, dtype=np.int64)
    if cand.size == 0:
        return 0.0, np.zeros(0)
    if cand.size > COUPLING_MAX_K:
        return split_relaxation(instance, cand, rank=rank, deadline=deadline)
    return _relaxation(instance, cand, rank)(float(instance.p_sum_w) * (1 + POWER_RTOL))


def _relaxation(
    instance: Instance, cand: FloatArray, rank: int
) -> Callable[[float], tuple[float, FloatArray | None]]:
    """The cone relaxation on `cand` as a function of the power budget (floor built once)."""
    w = instance.weights[cand]
    g, p0 = coupling_matrix(instance, cand)
    u, s = psd_floor(g, rank)
    # the exact test admits P_max and P_sum up to POWER_RTOL: the bound allows as much
    c = np.clip(1.0 - p0 / (instance.p_max_w * (1 + POWER_RTOL)), 0.0, None)
    return lambda budget: _solve(w, p0, c, u, s, budget)


def split_relaxation(
    instance: Instance,
    cand: FloatArray,
    *,
    rank: int = RANK,
    deadline: float | None = None,
    levels: int = SPLIT_LEVELS,
) -> tuple[float, FloatArray | None]:
    """The coupling bound past `COUPLING_MAX_K` candidates: the relaxation on the
    `COUPLING_MAX_K` best by value per interference-free power (T), the fractional knapsack
    over p⁰ on the rest (R), combined over a grid of budget splits.

    A feasible S splits into S∩T and S∖T, each feasible, and its minimal powers on either part
    dominate that part's own (more interferers never lower a power), so Σp(S∩T) = P_T and
    Σp⁰(S∖T) ≤ P − P_T. With g_T (the best on T) non-decreasing in its budget, for P_T in
    [P_{i−1}, P_i]: w(S) ≤ f_T(P_i) + knapsack_R(P − P_{i−1}). The bound is the max over a
    dyadic grid, refined (2, 4, 8 … cells, each level reusing the last one's solves) while
    `deadline` allows; any complete grid is valid. x: the relaxation's on T, 0 on R.
    """
    from services.allocation.auto import interference_free_power, knapsack_bound

    w_all = instance.weights
    p0_all = interference_free_power(instance)[cand]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(p0_all > 0, w_all[cand] / np.where(p0_all > 0, p0_all, 1.0), np.inf)
    order = np.argsort(-ratio, kind="stable")
    top, rest = order[:COUPLING_MAX_K], order[COUPLING_MAX_K:]
    budget = float(instance.p_sum_w) * (1 + POWER_RTOL)
    fits = p0_all[rest] <= instance.p_max_w * (1 + POWER_RTOL)
    w_r, c_r = w_all[cand[rest]][fits], p0_all[rest][fits]
    f_t = _relaxation(instance, cand[top], rank)
    best, x_t = f_t(budget)
    if not math.isfinite(best):
        return math.inf, None
    x = np.zeros(cand.size)
    x[top] = x_t
    values = {1.0: best}  # f_T at fractions of the budget
    bound = best + knapsack_bound(w_r, c_r, budget)  # one cell: [0, P]
    for level in range(1, levels + 1):
        if deadline is not None and time.perf_counter() > deadline:
            break
        cells = 2**level
        for i in range(1, cells, 2):  # the new grid points
            values[i / cells] = f_t(budget * i / cells)[0]
        edges = [i / cells for i in range(cells + 1)]
        finer = max(
            values[hi] + knapsack_bound(w_r, c_r, budget * (1.0 - lo))
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)
        )
        bound = min(bound, finer)
    return min(bound, float(w_all[cand].sum())), x


def _solve(
    w: FloatArray, p0: FloatArray, c: FloatArray, u: FloatArray, s: float, p: float
) -> tuple[float, FloatArray | None]:
    """max w·x over x ∈ [0,1]ⁿ, p⁰·x ≤ P, ‖U'x‖² ≤ (c + s)·x, (√p⁰·x)² + P‖U'x‖² ≤ P(1+s)Σx
    and ‖(√p⁰∘U)'x‖² ≤ P − (1 − s) p⁰·x with Clarabel. Lifted (y = U'x, t₁, v = √p⁰·x, t₂,
    y₃, t₃ as variables) so the cones touch few variables and the KKT system stays sparse;
    ‖y‖² ≤ t is ‖(2y, t − 1)‖ ≤ t + 1."""
    import clarabel
    import scipy.sparse as sp

    n, r = u.shape
    nv = n + 2 * r + 4  # x, y, t1, v, t2, y3, t3
    iy, it1, iv, it2 = n, n + r, n + r + 1, n + r + 2
    iy3, it3 = n + r + 3, n + 2 * r + 3
    u3 = np.sqrt(p0)[:, None] * u

    def rows(*blocks: tuple[int, FloatArray]) -> FloatArray:
        """A dense row block: (first column, coefficients) pieces side by side."""
        out = np.zeros((blocks[0][1].shape[0], nv))
        for col, vals in blocks:
            out[:, col : col + vals.shape[1]] = vals
        return out

    one = np.ones((1, 1))
    small = np.vstack(
        [
            rows((0, -u.T), (iy, np.eye(r))),  # y = U'x
            rows((0, -(c + s)[None, :]), (it1, one)),  # t1 = (c + s)·x
            rows((0, -np.sqrt(p0)[None, :]), (iv, one)),  # v = √p⁰·x
            rows((0, -(p * (1.0 + s)) * np.ones((1, n))), (it2, one)),  # t2 = P(1+s)Σx
            rows((0, -u3.T), (iy3, np.eye(r))),  # y3 = (√p⁰∘U)'x
            rows((0, (1.0 - s) * p0[None, :]), (it3, one)),  # t3 = P − (1 − s) p⁰·x
        ]
    )
    cone_rows = np.vstack(
        [
            rows((it1, -one)),
            rows((iy, -2.0 * np.eye(r))),
            rows((it1, -one)),
            rows((it2, -one)),
            rows((iv, -2.0 * one)),
            rows((iy, -2.0 * math.sqrt(p) * np.eye(r))),
            rows((it2, -one)),
            rows((it3, -one)),
            rows((iy3, -2.0 * np.eye(r))),
            rows((it3, -one)),
        ]
    )
    eye = sp.identity(n, format="csc")
    pad = sp.csc_matrix((n, nv - n))
    box = sp.vstack(
        [sp.hstack([-eye, pad]), sp.hstack([eye, pad]), sp.csc_matrix(rows((0, p0[None, :])))]
    )
    eq, soc = sp.csc_matrix(small), sp.csc_matrix(cone_rows)
    a = sp.vstack([eq, box, soc], format="csc")
    b = np.concatenate(
        [np.zeros(r + 3), np.zeros(r), [p], np.zeros(n), np.ones(n), [p]]
        + [[1.0], np.zeros(r), [-1.0], [1.0], np.zeros(r + 1), [-1.0], [1.0], np.zeros(r), [-1.0]]
    )
    cones = [
        clarabel.ZeroConeT(2 * r + 4),
        clarabel.NonnegativeConeT(2 * n + 1),
        clarabel.SecondOrderConeT(r + 2),
        clarabel.SecondOrderConeT(r + 3),
        clarabel.SecondOrderConeT(r + 2),
    ]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    q = np.zeros(nv)
    q[:n] = -w
    sol = clarabel.DefaultSolver(sp.csc_matrix((nv, nv)), q, a, b, cones, settings).solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return math.inf, None
    value = max(-float(sol.obj_val), -float(sol.obj_val_dual))
    if not math.isfinite(value):
        return math.inf, None
    bound = min(value * (1.0 + SAFETY) + 1e-12 * float(w.sum()), float(w.sum()))
    return bound, np.asarray(sol.x[:n], dtype=np.float64)
