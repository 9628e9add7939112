"""`laqa train-l2m`: writes weights + card, and the same seed reproduces the same weights."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from cli.main import app
from services.allocation.learned.l2m import L2MSolver

ARGS = ["train-l2m", "--instances", "20", "--k", "6", "--epochs", "3", "--validation", "2"]


def test_train_l2m_reproduces_weights_from_the_seed(tmp_path) -> None:
    runner = CliRunner()
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    res_a = runner.invoke(app, [*ARGS, "--seed", "5", "--out", str(a)])
    assert res_a.exit_code == 0, res_a.output
    res_b = runner.invoke(app, [*ARGS, "--seed", "5", "--out", str(b)])
    assert res_b.exit_code == 0, res_b.output
    card = json.loads(a.with_suffix(".json").read_text())
    assert card["label_solver"] == "pso" and card["train_instances"] == 20 and card["seed"] == 5
    assert card["k_train"] == 6 and card["validation_vs_exact"]["feasible_rate"] == 1.0
    assert card == json.loads(b.with_suffix(".json").read_text())
    ma, mb = L2MSolver.load(a), L2MSolver.load(b)
    for (wa, ba), (wb, bb) in zip(ma.numpy_layers_, mb.numpy_layers_, strict=True):
        np.testing.assert_array_equal(wa, wb)
        np.testing.assert_array_equal(ba, bb)
    res_c = runner.invoke(app, [*ARGS, "--seed", "6", "--out", str(tmp_path / "c.pt")])
    assert res_c.exit_code == 0
    mc = L2MSolver.load(tmp_path / "c.pt")
    assert not np.array_equal(mc.numpy_layers_[0][0], ma.numpy_layers_[0][0])


def test_train_l2m_refuses_unknown_label_solver(tmp_path) -> None:
    res = CliRunner().invoke(
        app, [*ARGS, "--label-solver", "oracle", "--out", str(tmp_path / "x.pt")]
    )
    assert res.exit_code == 2
    assert "label_solver" in res.output
    assert not (tmp_path / "x.pt").exists()


def test_train_l2m_set_model_reproduces_its_weights(tmp_path) -> None:
    from services.allocation.learned.set_l2m import SetL2MSolver

    runner = CliRunner()
    args = ["train-l2m", "--model", "set", "--instances", "2", "--epochs", "2", "--seed", "3"]
    paths = [tmp_path / "a.npz", tmp_path / "b.npz"]
    for p in paths:  # a .pt suffix is replaced: set-L2M's weights are always NumPy
        res = runner.invoke(app, [*args, "--out", str(p.with_suffix(".pt"))])
        assert res.exit_code == 0, res.output
    card = json.loads(paths[0].with_suffix(".json").read_text())
    assert card["model"] == "l2m_set" and card["train_instances"] == 7 * 2 + 2 * 1
    assert card == json.loads(paths[1].with_suffix(".json").read_text())
    assert paths[0].read_bytes() == paths[1].read_bytes()  # same training, same file
    a = SetL2MSolver.load(paths[0])
    assert a.state_ and all(t.dtype == np.float32 for t in a.state_.values())


def test_train_l2m_refuses_unknown_model(tmp_path) -> None:
    res = CliRunner().invoke(app, [*ARGS, "--model", "mlp", "--out", str(tmp_path / "x.pt")])
    assert res.exit_code == 2
