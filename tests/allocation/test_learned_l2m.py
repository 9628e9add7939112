"""L2M: estimator behaviour, masking, the constraint-aware decoder, and the shipped weights."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.allocation.feasibility import greedy_fill, is_feasible, min_power
from services.allocation.learned.features import N_FEATURES, padded_features
from services.allocation.learned.instances import random_instance, random_instances
from services.allocation.learned.l2m import (
    SHIPPED_WEIGHTS,
    L2MSolver,
    decode,
    greedy_admit,
    instance_arrays,
    shipped_model,
)
from services.allocation.problem import Instance
from services.allocation.solvers import solve
from services.errors import InvalidInput


@pytest.fixture(scope="module")
def tiny_data() -> tuple[list, list]:
    """A few K = 8 instances labelled by the exact optimum (fast, and a fine teacher)."""
    instances = random_instances(123, 8, 24)
    labels = [solve(inst, "exact").selected for inst in instances]
    return instances, labels


@pytest.fixture(scope="module")
def tiny_model(tiny_data: tuple[list, list]) -> L2MSolver:
    instances, labels = tiny_data
    return L2MSolver(k_max=12, epochs=15, seed=3).fit(instances, labels)


def test_save_load_round_trip_gives_identical_predictions(tiny_model, tmp_path) -> None:
    path = tiny_model.save(tmp_path / "m.pt", card={"note": "test"})
    loaded = L2MSolver.load(path)
    assert loaded.get_params() == tiny_model.get_params()
    assert json.loads(path.with_suffix(".json").read_text()) == {"note": "test"}
    for inst in random_instances(5, 9, 10):
        np.testing.assert_array_equal(loaded.predict_proba(inst), tiny_model.predict_proba(inst))
        a, b = loaded.predict(inst), tiny_model.predict(inst)
        np.testing.assert_array_equal(a.selected, b.selected)
        np.testing.assert_array_equal(a.power_w, b.power_w)


def test_load_refuses_other_files_and_versions(tiny_model, tmp_path) -> None:
    bogus = tmp_path / "bogus.pt"
    torch.save({"format": "something-else"}, bogus)
    with pytest.raises(InvalidInput, match="not an L2M weights file"):
        L2MSolver.load(bogus)
    path = tiny_model.save(tmp_path / "m.pt")
    blob = torch.load(path, weights_only=True)
    blob["format_version"] = 999
    torch.save(blob, path)
    with pytest.raises(InvalidInput, match="format version 999"):
        L2MSolver.load(path)
    with pytest.raises(InvalidInput, match="no L2M weights file"):
        L2MSolver.load(tmp_path / "missing.pt")


def test_numpy_single_path_matches_batched_torch(tiny_model) -> None:
    instances = random_instances(6, 7, 6) + random_instances(6, 12, 4)
    batched = tiny_model.predict_proba_batch(instances)
    for inst, proba in zip(instances, batched, strict=True):
        np.testing.assert_allclose(tiny_model.predict_proba(inst), proba, rtol=1e-5, atol=1e-6)


def test_padding_slots_are_zero_and_never_selected(tiny_model) -> None:
    inst = random_instance(np.random.default_rng(1), 5)
    feats, mask = padded_features(instance_arrays(inst), 12)
    assert feats.shape == (12, N_FEATURES)
    assert mask.tolist() == [True] * 5 + [False] * 7
    assert not feats[5:].any()
    proba = tiny_model.predict_proba(inst)
    assert proba.shape == (5,)
    dec = tiny_model.predict(inst)
    assert dec.selected.shape == (5,) and dec.power_w.shape == (5,)
    assert np.all(dec.power_w[~dec.selected] == 0)


def test_more_uavs_than_slots_is_refused_naming_the_field(tiny_model) -> None:
    inst = random_instance(np.random.default_rng(2), 13)
    with pytest.raises(InvalidInput, match=r"uavs: .*K_max = 12.*got 13") as err:
        tiny_model.predict(inst)
    assert err.value.details["field"] == "uavs"
    with pytest.raises(InvalidInput, match="K_max = 20"):
        solve(random_instance(np.random.default_rng(2), 21), "l2m")


def test_fit_rejects_mismatched_labels(tiny_data) -> None:
    instances, labels = tiny_data
    with pytest.raises(InvalidInput, match="labels"):
        L2MSolver(epochs=1).fit(instances, labels[:-1])
    with pytest.raises(InvalidInput, match="labels: expected 8 values"):
        L2MSolver(epochs=1).fit(instances[:1], [np.ones(3)])


def test_tiny_fit_reduces_the_loss(tiny_data) -> None:
    instances, labels = tiny_data
    untrained = L2MSolver(k_max=12, epochs=0, seed=4).fit(instances, labels)
    trained = L2MSolver(k_max=12, epochs=40, seed=4).fit(instances, labels)
    assert trained.loss(instances, labels) < 0.5 * untrained.loss(instances, labels)
    assert trained.loss_curve_[-1] < trained.loss_curve_[0]


def test_same_seed_same_weights(tiny_data) -> None:
    instances, labels = tiny_data
    a = L2MSolver(k_max=12, epochs=3, seed=9).fit(instances, labels)
    b = L2MSolver(k_max=12, epochs=3, seed=9).fit(instances, labels)
    for (wa, ba), (wb, bb) in zip(a.numpy_layers_, b.numpy_layers_, strict=True):
        np.testing.assert_array_equal(wa, wb)
        np.testing.assert_array_equal(ba, bb)


def with_budget(inst: Instance, p_sum_w: float) -> Instance:
    """Same instance with another sum-power budget (pilots already sent under the old one)."""
    return dataclasses.replace(inst, p_sum_w=p_sum_w, pilot_time_s=inst.pilot_time_s)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(1, 20),
    p_sum_w=st.sampled_from([0.02, 0.1, 0.3, 1.0]),
    data=st.data(),
)
def test_decoder_is_never_infeasible_and_is_maximal(seed, k, p_sum_w, data) -> None:
    inst = with_budget(random_instance(np.random.default_rng(seed), k), p_sum_w)
    scores = np.array(
        data.draw(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=k, max_size=k))
    )
    dec = decode(inst, scores)
    assert dec.feasible
    assert is_feasible(inst, dec.selected)
    p_ref = min_power(inst, dec.selected)
    np.testing.assert_allclose(dec.power_w, p_ref, rtol=1e-7, atol=1e-15)
    for i in np.flatnonzero(~dec.selected & (inst.weights > 0)):  # maximal: nothing else fits
        trial = dec.selected.copy()
        trial[i] = True
        assert not is_feasible(inst, trial)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 20))
def test_fast_admission_matches_the_reference_greedy_fill(seed, k) -> None:
    rng = np.random.default_rng(seed)
    inst = with_budget(random_instance(rng, k), float(rng.choice([0.05, 0.3])))
    order = rng.permutation(k)
    sel_a, p_a = greedy_admit(inst, order)
    sel_b, p_b = greedy_fill(inst, order)
    np.testing.assert_array_equal(sel_a, sel_b)
    np.testing.assert_allclose(p_a, p_b, rtol=1e-7, atol=1e-15)


def test_shipped_weights_and_card() -> None:
    card = json.loads(SHIPPED_WEIGHTS.with_suffix(".json").read_text())
    model = shipped_model()
    assert card["label_solver"] == "pso"
    assert card["k_train"] == 10
    assert card["train_instances"] == model.n_train_
    assert card["hyper_parameters"] == model.get_params()
    assert model.hidden == (100, 72, 20) and model.k_max == 20
    assert SHIPPED_WEIGHTS.stat().st_size < 500_000


def test_shipped_weights_reach_95_percent_of_exact_at_k10() -> None:
    instances = random_instances(2024, 10, 40)  # seed unused by training (0) and validation (1)
    ratios = []
    for inst in instances:
        dec = solve(inst, "l2m")
        assert dec.feasible and dec.solver == "l2m"
        opt = solve(inst, "exact").objective
        ratios.append(dec.objective / opt if opt > 0 else 1.0)
    assert np.mean(ratios) >= 0.95
    assert min(ratios) > 0.5


def test_shipped_weights_generalise_to_k20_feasibly() -> None:
    instances = random_instances(2025, 20, 10)
    ratios = []
    for inst in instances:
        dec = solve(inst, "l2m")
        assert dec.feasible
        ratios.append(dec.objective / solve(inst, "exact").objective)
    assert np.mean(ratios) >= 0.9


def test_empty_fleet() -> None:
    inst = random_instances(1, 3, 1)[0].subset(np.zeros(3, dtype=bool))
    dec = solve(inst, "l2m")
    assert dec.feasible and dec.selected.shape == (0,)


def test_decoder_option_of_the_registry_entry() -> None:
    inst = random_instances(8, 10, 1)[0]
    for name in ("best", "expected", "proba"):
        dec = solve(inst, "l2m", decoder=name)
        assert dec.feasible and dec.diagnostics["decoder"] == name
    best = solve(inst, "l2m").objective
    assert best >= solve(inst, "l2m", decoder="proba").objective
    assert best >= solve(inst, "l2m", decoder="expected").objective
    with pytest.raises(InvalidInput, match="options.decoder"):
        solve(inst, "l2m", decoder="magic")
