"""MRC / IRC effective gains against a direct, per-stream numpy computation (Remark 2)."""

from __future__ import annotations

import numpy as np
import pytest

from services.allocation.channel import irc_gains, mrc_gains, rayleigh_channels
from services.errors import InvalidInput


def channels(k: int, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rayleigh_channels(rng.uniform(50, 250, k), n, rng)


def test_mrc_matches_definition() -> None:
    h = channels(6, 16)
    g = mrc_gains(h)
    for k in range(6):
        w = h[k] / np.linalg.norm(h[k])
        for j in range(6):
            assert g[k, j] == pytest.approx(abs(np.vdot(w, h[j])) ** 2, rel=1e-10)
    np.testing.assert_allclose(np.diag(g), np.sum(np.abs(h) ** 2, axis=1), rtol=1e-12)


@pytest.mark.parametrize(("k", "n"), [(5, 16), (12, 8)])
def test_irc_matches_per_stream_inverse(k: int, n: int) -> None:
    s2 = 1e-10
    h = channels(k, n, seed=k)
    g = irc_gains(h, s2)
    for i in range(k):
        r = s2 * np.eye(n, dtype=complex)
        for j in range(k):
            if j != i:
                r += np.outer(h[j], h[j].conj())
        w = np.linalg.solve(r, h[i])
        w /= np.linalg.norm(w)
        for j in range(k):
            assert g[i, j] == pytest.approx(abs(np.vdot(w, h[j])) ** 2, rel=1e-6)


def test_irc_maximises_each_unit_power_sinr() -> None:
    """R_k is built with unit powers, so at unit powers IRC's SINR is the per-stream maximum."""
    s2 = 1e-10
    h = channels(8, 8, seed=3) * 30.0  # interference-limited regime
    p = np.ones(8)

    def sinr(g: np.ndarray) -> np.ndarray:
        d = np.diag(g)
        return d * p / (g @ p - d * p + s2)

    irc, mrc = sinr(irc_gains(h, s2)), sinr(mrc_gains(h))
    assert np.all(irc >= mrc * (1 - 1e-9))
    assert irc.sum() > 1.5 * mrc.sum()


def test_bad_vectors_are_rejected() -> None:
    with pytest.raises(InvalidInput, match="channel.vectors"):
        mrc_gains(np.array([[np.nan, 1.0]]))
    with pytest.raises(InvalidInput, match="channel.vectors"):
        mrc_gains(np.zeros((2, 3)))
