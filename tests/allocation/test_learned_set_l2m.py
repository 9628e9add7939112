"""Set-L2M (``l2m_set``): permutation invariance, torch/NumPy parity, reproducible training,
feasibility of every decision at any K, and the weights file's checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from services.allocation.families import make_instance
from services.allocation.feasibility import is_feasible
from services.allocation.learned.features import N_FEATURES
from services.allocation.learned.instances import mixture_instances
from services.allocation.learned.l2m import SHIPPED_WEIGHTS as PAPER_WEIGHTS
from services.allocation.learned.set_l2m import (
    N_PAIR,
    SetL2MSolver,
    build_network,
    node_features,
    pair_features,
    shipped_model,
)
from services.allocation.solvers import solve
from services.errors import InvalidInput


@pytest.fixture(scope="module")
def tiny() -> SetL2MSolver:
    """A model fitted in well under a second: 2 epochs on 16 exactly labelled instances."""
    insts = mixture_instances(11, (5, 7), 8)
    labels = [solve(i, "exact").selected for i in insts]
    return SetL2MSolver(dim=8, layers=1, epochs=2, seed=4).fit(insts, labels)


def test_numpy_forward_matches_torch(tiny: SetL2MSolver) -> None:
    inst = mixture_instances(12, (9,), 1)[0]
    x, e = tiny._scaled(node_features(inst), pair_features(inst))
    net = build_network(N_FEATURES, N_PAIR, tiny.dim, tiny.layers)
    net.load_state_dict({n: torch.from_numpy(a) for n, a in tiny.state_.items()})
    with torch.no_grad():
        ref = net(torch.from_numpy(x[None]), torch.from_numpy(e[None]), torch.ones(1, 9).bool())
    logits = np.log(1 / tiny.predict_proba(inst) - 1) * -1
    np.testing.assert_allclose(logits, ref.numpy()[0], atol=1e-4)


def test_training_is_reproducible(tiny: SetL2MSolver) -> None:
    insts = mixture_instances(11, (5, 7), 8)
    labels = [solve(i, "exact").selected for i in insts]
    again = SetL2MSolver(dim=8, layers=1, epochs=2, seed=4).fit(insts, labels)
    for name, t in tiny.state_.items():
        assert np.array_equal(t, again.state_[name]), name


def test_shipped_model_is_permutation_equivariant() -> None:
    model = shipped_model()
    inst = make_instance("clustered", 0.3, "uniform", 12, np.random.default_rng(5))
    perm = np.random.default_rng(6).permutation(inst.k)
    per_uav = {f: getattr(inst, f)[perm] for f in ("qom", "eta", "payload_bits", "pilot_bits")}
    shuffled = dataclasses.replace(
        inst, ids=tuple(inst.ids[i] for i in perm), gains=inst.gains[np.ix_(perm, perm)], **per_uav
    )
    np.testing.assert_allclose(model.predict_proba(shuffled), model.predict_proba(inst)[perm])


@pytest.mark.parametrize("k", [1, 10, 60])
@pytest.mark.parametrize("geometry", ["strong_one", "clustered"])
def test_every_decision_passes_the_exact_test(k: int, geometry: str) -> None:
    rng = np.random.default_rng([k, len(geometry)])
    for deadline in (600.0, 60.0):
        inst = make_instance(geometry, "tight", "uniform", k, rng, deadline_s=deadline)
        dec = solve(inst, "l2m_set")
        assert dec.feasible and dec.solver == "l2m_set"
        assert is_feasible(inst, dec.selected)


def test_load_refuses_the_paper_l2m_file() -> None:
    with pytest.raises(InvalidInput, match="not a set-L2M weights file") as err:
        SetL2MSolver.load(PAPER_WEIGHTS)
    assert err.value.details["field"] == "weights"


def test_refine_never_loses_to_the_plain_decoder_and_matches_l2m_decode() -> None:
    from services.allocation.learned.l2m import decode, decoder_orders
    from services.allocation.learned.set_l2m import decode_walks

    model = shipped_model()
    rng = np.random.default_rng(8)
    for _ in range(6):
        inst = make_instance("clustered", "loose", "uniform", 12, rng, deadline_s=60.0)
        proba = model.predict_proba(inst)
        orders = decoder_orders(proba, inst.weights, "best")
        plain = decode(inst, proba, orders=orders)
        sel0, _, _ = decode_walks(inst, orders, 0)
        np.testing.assert_array_equal(sel0, plain.selected)
        refined = solve(inst, "l2m_set", decoder="refine", refine_members=12)
        assert refined.feasible and refined.objective >= plain.objective


def test_refine_options_are_validated_and_bounded() -> None:
    inst = make_instance("town04", "tight", "uniform", 6, np.random.default_rng(9))
    with pytest.raises(InvalidInput) as err:
        solve(inst, "l2m_set", refine_passes=0)
    assert "refine_passes" in str(err.value.message)
    one = solve(inst, "l2m_set", refine_members=0)
    assert one.feasible and "refined_without" in one.diagnostics


def test_fleets_past_its_cap_are_a_422_naming_uavs() -> None:
    from services.allocation.learned.set_l2m import MAX_K

    inst = make_instance("town04", "tight", "uniform", MAX_K + 1, np.random.default_rng(10))
    with pytest.raises(InvalidInput) as err:
        solve(inst, "l2m_set")
    assert err.value.details["field"] == "uavs"


def test_ensemble_decoder_never_loses_to_refine_and_proves_what_it_claims() -> None:
    rng = np.random.default_rng(13)
    proven = 0
    for _ in range(8):
        inst = make_instance("clustered", "tight", "uniform", 12, rng, deadline_s=60.0)
        refine = solve(inst, "l2m_set", decoder="refine")
        ens = solve(inst, "l2m_set")  # the default decoder
        assert ens.diagnostics["decoder"] == "ensemble" and ens.feasible
        assert is_feasible(inst, ens.selected)
        assert ens.objective >= refine.objective * (1 - 1e-12)
        if ens.diagnostics["proven_optimal"]:
            proven += 1
            assert ens.objective >= solve(inst, "exact").objective * (1 - 1e-9)
    assert proven < 8  # the bound is not trivially met here, so the search did run


def test_weights_round_trip_through_npz(tmp_path, tiny: SetL2MSolver) -> None:
    tiny.save(tmp_path / "m.npz")
    back = SetL2MSolver.load(tmp_path / "m.npz")
    inst = mixture_instances(14, (8,), 1)[0]
    np.testing.assert_array_equal(back.predict_proba(inst), tiny.predict_proba(inst))
    tiny.save(tmp_path / "again.npz")
    assert (tmp_path / "m.npz").read_bytes() == (tmp_path / "again.npz").read_bytes()
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InvalidInput, match="not a set-L2M weights file"):
        SetL2MSolver.load(tmp_path / "junk.npz")


def _walk_instances() -> list:
    rng = np.random.default_rng(21)
    out = []
    for geometry in ("town04", "clustered", "strong_one"):
        for budget in ("tight", "loose"):
            for deadline in (600.0, 60.0):
                out.append(make_instance(geometry, budget, "uniform", 12, rng, deadline_s=deadline))
    return out


def test_decoder_walks_admit_exactly_as_l2m_admit_walk() -> None:
    """`_Walks.walk` is `l2m.admit_walk` (same members, the same powers bit for bit), from the
    empty set and resumed from a history state, sharing one cache over many walks."""
    from services.allocation.learned.l2m import admission_system, admit_walk
    from services.allocation.learned.set_l2m import _Walks

    rng = np.random.default_rng(22)
    for inst in _walk_instances():
        walks = _Walks(inst)
        shared = {"system": admission_system(inst), "cache": {}}  # admit_walk's own cache
        for _ in range(6):
            order = [int(i) for i in rng.permutation(inst.k)]
            hist: list = []
            got = walks.walk(order, history=hist)
            assert got == admit_walk(inst, order, **shared)
            for pos, state in hist:
                assert walks.walk(order[pos + 1 :], state) == admit_walk(
                    inst, order[pos + 1 :], start=state, **shared
                )


def test_a_walk_stops_early_only_when_it_cannot_beat_the_value_given() -> None:
    from services.allocation.learned.set_l2m import _value, _Walks

    rng = np.random.default_rng(23)
    wl_all = [inst.weights.tolist() for inst in _walk_instances()]
    stopped = ran = 0
    for inst, wl in zip(_walk_instances(), wl_all, strict=True):
        walks = _Walks(inst)
        for _ in range(6):
            order = [int(i) for i in rng.permutation(inst.k)]
            full = walks.walk(order)
            value = _value(wl, full)
            for beat in (value * 0.9, value, value * (1 + 1e-12), value * 1.1):
                got = walks.walk(order, beat=beat, tail=walks.tail(order, wl), wl=wl)
                if got is None:
                    stopped += 1
                    assert value <= beat
                else:
                    ran += 1
                    assert got == full
    assert stopped and ran


def test_when_everything_fits_the_decoder_returns_the_first_walk() -> None:
    """The shortcut (one solve when every UAV that fits alone fits together) returns what the
    walks would: `l2m.decode`'s best walk, proven optimal."""
    from services.allocation.learned.l2m import decode, decoder_orders
    from services.allocation.learned.set_l2m import decode_walks
    from services.allocation.town04 import town04_instance

    model = shipped_model()
    rng = np.random.default_rng(24)
    whole = 0
    for _ in range(12):
        inst = town04_instance(10, rng)
        proba = model.predict_proba(inst)
        orders = decoder_orders(proba, inst.weights, "best")
        plain = decode(inst, proba, orders=orders)
        sel, p, diag = decode_walks(inst, orders, 16, 3, refine_each=True)
        if not diag["proven_optimal"] or sel.sum() < 2:
            continue
        whole += 1
        np.testing.assert_array_equal(sel, plain.selected)
        np.testing.assert_allclose(p, plain.power_w, rtol=1e-12)
        assert diag["order_used"] == plain.diagnostics["order_used"] == 0
    assert whole >= 3
