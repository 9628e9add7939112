"""Learning to memorize (L2M, paper §IV-B): a small MLP that imitates PSO's UAV selection.

The network scores every slot of a fixed ``K_max``-slot layout with one shared MLP (hidden units
100-72-20 as in the paper) over scale-free per-slot features plus instance aggregates
(`features.py`); unused slots are zero-padded and their logits masked. It is trained with focal
loss and AdamW on PSO's 0/1 decisions. A constraint-aware decoder turns scores into a decision
that is always feasible: slots are admitted in a preference order, each one only if the set stays
feasible under the exact minimal-power test, and the powers are the minimal powers of that test.
Because adding a feasible UAV never lowers Σ η·QoM, the decoder keeps walking past low-probability
slots: the network's job is the order, the exact test's job is feasibility. The default decoder
tries two orders, decreasing probability (the paper's) and decreasing expected gain p_k · w_k, and
keeps the better feasible set (see `decoder_orders`; measured in benchmarks/l2m_generalisation.py).

Estimator conventions follow scikit-learn: hyper-parameters in ``__init__``, learned state in
trailing-underscore attributes, ``save``/``load`` of a versioned file. Inference for one instance
runs the MLP in numpy (weights exported once), which is several times faster than a torch call
at this size.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg.lapack import dgesv

from services.allocation.learned.features import (
    FEATURE_NAMES,
    N_FEATURES,
    InstanceArrays,
    padded_features,
)
from services.allocation.learned.mlp import build_mlp, mlp_numpy, numpy_layers, restore_mlp
from services.allocation.learned.persistence import load_weights, save_weights
from services.allocation.options import L2MOptions
from services.allocation.problem import POWER_RTOL, Decision, Instance, make_decision
from services.allocation.solvers import Capabilities, Solver, register
from services.errors import InvalidInput

FORMAT_VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
SHIPPED_WEIGHTS = WEIGHTS_DIR / "l2m_k10.pt"

Progress = Callable[[int, int, float], None]
"""Called after each epoch with (epoch, epochs, mean training loss)."""


def instance_arrays(instance: Instance) -> InstanceArrays:
    """The numbers of an Instance that the features read."""
    payload = instance.payload_bits
    with np.errstate(divide="ignore", invalid="ignore"):
        residual = np.where(payload > 0, (payload - instance.pilot_bits) / payload, 0.0)
    return InstanceArrays(
        weights=instance.weights,
        lam=instance.lam,
        gains=instance.gains,
        noise_power_w=instance.noise_power_w,
        p_max_w=instance.p_max_w,
        p_sum_w=instance.p_sum_w,
        residual_frac=residual,
    )


def check_size(instance: Instance, k_max: int, solver: str) -> None:
    if instance.k > k_max:
        raise InvalidInput(
            f"uavs: solver {solver!r} was built for at most K_max = {k_max} UAVs, got "
            f"{instance.k}; use 'pso' for larger fleets",
            details={"field": "uavs", "k_max": k_max, "k": instance.k},
        )


def admission_system(instance: Instance, gamma: np.ndarray | None = None) -> tuple:
    """(A = I − D F, b = D σ², single-user powers as a list, P_max and P_sum with tolerance);
    ``gamma``: the instance's SINR targets when the caller has computed them already."""
    gains = instance.gains
    d = (instance.gamma if gamma is None else gamma) / np.diag(gains)
    a_full = -d[:, None] * gains
    a_full[np.diag_indices(instance.k)] = 1.0
    b_full = d * instance.noise_power_w
    tol = 1 + POWER_RTOL
    return a_full, b_full, b_full.tolist(), instance.p_max_w * tol, instance.p_sum_w * tol


WalkState = tuple[list[int], list[float], float]
"""(members in admission order, their minimal powers, Σ power) of a greedy walk."""


