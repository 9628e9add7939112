"""The exact min-power feasibility test, incremental: add or drop one UAV in O(m²).

For a set S the minimal powers solve A_S p = r_S with A = I − D F and r = D σ² (D = diag γ/H,
``feasibility.py``). `IncrementalSet` keeps A_S⁻¹ and p_S; adding UAV i borders A_S with a
column b = −d_S F[S, i] and a row c = −d_i F[i, S], so with z = A_S⁻¹ b and the Schur
complement s = 1 − c z the new powers are p_i = (r_i − c p_S)/s and p_S' = p_S − z p_i, and the
new inverse follows by the block formula. Dropping one member inverts that step. A positive
solution within P_max and P_sum is feasibility (the same rule as ``min_power``); the inverse
is rebuilt from scratch every `REFRESH` updates so rounding cannot drift, and callers confirm
the final set with ``feasibility.min_power``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.allocation.feasibility import TARGET_MARGIN
from services.allocation.problem import POWER_RTOL, FloatArray, Instance

REFRESH = 256
"""Updates between two full re-inversions of A_S."""


@dataclass
class Trial:
    """The outcome of a tentative addition, kept so `commit` costs no second solve."""

    i: int
    p_i: float
    p_s: FloatArray
    z: FloatArray
    c_ainv: FloatArray
    s: float


class IncrementalSet:
    """A feasible set with its minimal powers and A_S⁻¹, grown and shrunk one UAV at a time."""

    def __init__(self, instance: Instance) -> None:
        self.inst = instance
        gamma = instance.gamma * (1.0 + TARGET_MARGIN)
        with np.errstate(invalid="ignore", over="ignore"):
            self.d = gamma / instance.direct_gain
        # the diagonal of gains never enters: b, c and the bounds pair a member with an outsider
        self.f = instance.gains
        self.r = self.d * instance.noise_power_w
        self.p_max = instance.p_max_w * (1 + POWER_RTOL)
        self.p_sum = instance.p_sum_w * (1 + POWER_RTOL)
        self.members: list[int] = []
        self.ainv = np.zeros((0, 0))
        self.p = np.zeros(0)
        self._updates = 0
        # F[:, S] kept contiguous, one column per member, so the bounds are one matvec
        self._cols = np.zeros((instance.k, 8))

    # --- state ------------------------------------------------------------------------------
    @property
    def size(self) -> int:
        return len(self.members)

    def power_sum(self) -> float:
        return float(self.p.sum())

    def full_power(self) -> FloatArray:
        """Powers (K,) of the current set, zeros elsewhere."""
        out = np.zeros(self.inst.k)
        if self.members:
            out[self.members] = np.minimum(self.p, self.inst.p_max_w)
        return out

    def mask(self) -> FloatArray:
        m = np.zeros(self.inst.k, dtype=bool)
        m[self.members] = True
        return m

    def copy_state(self) -> tuple[Any, ...]:
        """A snapshot for `restore` (an undone move)."""
        cols = self._cols[:, : self.size].copy()
        return list(self.members), self.ainv.copy(), self.p.copy(), self._updates, cols

    def restore(self, state: tuple[Any, ...]) -> None:
        self.members, self.ainv, self.p, self._updates, cols = state
        if cols.shape[1] > self._cols.shape[1]:
            self._cols = np.zeros((self.inst.k, 2 * cols.shape[1]))
        self._cols[:, : cols.shape[1]] = cols

    def lower_bounds(self, candidates: FloatArray) -> FloatArray:
        """A lower bound on the power each candidate would need if added now: d_i (σ² + F p)."""
        if not self.members:
            return self.r[candidates]
        interference = self._cols[:, : self.size] @ self.p
        return self.d[candidates] * (self.inst.noise_power_w + interference[candidates])

    def may_fit(self, candidates: FloatArray) -> FloatArray:
        """Boolean per candidate: False only where adding it is surely infeasible.

        With the lower bound l_i on its own power, adding i raises each member k's power by at
        least d_k F_ki l_i; if that pushes a member past P_max, or the total past P_sum, or l_i
        itself is past either, i cannot fit. O(m n), no solve.
        """
        cands = np.asarray(candidates, dtype=np.int64)
        lb = self.lower_bounds(cands)
        left = self.p_sum - self.power_sum()
        ok = (lb <= self.p_max) & (lb <= left)
        if not self.members or not ok.any():
            return ok
        s_idx = self.members
        rise = (self.d[s_idx, None] * self.f[np.ix_(s_idx, cands)]) * lb[None, :]
        headroom = self.p_max - self.p
        ok &= ~(rise > headroom[:, None]).any(axis=0)
        ok &= lb + rise.sum(axis=0) <= left
        return ok

    # --- moves --------------------------------------------------------------------------------
    def first_addable(self, candidates: FloatArray) -> int:
        """Position of the first candidate whose addition keeps the set feasible, or −1."""
        return self.first_trial(candidates)[0]

    def first_trial(self, candidates: FloatArray) -> tuple[int, Trial | None]:
        """(position, trial) of the first candidate whose addition keeps the set feasible, or
        (−1, None); `commit` the trial to add it without a second solve.

        The same test as `try_add`, for a block of candidates in one matrix product (one BLAS
        call instead of one matvec per candidate).
        """
        cands = np.asarray(candidates, dtype=np.int64)
        if cands.size == 0:
            return -1, None
        if not self.members:
            ok = np.isfinite(self.r[cands]) & (self.r[cands] <= min(self.p_max, self.p_sum))
            if not ok.any():
                return -1, None
            at = int(np.argmax(ok))
            i = int(cands[at])
            return at, Trial(i, float(self.r[i]), np.zeros(0), np.zeros(0), np.zeros(0), 1.0)
        s_idx = self.members
        b = -self.d[s_idx, None] * self.f[np.ix_(s_idx, cands)]  # (m, n)
        c = -self.d[cands, None] * self._cols[cands, : self.size]  # (n, m)
        z = self.ainv @ b
        s = 1.0 - np.einsum("nm,mn->n", c, z)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            p_i = (self.r[cands] - c @ self.p) / s
            p_s = self.p[:, None] - z * p_i[None, :]
            ok = (
                (s > 1e-12)
                & np.isfinite(p_i)
                & (p_i >= 0)
                & (p_i <= self.p_max)
                & (p_s.min(axis=0) >= 0)
                & (p_s.max(axis=0) <= self.p_max)
                & (p_i + p_s.sum(axis=0) <= self.p_sum)
                & np.isfinite(p_s).all(axis=0)
            )
        if not ok.any():
            return -1, None
        at = int(np.argmax(ok))
        trial = Trial(
            int(cands[at]), float(p_i[at]), p_s[:, at], z[:, at], c[at] @ self.ainv, s[at]
        )
        return at, trial

    def try_add(self, i: int) -> Trial | None:
        """The powers with UAV i added, or None when the set would be infeasible."""
        s_idx = self.members
        if not s_idx:
            p_i = float(self.r[i])
            if not (np.isfinite(p_i) and 0 <= p_i <= min(self.p_max, self.p_sum)):
                return None
            return Trial(i, p_i, np.zeros(0), np.zeros(0), np.zeros(0), 1.0)
        b = -self.d[s_idx] * self.f[s_idx, i]
        c = -self.d[i] * self.f[i, s_idx]
        z = self.ainv @ b
        s = 1.0 - float(c @ z)
        if not s > 1e-12:
            return None
        p_i = (float(self.r[i]) - float(c @ self.p)) / s
        p_s = self.p - z * p_i
        if not (np.isfinite(p_i) and p_i >= 0 and p_i <= self.p_max):
            return None
        if p_s.size and (p_s.min() < 0 or p_s.max() > self.p_max):
            return None
        if p_i + float(p_s.sum()) > self.p_sum or not np.all(np.isfinite(p_s)):
            return None
        return Trial(i, p_i, p_s, z, c @ self.ainv, s)

    def commit(self, t: Trial) -> None:
        """Accept a trial: border A_S⁻¹ and store the new powers."""
        m = self.size
        new = np.empty((m + 1, m + 1))
        if m:
            new[:m, :m] = self.ainv + np.outer(t.z, t.c_ainv) / t.s
            new[:m, m] = -t.z / t.s
            new[m, :m] = -t.c_ainv / t.s
        new[m, m] = 1.0 / t.s
        self.ainv = new
        if m == self._cols.shape[1]:
            grown = np.zeros((self.inst.k, 2 * m))
            grown[:, :m] = self._cols
            self._cols = grown
        self._cols[:, m] = self.f[:, t.i]
        self.members.append(t.i)
        self.p = np.append(t.p_s, t.p_i)
        self._tick()

    def add(self, i: int) -> bool:
        """Add UAV i if the set stays feasible; whether it was added."""
        t = self.try_add(i)
        if t is None:
            return False
        self.commit(t)
        return True

    def drop(self, i: int) -> None:
        """Remove member i (powers of the rest fall: a subset stays feasible)."""
        q = self.members.index(i)
        keep = [j for j in range(self.size) if j != q]
        m = self.ainv
        self.ainv = m[np.ix_(keep, keep)] - np.outer(m[keep, q], m[q, keep]) / m[q, q]
        self.members.pop(q)
        self._cols[:, q : self.size] = self._cols[:, q + 1 : self.size + 1]
        self.p = self.ainv @ self.r[self.members] if self.members else np.zeros(0)
        self._tick()

    def _tick(self) -> None:
        self._updates += 1
        if self._updates % REFRESH == 0 and self.members:
            s_idx = self.members
            a = -self.d[s_idx, None] * self.f[np.ix_(s_idx, s_idx)]
            a[np.diag_indices(len(s_idx))] = 1.0
            self.ainv = np.linalg.inv(a)
            self.p = self.ainv @ self.r[s_idx]
