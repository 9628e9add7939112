"""Reproducible L2M training: Town04 instances → solver labels → fit → weights file + model card.

``laqa train-l2m`` and the generalisation benchmark both call `train_l2m`, so the shipped weights
are exactly what the command reproduces (same seed → same instances, same PSO labels, same
initialisation and batch order on CPU).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.allocation.learned.instances import random_instances
from services.allocation.learned.l2m import FORMAT_VERSION, L2MSolver
from services.allocation.problem import Instance
from services.allocation.solvers import solve
from services.errors import InvalidInput

LABEL_SOLVERS = ("pso", "exact")

StepProgress = Callable[[int, int], None]
EpochProgress = Callable[[int, int, float], None]


def label_instances(
    instances: Sequence[Instance],
    *,
    solver: str = "pso",
    progress: StepProgress | None = None,
) -> list[np.ndarray]:
    """0/1 selections (K,) of ``solver`` on each instance (the supervision L2M imitates)."""
    if solver not in LABEL_SOLVERS:
        raise InvalidInput(
            f"label_solver: must be one of {LABEL_SOLVERS}, got {solver!r}",
            details={"field": "label_solver"},
        )
    labels = []
    for n, inst in enumerate(instances):
        labels.append(np.asarray(solve(inst, solver).selected, dtype=bool))
        if progress is not None:
            progress(n + 1, len(instances))
    return labels


def mean_ratio_vs_exact(model: Any, instances: Sequence[Instance]) -> dict[str, float]:
    """Mean share of the exact optimum that a model's decisions reach (any ``predict``)."""
    ratios, feasible = [], 0
    for inst in instances:
        opt = solve(inst, "exact").objective
        dec = model.predict(inst)
        feasible += int(dec.feasible)
        ratios.append(1.0 if opt <= 0 else dec.objective / opt)
    return {
        "mean_ratio": float(np.mean(ratios)),
        "min_ratio": float(np.min(ratios)),
        "feasible_rate": feasible / len(instances),
    }


@dataclass
class TrainResult:
    model: L2MSolver
    card: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None


def train_l2m(
    *,
    n_instances: int = 4000,
    k: int = 10,
    seed: int = 0,
    out: str | Path | None = None,
    label_solver: str = "pso",
    n_validation: int = 200,
    estimator: dict[str, Any] | None = None,
    on_label: StepProgress | None = None,
    on_epoch: EpochProgress | None = None,
) -> TrainResult:
    """Draw ``n_instances`` Town04 instances with K UAVs, label them, fit L2M, and save.

    Parameters
    ----------
    seed : int
        Seeds the training instances, the network initialisation and the batch order; the
        validation set uses ``seed + 1`` (disjoint from the training set).
    estimator : dict, optional
        Extra ``L2MSolver`` hyper-parameters (epochs, lr, ...).
    """
    if n_instances < 1:
        raise InvalidInput("instances: must be ≥ 1", details={"field": "instances"})
    if k < 1:
        raise InvalidInput("k: must be ≥ 1", details={"field": "k"})
    params = {"seed": seed, **(estimator or {})}
    model = L2MSolver(**params)
    if k > model.k_max:
        raise InvalidInput(f"k: must be ≤ k_max = {model.k_max}, got {k}", details={"field": "k"})
    instances = random_instances(seed, k, n_instances)
    labels = label_instances(instances, solver=label_solver, progress=on_label)
    model.fit(instances, labels, progress=on_epoch)
    card: dict[str, Any] = {
        "model": "l2m",
        "format_version": FORMAT_VERSION,
        "label_solver": label_solver,
        "train_instances": n_instances,
        "k_train": k,
        "seed": seed,
        "distribution": "town04 (services.allocation.town04, MRC, eta/QoM ~ U[0,1])",
        "hyper_parameters": model.get_params(),
        "final_train_loss": round(model.loss_curve_[-1], 6),
        "mean_selected_per_label": round(float(np.mean([lab.sum() for lab in labels])), 4),
    }
    if n_validation > 0:
        val = random_instances(seed + 1, k, n_validation)
        card["validation_vs_exact"] = {
            "k": k,
            "instances": n_validation,
            **{key: round(v, 6) for key, v in mean_ratio_vs_exact(model, val).items()},
        }
    path = None
    if out is not None:
        path = model.save(out, card=card)
    return TrainResult(model=model, card=card, path=path)