def greedy_admit(
    instance: Instance,
    order: Sequence[int],
    *,
    start: WalkState | None = None,
    history: list[tuple[int, WalkState]] | None = None,
    system: tuple | None = None,
    cache: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """`admit_walk` as arrays: (selected (K,) bool, minimal power_w (K,))."""
    state = admit_walk(instance, order, start=start, history=history, system=system, cache=cache)
    return state_arrays(instance, state)


def state_arrays(instance: Instance, state: WalkState) -> tuple[np.ndarray, np.ndarray]:
    """(selected (K,) bool, minimal power_w (K,)) of a walk's final state."""
    members, best, _ = state
    selected = np.zeros(instance.k, dtype=bool)
    power_w = np.zeros(instance.k)
    if members:
        selected[members] = True
        power_w[members] = np.minimum(best, instance.p_max_w)
    return selected, power_w


def admit_walk(
    instance: Instance,
    order: Sequence[int],
    *,
    start: WalkState | None = None,
    history: list[tuple[int, WalkState]] | None = None,
    system: tuple | None = None,
    cache: dict | None = None,
) -> WalkState:
    """Walk ``order`` and keep each UAV whose addition leaves the set feasible (exact test).

    Same test as ``feasibility.min_power`` (minimal powers from (I − D F) p = D σ² 1, positive and
    within P_max and P_sum), with the K × K system built once, so one admission costs one small
    dense solve instead of rebuilding the instance's arrays: about 10× faster at K = 10, which is
    what keeps L2M under a millisecond. Returns the final (members, minimal powers, Σ power).
    ``start`` resumes from a feasible state; ``history`` receives (position in ``order``, state
    just before) for every admission, so a caller can re-walk the tail without one member;
    ``system`` is `admission_system`'s tuple, built once for many walks of one instance;
    ``cache`` (a dict, per instance) remembers each tested set's outcome, so walks that meet the
    same set (set-L2M's re-walks) solve it once.
    """
    a_full, b_full, p_alone, p_max, p_sum = system or admission_system(instance)
    cap = min(p_max, p_sum)
    members, best, used = (
        ([], [], 0.0) if start is None else (list(start[0]), list(start[1]), start[2])
    )
    for pos, i in enumerate(order):
        i = int(i)
        # Minimal powers only grow when a UAV joins, so the new sum is at least the current sum
        # plus the newcomer's single-user power: a free, exact rejection before any solve.
        if p_alone[i] > cap or used + p_alone[i] > p_sum:
            continue
        if not members:
            if history is not None:
                history.append((pos, (members, best, used)))
            members, best, used = [i], [p_alone[i]], p_alone[i]
            continue
        idx = [*members, i]
        if cache is None:
            pl = _min_power(a_full, b_full, idx, p_max, p_sum)
        else:
            key = frozenset(idx)
            if key not in cache:
                found = _min_power(a_full, b_full, idx, p_max, p_sum)
                cache[key] = None if found is None else dict(zip(idx, found, strict=True))
            hit = cache[key]
            pl = None if hit is None else [hit[j] for j in idx]
        if pl is not None:
            total = sum(pl)
            if history is not None:
                history.append((pos, (members, best, used)))
            members, best, used = idx, pl, total
    return members, best, used


def _min_power(
    a_full: np.ndarray, b_full: np.ndarray, idx: list[int], p_max: float, p_sum: float
) -> list[float] | None:
    """The minimal powers of set ``idx`` (in its order), or None where the set is infeasible."""
    _, _, p, info = dgesv(a_full[idx][:, idx], b_full[idx])
    if info != 0:
        return None
    pl = p.tolist()
    if min(pl) >= 0.0 and max(pl) <= p_max and sum(pl) <= p_sum:  # False for NaN too
        return pl
    return None


DECODERS = ("proba", "expected", "best")


def decode(
    instance: Instance,
    scores: np.ndarray,
    *,
    orders: Sequence[np.ndarray] | None = None,
    **diagnostics: Any,
) -> Decision:
    """Constraint-aware decoder: admit UAVs in a preference order while the exact test passes.

    Parameters
    ----------
    scores : np.ndarray, shape (K,)
        Higher means more wanted (probabilities, Q-values, relaxed x, ...); reported as ``x``.
    orders : sequence of index arrays, optional
        Candidate admission orders (default: decreasing ``scores``). Each one is decoded and the
        decision with the largest objective kept; every candidate is feasible by construction.
    """
    scores = np.asarray(scores, dtype=float)
    if orders is None:
        orders = [np.argsort(-scores, kind="stable")]
    w = instance.weights
    best_sel, best_p, best_val, best_n = None, None, -1.0, 0
    seen: list[list[int]] = []
    for n, order in enumerate(orders):
        # a zero-weight UAV adds nothing and would only spend power and cause interference
        walk = [int(i) for i in order if w[i] > 0]
        if walk in seen:  # the same walk admits the same set: decode it once
            continue
        seen.append(walk)
        sel, p = greedy_admit(instance, walk)
        val = float(w[sel].sum())
        if val > best_val:
            best_sel, best_p, best_val, best_n = sel, p, val, n
    return make_decision(
        instance, best_sel, best_p, x=scores, diagnostics={**diagnostics, "order_used": best_n}
    )


def decoder_orders(proba: np.ndarray, weights: np.ndarray, decoder: str) -> list[np.ndarray]:
    """Admission orders of the L2M decoder.

    ``proba``: decreasing predicted probability (the paper's decoder). ``expected``: decreasing
    expected gain p_k · w_k, which puts a likely-but-light UAV behind a slightly less likely
    heavy one (on Town04 this alone lifts K = 20 from ≈ 99.1 % to ≈ 99.4 % of the optimum).
    ``best``: decode both and keep the better one (twice the exact tests, still < 1 ms).
    """
    by_p = np.argsort(-proba, kind="stable")
    by_e = np.argsort(-(proba * weights), kind="stable")
    if decoder == "proba":
        return [by_p]
    if decoder == "expected":
        return [by_e]
    return [by_e, by_p]


def _as_label(label: Any, k: int) -> np.ndarray:
    sel = getattr(label, "selected", label)
    arr = np.asarray(sel, dtype=float).reshape(-1)
    if arr.shape[0] != k:
        raise InvalidInput(
            f"labels: expected {k} values for an instance with {k} UAVs, got {arr.shape[0]}",
            details={"field": "labels"},
        )
    return arr


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run torch with ``n`` intra-op threads, then restore.

    Why: these networks are tiny, and on a small shared machine torch's default thread pool spends
    more time synchronising than computing (measured: DQN training ≈ 10× slower with 2 threads
    under load). One thread also makes training bit-for-bit reproducible.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def focal_loss(logits: Any, targets: Any, mask: Any, gamma: float) -> Any:
    """Mean binary focal loss over real (unmasked) slots; gamma = 0 is cross-entropy."""
    import torch

    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = torch.exp(-bce)
    loss = (1.0 - p_t) ** gamma * bce
    return (loss * mask).sum() / mask.sum().clamp(min=1.0)


class L2MSolver:
    """L2M estimator: ``fit(instances, labels)``, ``predict(instance) -> Decision``.

    Parameters
    ----------
    k_max : int
        Number of slots; instances with more UAVs are refused.
    hidden : tuple of int
        Hidden widths of the shared per-slot MLP (paper: 100, 72, 20).
    focal_gamma : float
        Focusing parameter of the focal loss.
    lr, weight_decay : float
        AdamW step size and decoupled weight decay.
    epochs, batch_size : int
        Passes over the training set and instances per mini-batch.
    seed : int
        Seeds weight initialisation and batch order (training is reproducible on CPU).
    decoder : {"best", "expected", "proba"}
        Admission order(s) of the constraint-aware decoder (see `decoder_orders`).
    """

    def __init__(
        self,
        k_max: int = 20,
        hidden: Sequence[int] = (100, 72, 20),
        focal_gamma: float = 2.0,
        lr: float = 3e-3,
        weight_decay: float = 1e-4,
        epochs: int = 60,
        batch_size: int = 128,
        seed: int = 0,
        decoder: str = "best",
    ) -> None:
        if decoder not in DECODERS:
            raise InvalidInput(
                f"decoder: must be one of {DECODERS}, got {decoder!r}", details={"field": "decoder"}
            )
        self.decoder = decoder
        self.k_max = int(k_max)
        self.hidden = tuple(int(h) for h in hidden)
        self.focal_gamma = float(focal_gamma)
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.epochs = int(epochs)
        self.batch_size = int(batch_size)
        self.seed = int(seed)

    # --- hyper-parameters -----------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        return {
            "k_max": self.k_max,
            "hidden": list(self.hidden),
            "focal_gamma": self.focal_gamma,
            "lr": self.lr,
            "weight_decay": self.weight_decay,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "seed": self.seed,
            "decoder": self.decoder,
        }

    # --- data -----------------------------------------------------------------------------
    def _raw(self, instances: Sequence[Instance]) -> tuple[np.ndarray, np.ndarray]:
        feats = np.zeros((len(instances), self.k_max, N_FEATURES), dtype=np.float32)
        masks = np.zeros((len(instances), self.k_max), dtype=bool)
        for n, inst in enumerate(instances):
            check_size(inst, self.k_max, "l2m")
            feats[n], masks[n] = padded_features(instance_arrays(inst), self.k_max)
        return feats, masks

    def _normalise(self, feats: np.ndarray, masks: np.ndarray) -> np.ndarray:
        z = (feats - self.feature_mean_) / self.feature_std_
        z[~masks] = 0.0
        return z.astype(np.float32)

    # --- training -------------------------------------------------------------------------
    def fit(
        self,
        instances: Sequence[Instance],
        labels: Sequence[Any],
        *,
        progress: Progress | None = None,
    ) -> L2MSolver:
        """Train on instances and their 0/1 selections (arrays (K,) or Decisions)."""
        with torch_threads(1):
            return self._fit(instances, labels, progress)

    def _fit(
        self, instances: Sequence[Instance], labels: Sequence[Any], progress: Progress | None
    ) -> L2MSolver:
        import torch

        if len(instances) == 0 or len(instances) != len(labels):
            raise InvalidInput(
                f"labels: need one label per instance, got {len(labels)} for {len(instances)}",
                details={"field": "labels"},
            )
        feats, masks = self._raw(instances)
        y = np.zeros(masks.shape, dtype=np.float32)
        for n, (inst, lab) in enumerate(zip(instances, labels, strict=True)):
            y[n, : inst.k] = _as_label(lab, inst.k)
        active = feats[masks]
        self.feature_mean_ = active.mean(axis=0).astype(np.float32)
        std = active.std(axis=0)
        self.feature_std_ = np.where(std > 1e-6, std, 1.0).astype(np.float32)
        z = self._normalise(feats, masks)

        gen = torch.Generator().manual_seed(self.seed)
        torch.manual_seed(self.seed)
        model = build_mlp(N_FEATURES, self.hidden)
        opt = torch.optim.AdamW(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(self.epochs, 1))
        zt, yt, mt = (
            torch.from_numpy(z),
            torch.from_numpy(y),
            torch.from_numpy(masks.astype(np.float32)),
        )
        n = zt.shape[0]
        self.loss_curve_: list[float] = []
        for epoch in range(self.epochs):
            model.train()
            perm = torch.randperm(n, generator=gen)
            total, count = 0.0, 0
            for start in range(0, n, self.batch_size):
                idx = perm[start : start + self.batch_size]
                logits = model(zt[idx]).squeeze(-1)
                loss = focal_loss(logits, yt[idx], mt[idx], self.focal_gamma)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
                count += len(idx)
            sched.step()
            self.loss_curve_.append(total / count)
            if progress is not None:
                progress(epoch + 1, self.epochs, self.loss_curve_[-1])
        model.eval()
        self.model_ = model
        self.n_train_ = int(n)
        self._export_numpy()
        return self

    def loss(self, instances: Sequence[Instance], labels: Sequence[Any]) -> float:
        """Mean focal loss of the current model on a labelled set (for checks and reports)."""
        import torch

        self._check_fitted()
        feats, masks = self._raw(instances)
        y = np.zeros(masks.shape, dtype=np.float32)
        for n, (inst, lab) in enumerate(zip(instances, labels, strict=True)):
            y[n, : inst.k] = _as_label(lab, inst.k)
        z = torch.from_numpy(self._normalise(feats, masks))
        with torch.no_grad():
            logits = self.model_(z).squeeze(-1)
            loss = focal_loss(
                logits,
                torch.from_numpy(y),
                torch.from_numpy(masks.astype(np.float32)),
                self.focal_gamma,
            )
        return float(loss)

    # --- inference ------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise InvalidInput("l2m: model is not fitted; call fit() or load()")

    def _export_numpy(self) -> None:
        self.numpy_layers_ = numpy_layers(self.model_)

    def _logits_numpy(self, z: np.ndarray) -> np.ndarray:
        return mlp_numpy(self.numpy_layers_, z)

    def predict_proba(self, instance: Instance) -> np.ndarray:
        """Predicted probability that PSO selects each UAV, shape (K,)."""
        self._check_fitted()
        check_size(instance, self.k_max, "l2m")
        feats, mask = padded_features(instance_arrays(instance), self.k_max)
        z = self._normalise(feats[None], mask[None])[0]
        logits = self._logits_numpy(z)
        logits = np.where(mask, logits, -np.inf)
        with np.errstate(over="ignore"):  # exp(large) = inf gives probability 0, as it should
            return (1.0 / (1.0 + np.exp(-logits)))[: instance.k]

    def predict_proba_batch(self, instances: Sequence[Instance]) -> list[np.ndarray]:
        """Batched torch forward for many instances; list of (K_n,) probabilities."""
        import torch

        self._check_fitted()
        feats, masks = self._raw(instances)
        z = torch.from_numpy(self._normalise(feats, masks))
        with torch.no_grad():
            logits = self.model_(z).squeeze(-1).numpy()
        logits = np.where(masks, logits, -np.inf)
        proba = 1.0 / (1.0 + np.exp(-logits))
        return [proba[n, : inst.k] for n, inst in enumerate(instances)]

    def predict(self, instance: Instance) -> Decision:
        """A feasible decision: decoder over the predicted probabilities."""
        proba = self.predict_proba(instance)
        orders = decoder_orders(proba, instance.weights, self.decoder)
        return decode(instance, proba, orders=orders, model="l2m", decoder=self.decoder)

    # --- persistence ----------------------------------------------------------------------
    def save(self, path: str | Path, *, card: dict[str, Any] | None = None) -> Path:
        """Write a versioned torch file (state dict, hyper-parameters, normalisation).

        With ``card``, also writes ``<path>.json`` next to it: a human-readable model card.
        """
        import torch

        self._check_fitted()
        blob = {
            "format": "laqa-l2m",
            "format_version": FORMAT_VERSION,
            "params": self.get_params(),
            "feature_names": list(FEATURE_NAMES),
            "feature_mean": torch.from_numpy(self.feature_mean_.copy()),
            "feature_std": torch.from_numpy(self.feature_std_.copy()),
            "state_dict": self.model_.state_dict(),
            "n_train": self.n_train_,
            "loss_curve": list(getattr(self, "loss_curve_", [])),
        }
        return save_weights(path, blob, card=card)

    @classmethod
    def load(cls, path: str | Path) -> L2MSolver:
        """Read a file written by ``save``; refuses other formats and versions clearly."""
        blob = load_weights(
            path,
            fmt="laqa-l2m",
            label="L2M",
            version=FORMAT_VERSION,
            retrain_hint=f"this LAQA reads version {FORMAT_VERSION}; retrain with `laqa train-l2m`",
        )
        if list(blob["feature_names"]) != list(FEATURE_NAMES):
            raise InvalidInput(
                f"weights: {path} was trained on other features; retrain with `laqa train-l2m`",
                details={"field": "weights"},
            )
        est = cls(**blob["params"])
        est.feature_mean_ = blob["feature_mean"].numpy().astype(np.float32)
        est.feature_std_ = blob["feature_std"].numpy().astype(np.float32)
        est.model_ = restore_mlp(blob["state_dict"], N_FEATURES, est.hidden)
        est.n_train_ = int(blob["n_train"])
        est.loss_curve_ = list(blob.get("loss_curve", []))
        est._export_numpy()
        return est


