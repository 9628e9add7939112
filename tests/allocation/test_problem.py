"""The problem model: validation naming the field, derived λ and T_Pilot, evaluate."""

from __future__ import annotations

import numpy as np
import pytest

from services.allocation.problem import Instance, evaluate
from services.errors import InvalidInput


def base(**over: object) -> dict:
    kw: dict = dict(
        ids=("a", "b"),
        qom=[0.6, 0.8],
        eta=[0.1, 0.3],
        payload_bits=[1.68e9, 1.0e9],
        pilot_bits=[1.6e7, 1.0e7],
        gains=[[1e-9, 2e-12], [3e-12, 8e-10]],
        bandwidth_hz=1e7,
        noise_power_w=1e-10,
        deadline_s=600.0,
        p_max_w=0.1,
        p_sum_w=0.3,
    )
    kw.update(over)
    return kw


def test_derived_quantities_follow_the_paper() -> None:
    inst = Instance(**base(pilot_time_s=2.0))
    np.testing.assert_allclose(inst.weights, [0.06, 0.24])
    lam = (np.array([1.68e9, 1.0e9]) - [1.6e7, 1.0e7]) / ((600 - 2.0) * 1e7)
    np.testing.assert_allclose(inst.lam, lam)
    np.testing.assert_allclose(inst.gamma, 2**lam - 1)


def test_pilot_time_from_equal_power_pilot_uplink() -> None:
    inst = Instance(**base())
    p_bar = min(0.1, 0.3 / 2)
    g = np.array([[1e-9, 2e-12], [3e-12, 8e-10]])
    sinr = np.diag(g) * p_bar / (np.array([2e-12, 3e-12]) * p_bar + 1e-10)
    expect = max(np.array([1.6e7, 1.0e7]) / (1e7 * np.log2(1 + sinr)))
    assert inst.pilot_time_s == pytest.approx(expect)


def test_evaluate_matches_direct_formula() -> None:
    inst = Instance(**base(pilot_time_s=0.0))
    p = np.array([0.05, 0.02])
    sinr, rate = evaluate(inst, p)
    assert sinr[0] == pytest.approx(1e-9 * 0.05 / (2e-12 * 0.02 + 1e-10))
    assert sinr[1] == pytest.approx(8e-10 * 0.02 / (3e-12 * 0.05 + 1e-10))
    np.testing.assert_allclose(rate, 1e7 * np.log2(1 + sinr))


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"ids": ("a", "a")}, "ids"),
        ({"gains": [[1e-9, 2e-12]]}, "gains"),
        ({"gains": [[1e-9, -1.0], [3e-12, 8e-10]]}, "gains"),
        ({"gains": [[np.nan, 2e-12], [3e-12, 8e-10]]}, "gains"),
        ({"gains": [[0.0, 2e-12], [3e-12, 8e-10]]}, "gains"),
        ({"qom": [0.6, np.inf]}, "qom"),
        ({"qom": [0.6]}, "qom"),
        ({"bandwidth_hz": 0.0}, "bandwidth_hz"),
        ({"p_sum_w": -1.0}, "p_sum_w"),
        ({"p_max_w": 0.0}, "p_max_w"),
        ({"deadline_s": 2.0, "pilot_time_s": 2.0}, "deadline_s"),
        ({"pilot_bits": [2e9, 0.0]}, "pilot_bits"),
        ({"mu": 1.5}, "mu"),
    ],
)
def test_bad_input_names_the_field(over: dict, field: str) -> None:
    with pytest.raises(InvalidInput) as err:
        Instance(**base(**over))
    assert err.value.details["field"] == field
    assert field in err.value.message


def test_arrays_are_read_only() -> None:
    inst = Instance(**base())
    with pytest.raises(ValueError):
        inst.qom[0] = 1.0