def train_dqn(
    *,
    episodes: int = 2000,
    k: int = 10,
    seed: int = 0,
    out: str | Path | None = None,
    n_validation: int = 200,
    max_train_s: float = 240.0,
    on_episode: EpochProgress | None = None,
) -> TrainResult:
    """Train the DQN baseline on reward only (random Town04 instances with K UAVs) and save.

    Training stops at ``episodes`` or after ``max_train_s`` CPU seconds, whichever comes first
    (the card records how many episodes ran, so a capped run is visible as such).
    """
    from services.allocation.learned.dqn import FORMAT_VERSION as DQN_FORMAT
    from services.allocation.learned.dqn import DQNSolver
    from services.allocation.learned.instances import random_instance

    if episodes < 1:
        raise InvalidInput("episodes: must be ≥ 1", details={"field": "episodes"})
    model = DQNSolver(episodes=episodes, k_train=(k,), seed=seed, max_train_s=max_train_s)
    model.fit(lambda rng, kk: random_instance(rng, kk), progress=on_episode)
    card: dict[str, Any] = {
        "model": "dqn",
        "format_version": DQN_FORMAT,
        "label_solver": None,
        "training": "reward only (weight gained / max weight), double DQN, feasibility mask",
        "episodes_requested": episodes,
        "episodes_run": model.episodes_run_,
        "k_train": k,
        "seed": seed,
        "distribution": "town04 (services.allocation.town04, MRC, eta/QoM ~ U[0,1])",
        "hyper_parameters": model.get_params(),
        "mean_return_last_200": round(float(np.mean(model.returns_[-200:])), 6),
    }
    if n_validation > 0:
        val = random_instances(seed + 1, k, n_validation)
        card["validation_vs_exact"] = {
            "k": k,
            "instances": n_validation,
            **{key: round(v, 6) for key, v in mean_ratio_vs_exact(model, val).items()},
        }
    path = model.save(out, card=card) if out is not None else None
    return TrainResult(model=model, card=card, path=path)


SET_EXACT_KS = (4, 6, 8, 10, 12, 14, 16)
SET_AUTO_KS = (24, 32)
AUTO_LABEL_OPTIONS = {"exact_below": 0, "time_limit_s": 60.0}


def set_labels(
    instances: Sequence[Instance], progress: StepProgress | None = None
) -> tuple[list[np.ndarray], int]:
    """Labels of the set-L2M mixture: the exact optimum up to K = 16, else certified ``auto``.

    ``auto`` runs without its time-limited branch-and-bound and with a time limit that never
    binds, so every label is a deterministic function of the instance (the same weights on a
    busy machine). Returns the 0/1 selections and how many ``auto`` labels were not certified
    optimal.
    """
    from services.allocation.solvers import run

    labels, unproven = [], 0
    for n, inst in enumerate(instances):
        if inst.k <= max(SET_EXACT_KS):
            dec = run(inst, "exact", {"max_uavs": inst.k})
        else:
            dec = run(inst, "auto", AUTO_LABEL_OPTIONS)
            unproven += int(dec.diagnostics["certificate"]["stopped_by"] != "optimal")
        labels.append(np.asarray(dec.selected, dtype=bool))
        if progress is not None:
            progress(n + 1, len(instances))
    return labels, unproven


def train_l2m_set(
    *,
    n_per_k: int = 300,
    n_per_big_k: int = 60,
    seed: int = 0,
    out: str | Path | None = None,
    estimator: dict[str, Any] | None = None,
    on_label: StepProgress | None = None,
    on_epoch: EpochProgress | None = None,
) -> TrainResult:
    """Draw the family mixture (`instances.mixture_instances`), label it, fit set-L2M, save.

    ``n_per_k`` instances at each K of SET_EXACT_KS (exact labels) and ``n_per_big_k`` at each
    K of SET_AUTO_KS (certified auto labels); ``seed`` seeds the instances, initialisation and
    batch order, so the same call writes the same weights.
    """
    from services.allocation.learned.instances import (
        TRAIN_DEADLINE_S,
        TRAIN_GEOMETRIES,
        TRAIN_P_SUM_W,
        mixture_instances,
    )
    from services.allocation.learned.set_l2m import FORMAT_VERSION as SET_FORMAT
    from services.allocation.learned.set_l2m import SetL2MSolver

    if n_per_k < 1 or n_per_big_k < 0:
        raise InvalidInput("instances: must be ≥ 1", details={"field": "instances"})
    instances = mixture_instances(seed, SET_EXACT_KS, n_per_k)
    if n_per_big_k:
        instances += mixture_instances(seed, SET_AUTO_KS, n_per_big_k)
    labels, unproven = set_labels(instances, progress=on_label)
    model = SetL2MSolver(**{"seed": seed, **(estimator or {})})
    model.fit(instances, labels, progress=on_epoch)
    card: dict[str, Any] = {
        "model": "l2m_set",
        "format_version": SET_FORMAT,
        "label_solver": f"exact (K <= {max(SET_EXACT_KS)}), auto {AUTO_LABEL_OPTIONS} (K in "
        f"{list(SET_AUTO_KS)})",
        "auto_labels_not_proven_optimal": unproven,
        "train_instances": len(instances),
        "k_train": {"exact": list(SET_EXACT_KS), "auto": list(SET_AUTO_KS)},
        "n_per_k": n_per_k,
        "n_per_big_k": n_per_big_k,
        "seed": seed,
        "distribution": {
            "geometries": list(TRAIN_GEOMETRIES),
            "p_sum_w_log_uniform": list(TRAIN_P_SUM_W),
            "deadline_s_uniform": list(TRAIN_DEADLINE_S),
            "weights": ["uniform", "skewed"],
            "generator": "services.allocation.families.make_instance",
        },
        "hyper_parameters": model.get_params(),
        "final_train_loss": round(model.loss_curve_[-1], 6),
    }
    path = model.save(out, card=card) if out is not None else None
    return TrainResult(model=model, card=card, path=path)  # type: ignore[arg-type]