@functools.lru_cache(maxsize=1)
def shipped_model() -> L2MSolver:
    """The trained weights shipped in the repository, loaded once on first use."""
    return L2MSolver.load(SHIPPED_WEIGHTS)


@register
class L2M(Solver):
    """L2M with the shipped K = 10 weights; always feasible (exact-test decoder)."""

    name = "l2m"
    summary = "Learning to memorize (§IV-B): MLP imitating PSO, exact-test decoder."
    Options = L2MOptions
    capabilities = Capabilities(max_k=20, learned=True)

    def prepare(self) -> None:
        shipped_model()  # weights (and torch) load once, outside solve_time_s

    def solve(self, problem: Instance, options: L2MOptions) -> Decision:
        return solve_l2m(problem, {"decoder": options.decoder})


def solve_l2m(instance: Instance, options: dict[str, Any]) -> Decision:
    """L2M with the shipped weights; option ``decoder`` ("best", "expected" or "proba")."""
    decoder = options.get("decoder", "best")
    if decoder not in DECODERS:
        raise InvalidInput(
            f"options.decoder: must be one of {DECODERS}, got {decoder!r}",
            details={"field": "decoder"},
        )
    model = shipped_model()
    if instance.k == 0:
        return make_decision(instance, np.zeros(0, dtype=bool), np.zeros(0))
    proba = model.predict_proba(instance)
    orders = decoder_orders(proba, instance.weights, decoder)
    return decode(instance, proba, orders=orders, model="l2m", decoder=decoder)
