"""Relax-Round: one relaxed convex solve, exact-checked rounding."""

from __future__ import annotations

import numpy as np
import pytest

from services.allocation.feasibility import is_feasible
from services.allocation.learned.instances import random_instances
from services.allocation.relax_round import relax_round
from services.allocation.solvers import solve
from services.errors import InvalidInput


@pytest.mark.parametrize("k", [5, 10, 16])
def test_feasible_and_close_to_exact(k: int) -> None:
    ratios = []
    for inst in random_instances(31, k, 8):
        dec = solve(inst, "relax_round")
        assert dec.feasible and dec.solver == "relax_round"
        assert is_feasible(inst, dec.selected)
        assert dec.diagnostics["iterations"] == 1
        ratios.append(dec.objective / solve(inst, "exact").objective)
    assert np.mean(ratios) >= 0.9


def test_tight_budget_still_feasible() -> None:
    for inst in random_instances(32, 12, 6, p_sum_w=0.03):
        dec = relax_round(inst)
        assert dec.feasible
        assert np.all(dec.power_w[~dec.selected] == 0)


def test_more_iterations_are_allowed_and_bad_options_refused() -> None:
    inst = random_instances(33, 8, 1)[0]
    dec = solve(inst, "relax_round", iterations=3)
    assert dec.feasible and 1 <= dec.diagnostics["iterations"] <= 3
    with pytest.raises(InvalidInput, match="options.iterations"):
        solve(inst, "relax_round", iterations=0)
    with pytest.raises(InvalidInput, match="options.x0"):
        solve(inst, "relax_round", x0=2.0)


def test_empty_fleet() -> None:
    inst = random_instances(1, 3, 1)[0].subset(np.zeros(3, dtype=bool))
    dec = solve(inst, "relax_round")
    assert dec.feasible and dec.selected.shape == (0,)
