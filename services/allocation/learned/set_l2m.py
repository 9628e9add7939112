"""A permutation-invariant L2M (``l2m_set``): a set encoder with interference-biased attention.

Why a second L2M: the paper's L2M (`l2m.py`) scores each UAV from its own features plus a few
instance averages, trained on one distribution; on families it never saw it averaged 0.89 of the
optimum with a worst case of 0.36. This one sees every pair: each UAV attends to every other one
with a bias learned from the pair's coupling (how much power each would have to add for the
other), so "these two cannot share the channel" is visible to the network, not only averages.

Network (torch for training, NumPy for inference and for the weights file, so serving never
imports torch; both in this module and checked equal):
node features x_i (the scale-free slot features of `features.py`) → MLP → h_i ∈ R^d; then
``layers`` rounds of h_i ← h_i + ReLU(W [h_i, Σ_j α_ij (V h_j + U e_ij), mean_j h_j]) with
α_i· = softmax_j(q_i·k_j / √d + b·e_ij) over the other UAVs; then a linear logit. Nothing
depends on the UAVs' order or count, so one set of weights serves any K.

Pair features e_ij (j's effect on i, all scale-free): ln(1 + γ_j I_ij / H_j) (i's extra power, as
a share of its single-user power, when j sends at its own single-user power), the same for i on
j, and ln(1 + a_ij a_ji) with a_ij = γ_i I_ij / H_i (a product ≥ 1 makes the pair infeasible at
any power).

The decoder is L2M's (`l2m.decode`, here `decode_walks`): admission in predicted order under the
exact minimal-power test, so every decision is feasible by construction. ``refine`` then
re-walks the winning order without each UAV it admitted (drop-one and refill, up to 3 rounds):
where interference lets only a few UAVs in, one early wrong pick blocks the rest, and this
undoes it at a few more exact tests. Where the network's order is confidently wrong, no
drop-one fixes it (``refine``'s worst on held-out ``clustered`` at T = 60 s: 0.58 of the
optimum), so the default, ``ensemble``, refines four walks, the network's two orders and the
classic w/p⁰ and w orders (`classic_orders`), and keeps the best; it stops as soon as a walk
reaches Σ w of the UAVs that fit alone, a bound no set exceeds (benchmarks/l2m_families.py
reports every decoder).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg.lapack import dgesv

from services.allocation.learned.features import FEATURE_NAMES, N_FEATURES, slot_features
from services.allocation.learned.l2m import (
    WalkState,
    admission_system,
    decoder_orders,
    instance_arrays,
    state_arrays,
    torch_threads,
)
from services.allocation.learned.persistence import load_arrays, save_arrays
from services.allocation.options import SetL2MOptions
from services.allocation.problem import Decision, Instance, make_decision
from services.allocation.solvers import Capabilities, Solver, register
from services.errors import InvalidInput

FORMAT = "laqa-l2m-set"
FORMAT_VERSION = 2  # 1: a torch file; 2: NumPy .npz (serving never imports torch)
SHIPPED_WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "l2m_set.npz"
MAX_K = 200
PAIR_NAMES = ("extra_power_in", "extra_power_out", "mutual_coupling")
N_PAIR = len(PAIR_NAMES)
_PAIR_CLIP = 20.0
SCALERS = ("node_mean", "node_std", "pair_mean", "pair_std")

DECODERS = ("ensemble", "refine", "best", "expected", "proba")
Progress = Callable[[int, int, float], None]


def pair_features(instance: Instance, gamma: np.ndarray | None = None) -> np.ndarray:
    """Scale-free coupling of every ordered pair (module doc), shape (K, K, N_PAIR), float32.

    ``gamma``: the instance's SINR targets when the caller has them. A NaN (0 · ∞, a hopeless
    UAV) counts as e^20 − 1 before the logarithm and an infinity as 20, the clip.
    """
    gains = np.asarray(instance.gains, dtype=float)
    k = gains.shape[0]
    h = np.diagonal(gains)
    gamma = np.asarray(instance.gamma if gamma is None else gamma, dtype=float)
    out = np.empty((k, k, N_PAIR))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = gamma[:, None] * gains / h[:, None]  # a_ij = γ_i I_ij / H_i
        np.multiply(gains, gamma / h, out=out[..., 0])  # γ_j I_ij / H_j
        out[..., 1] = out[..., 0].T
        np.multiply(a, a.T, out=out[..., 2])
        bad = np.isnan(out)
        if bad.any():
            out[bad] = _PAIR_CLIP
        np.log1p(out, out=out)
    np.minimum(out, _PAIR_CLIP, out=out)
    out.reshape(k * k, N_PAIR)[:: k + 1] = 0.0
    return out.astype(np.float32)


def node_features(instance: Instance) -> np.ndarray:
    """Per-UAV features (`features.slot_features`), shape (K, N_FEATURES)."""
    return slot_features(instance_arrays(instance))


def build_network(n_node: int, n_pair: int, dim: int, layers: int) -> Any:
    """The torch set encoder (module doc); forward(x (B,K,F), e (B,K,K,E), mask (B,K)) → logits."""
    import torch
    from torch import nn

    class SetNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.embed = nn.Sequential(nn.Linear(n_node, dim), nn.ReLU(), nn.Linear(dim, dim))
            self.q = nn.ModuleList(nn.Linear(dim, dim, bias=False) for _ in range(layers))
            self.k = nn.ModuleList(nn.Linear(dim, dim, bias=False) for _ in range(layers))
            self.v = nn.ModuleList(nn.Linear(dim, dim) for _ in range(layers))
            self.u = nn.ModuleList(nn.Linear(n_pair, dim, bias=False) for _ in range(layers))
            self.b = nn.ModuleList(nn.Linear(n_pair, 1, bias=False) for _ in range(layers))
            self.mix = nn.ModuleList(nn.Linear(3 * dim, dim) for _ in range(layers))
            self.head = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, 1))

        def forward(self, x: Any, e: Any, mask: Any) -> Any:
            k = x.shape[1]
            eye = torch.eye(k, dtype=torch.bool)
            other = mask[:, None, :] & mask[:, :, None] & ~eye  # (B, K, K): j ≠ i, both real
            n_real = mask.sum(dim=1, keepdim=True).clamp(min=1).unsqueeze(-1)
            h = self.embed(x)
            for li in range(len(self.q)):
                s = self.q[li](h) @ self.k[li](h).transpose(1, 2) / dim**0.5
                s = s + self.b[li](e).squeeze(-1)
                s = s.masked_fill(~other, -1e9)
                alpha = torch.softmax(s, dim=-1) * other.any(-1, keepdim=True)
                msg = alpha @ self.v[li](h) + (alpha.unsqueeze(-1) * self.u[li](e)).sum(2)
                pooled = (h * mask.unsqueeze(-1)).sum(1, keepdim=True) / n_real
                ctx = torch.cat([h, msg, pooled.expand_as(h)], dim=-1)
                h = h + torch.relu(self.mix[li](ctx))
            return self.head(h).squeeze(-1)

    return SetNet()


def numpy_params(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Weights for `forward_numpy`: float64, every matrix transposed once (``x @ W``)."""
    out = {}
    for name, t in state.items():
        a = np.asarray(t, dtype=np.float64)
        out[name] = np.ascontiguousarray(a.T) if a.ndim == 2 else a
    return out


def fused_params(p: dict[str, np.ndarray], layers: int) -> dict[str, np.ndarray]:
    """`numpy_params` regrouped for `forward_numpy`: in each round, the four maps that read h
    (query, key, value, the mix layer's h block) are one (d, 4d) matrix, and the pair biases
    of all rounds one (N_PAIR, layers) matrix, so a round costs a few matmuls, not a dozen."""
    dim = p["embed.2.weight"].shape[1]
    out = {n: v for n, v in p.items() if n.startswith(("embed.", "head."))}
    out["b"] = np.concatenate([p[f"b.{li}.weight"] for li in range(layers)], axis=1)
    for li in range(layers):
        mix = p[f"mix.{li}.weight"]
        parts = [p[f"q.{li}.weight"], p[f"k.{li}.weight"], p[f"v.{li}.weight"], mix[:dim]]
        out[f"h.{li}"] = np.ascontiguousarray(np.concatenate(parts, axis=1))
        out[f"hb.{li}"] = np.concatenate([np.zeros(3 * dim), p[f"mix.{li}.bias"]])
        out[f"vb.{li}"] = p[f"v.{li}.bias"]
        out[f"u.{li}"] = p[f"u.{li}.weight"]
        out[f"msg.{li}"] = np.ascontiguousarray(mix[dim : 2 * dim])
        out[f"mean.{li}"] = np.ascontiguousarray(mix[2 * dim :])
    return out


def forward_numpy(
    f: dict[str, np.ndarray], layers: int, x: np.ndarray, e: np.ndarray
) -> np.ndarray:
    """The network's logits for one instance, in NumPy: x (K, F), e (K, K, E) → (K,).

    ``f`` from `fused_params`. The torch module's arithmetic, regrouped for small K: the pair
    terms are contracted with α before their linear maps (Σ_j α_ij U e_ij = U Σ_j α_ij e_ij),
    the mix layer's input blocks are separate matmuls instead of a concatenation, and the maps
    that share an input are one matmul.
    """
    k, dim = x.shape[0], f["embed.2.weight"].shape[1]
    h = np.maximum(x @ f["embed.0.weight"] + f["embed.0.bias"], 0.0)
    h = h @ f["embed.2.weight"] + f["embed.2.bias"]
    e = np.ascontiguousarray(e)
    bias = (e.reshape(k * k, -1) @ f["b"]).reshape(k, k, layers)
    scale = dim**-0.5
    for li in range(layers):
        hw = h @ f[f"h.{li}"] + f[f"hb.{li}"]  # [q | k | v | mix·h + mix bias]
        if k > 1:
            s = hw[:, :dim] @ hw[:, dim : 2 * dim].T
            s *= scale
            s += bias[:, :, li]
            s.reshape(-1)[:: k + 1] = -np.inf  # no UAV attends to itself
            s -= s.max(axis=1, keepdims=True)
            np.exp(s, out=s)
            s /= s.sum(axis=1, keepdims=True)
        else:
            s = np.zeros((k, k))
        pair = np.matmul(s[:, None, :], e)[:, 0, :]  # Σ_j α_ij e_ij, (K, E)
        msg = s @ (hw[:, 2 * dim : 3 * dim] + f[f"vb.{li}"]) + pair @ f[f"u.{li}"]
        z = hw[:, 3 * dim :] + msg @ f[f"msg.{li}"]
        z += (h.sum(axis=0) / k) @ f[f"mean.{li}"]
        h = h + np.maximum(z, 0.0)
    hidden = np.maximum(h @ f["head.0.weight"] + f["head.0.bias"], 0.0)
    return (hidden @ f["head.2.weight"] + f["head.2.bias"])[:, 0]


class SetL2MSolver:
    """Set-encoder L2M estimator: ``fit(instances, labels)``, ``predict(instance) -> Decision``.

    Instances may have any K (training mixes sizes). Hyper-parameters: ``dim`` (width),
    ``layers`` (attention rounds), ``lr``/``weight_decay`` (AdamW), ``epochs``, ``batch_size``,
    ``seed`` (initialisation and batch order: training is reproducible on CPU), ``decoder``.
    """

    def __init__(
        self,
        dim: int = 32,
        layers: int = 2,
        lr: float = 3e-3,
        weight_decay: float = 1e-4,
        epochs: int = 40,
        batch_size: int = 64,
        seed: int = 0,
        decoder: str = "ensemble",
    ) -> None:
        if decoder not in DECODERS:
            raise InvalidInput(
                f"decoder: must be one of {DECODERS}, got {decoder!r}", details={"field": "decoder"}
            )
        self.dim, self.layers = int(dim), int(layers)
        self.lr, self.weight_decay = float(lr), float(weight_decay)
        self.epochs, self.batch_size, self.seed = int(epochs), int(batch_size), int(seed)
        self.decoder = decoder

    def get_params(self) -> dict[str, Any]:
        return {
            "dim": self.dim,
            "layers": self.layers,
            "lr": self.lr,
            "weight_decay": self.weight_decay,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "seed": self.seed,
            "decoder": self.decoder,
        }

    # --- training -------------------------------------------------------------------------
    def fit(
        self,
        instances: Sequence[Instance],
        labels: Sequence[np.ndarray],
        *,
        progress: Progress | None = None,
    ) -> SetL2MSolver:
        """Train on instances (any K) and their 0/1 selections (K,) each."""
        if len(instances) == 0 or len(instances) != len(labels):
            raise InvalidInput(
                f"labels: need one label per instance, got {len(labels)} for {len(instances)}",
                details={"field": "labels"},
            )
        xs = [node_features(i) for i in instances]
        es = [pair_features(i) for i in instances]
        self._fit_scaler(xs, es)
        with torch_threads(1):
            self._train(xs, es, [np.asarray(lab, dtype=np.float32) for lab in labels], progress)
        self.n_train_ = len(instances)
        return self

    def _fit_scaler(self, xs: list[np.ndarray], es: list[np.ndarray]) -> None:
        nodes = np.concatenate(xs)
        pairs = np.concatenate([e[~np.eye(e.shape[0], dtype=bool)] for e in es if e.shape[0] > 1])
        self.node_mean_, self.node_std_ = _moments(nodes)
        self.pair_mean_, self.pair_std_ = _moments(pairs)

    def _scaled(self, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (x - self.node_mean_) / self.node_std_, (e - self.pair_mean_) / self.pair_std_

    def _scaled64(self, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nm, ns, pm, ps = self.scalers_np_
        return (x - nm) / ns, (e - pm) / ps

    def _batches(
        self, xs: list[np.ndarray], es: list[np.ndarray], ys: list[np.ndarray]
    ) -> list[tuple[Any, ...]]:
        """Padded tensors, one tuple per mini-batch of equal-K instances (x, e, mask, y)."""
        import torch

        by_k: dict[int, list[int]] = {}
        for n, x in enumerate(xs):
            by_k.setdefault(x.shape[0], []).append(n)
        out = []
        for k in sorted(by_k):
            idx = by_k[k]
            for s in range(0, len(idx), self.batch_size):
                part = idx[s : s + self.batch_size]
                sc = [self._scaled(xs[n], es[n]) for n in part]
                out.append(
                    (
                        torch.from_numpy(np.stack([a for a, _ in sc]).astype(np.float32)),
                        torch.from_numpy(np.stack([b for _, b in sc]).astype(np.float32)),
                        torch.ones((len(part), k), dtype=torch.bool),
                        torch.from_numpy(np.stack([ys[n] for n in part])),
                    )
                )
        return out

    def _train(
        self,
        xs: list[np.ndarray],
        es: list[np.ndarray],
        ys: list[np.ndarray],
        progress: Progress | None,
    ) -> None:
        import torch

        torch.manual_seed(self.seed)
        gen = torch.Generator().manual_seed(self.seed)
        net = build_network(N_FEATURES, N_PAIR, self.dim, self.layers)
        opt = torch.optim.AdamW(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(self.epochs, 1))
        batches = self._batches(xs, es, ys)
        self.loss_curve_: list[float] = []
        for epoch in range(self.epochs):
            net.train()
            total, count = 0.0, 0
            for b in torch.randperm(len(batches), generator=gen).tolist():
                x, e, mask, y = batches[b]
                logits = net(x, e, mask)
                loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, y)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * y.numel()
                count += y.numel()
            sched.step()
            self.loss_curve_.append(total / count)
            if progress is not None:
                progress(epoch + 1, self.epochs, self.loss_curve_[-1])
        net.eval()
        self.state_ = {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}
        self._export()

    def _export(self) -> None:
        self.params_np_ = fused_params(numpy_params(self.state_), self.layers)
        self.scalers_np_ = tuple(
            np.asarray(getattr(self, n + "_"), dtype=np.float64) for n in SCALERS
        )

    # --- inference ------------------------------------------------------------------------
    def predict_proba(self, instance: Instance, gamma: np.ndarray | None = None) -> np.ndarray:
        """Predicted probability that each UAV is in the optimal set, shape (K,) (``gamma``:
        the instance's SINR targets when the caller has them)."""
        if not hasattr(self, "params_np_"):
            raise InvalidInput("l2m_set: model is not fitted; call fit() or load()")
        if instance.k == 0:
            return np.zeros(0)
        x, e = self._scaled64(node_features(instance), pair_features(instance, gamma))
        logits = forward_numpy(self.params_np_, self.layers, x, e)
        with np.errstate(over="ignore"):
            return 1.0 / (1.0 + np.exp(-logits))

    def predict(
        self,
        instance: Instance,
        decoder: str | None = None,
        refine_members: int = 16,
        refine_passes: int = 3,
    ) -> Decision:
        """A feasible decision: the exact-test decoder over the predicted probabilities."""
        decoder = decoder or self.decoder
        if instance.k == 0:
            return make_decision(instance, np.zeros(0, dtype=bool), np.zeros(0))
        gamma = instance.gamma  # computed once for the features, orders and walks
        proba = self.predict_proba(instance, gamma)
        refined = decoder in ("ensemble", "refine")
        orders = decoder_orders(proba, instance.weights, "best" if refined else decoder)
        if decoder == "ensemble":
            orders += classic_orders(instance, gamma)
        members = refine_members if refined else 0
        sel, power, diag = decode_walks(
            instance,
            orders,
            members,
            refine_passes,
            refine_each=decoder == "ensemble",
            gamma=gamma,
        )
        return make_decision(
            instance,
            sel,
            power,
            x=proba,
            diagnostics={"model": "l2m_set", "decoder": decoder, **diag},
        )

    # --- persistence ----------------------------------------------------------------------
    def save(self, path: str | Path, *, card: dict[str, Any] | None = None) -> Path:
        """Versioned NumPy ``.npz`` (float32 state and scalers; hyper-parameters, feature names
        and the loss curve as JSON); ``card`` → ``.json``. The same model writes the same bytes."""
        arrays = {"state/" + n: np.asarray(t, dtype=np.float32) for n, t in self.state_.items()}
        for name in SCALERS:
            arrays["scaler/" + name] = np.asarray(getattr(self, name + "_"), dtype=np.float32)
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "params": self.get_params(),
            "feature_names": list(FEATURE_NAMES),
            "pair_names": list(PAIR_NAMES),
            "n_train": self.n_train_,
            "loss_curve": [float(v) for v in self.loss_curve_],
        }
        return save_arrays(path, arrays, meta, card=card)

    @classmethod
    def load(cls, path: str | Path) -> SetL2MSolver:
        """Read a file written by ``save``; refuses other formats, versions and features."""
        meta, arrays = load_arrays(
            path,
            fmt=FORMAT,
            label="set-L2M",
            version=FORMAT_VERSION,
            retrain_hint=f"this LAQA reads version {FORMAT_VERSION}; retrain with `laqa train-l2m`",
        )
        if meta.get("feature_names") != list(FEATURE_NAMES) or meta.get("pair_names") != list(
            PAIR_NAMES
        ):
            raise InvalidInput(
                f"weights: {path} was trained on other features; retrain with `laqa train-l2m`",
                details={"field": "weights"},
            )
        est = cls(**meta["params"])
        for name in SCALERS:
            setattr(est, name + "_", arrays["scaler/" + name])
        est.state_ = {n[6:]: a for n, a in arrays.items() if n.startswith("state/")}
        est.n_train_ = int(meta["n_train"])
        est.loss_curve_ = list(meta.get("loss_curve", []))
        est._export()
        return est


def classic_orders(instance: Instance, gamma: np.ndarray | None = None) -> list[np.ndarray]:
    """The two robust constructive orders: value per interference-free power w_k / p⁰_k
    (p⁰_k = γ_k σ² / H_k) and value alone, both decreasing (stable, so ties keep index order).

    ``gamma``: the instance's SINR targets when the caller has them. A ratio past the float
    range counts as the largest float (ties among such UAVs keep index order)."""
    w = instance.weights
    gamma = instance.gamma if gamma is None else gamma
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        p0 = gamma * instance.noise_power_w / np.diagonal(instance.gains)
        ratio = np.where(p0 > 0, w / p0, np.inf)
    # w ≥ 0 and p0 ≥ 0, so the only NaN is 0/0-like: it reads 0 (as `np.nan_to_num` would)
    ratio = np.minimum(np.fmax(ratio, 0.0), np.finfo(float).max)
    return [np.argsort(-ratio, kind="stable"), np.argsort(-w, kind="stable")]


class _Walks:
    """The exact-test walks of one instance (`l2m.admit_walk`'s rule), with one shared cache.

    Why not `admit_walk` itself: the decoder runs dozens of walks per instance, so the constant
    per admission is the cost. Here a tested set's submatrix is gathered with ``take`` (a fifth
    of the cost of fancy indexing, the same numbers into the same LAPACK ``dgesv``), and a walk
    given a value to ``beat`` stops as soon as it cannot: its value is at most its members' plus
    every later UAV that fits alone (``tail``).
    """

    def __init__(self, instance: Instance, gamma: np.ndarray | None = None) -> None:
        self.a, self.b, self.p_alone, self.p_max, self.p_sum = admission_system(instance, gamma)
        self.cap = min(self.p_max, self.p_sum)
        self.cache: dict[frozenset, dict[int, float] | None] = {}

    def powers(self, idx: list[int]) -> list[float] | None:
        """The minimal powers of set ``idx`` in its order, or None where it is infeasible."""
        key = frozenset(idx)
        if key not in self.cache:
            _, _, p, info = dgesv(self.a.take(idx, 0).take(idx, 1), self.b.take(idx))
            found = None
            if info == 0:
                pl = p.tolist()
                if min(pl) >= 0.0 and max(pl) <= self.p_max and sum(pl) <= self.p_sum:
                    found = pl  # the comparisons are False for NaN too
            self.cache[key] = None if found is None else dict(zip(idx, found, strict=True))
        hit = self.cache[key]
        return None if hit is None else [hit[j] for j in idx]

    def tail(self, walk: list[int], wl: list[float]) -> list[float]:
        """tail[q]: Σ w over walk[q:] of the UAVs that fit alone (what a walk can still add)."""
        out = [0.0] * (len(walk) + 1)
        for q in range(len(walk) - 1, -1, -1):
            i = walk[q]
            out[q] = out[q + 1] + (wl[i] if self.p_alone[i] <= self.cap else 0.0)
        return out

    def walk(
        self,
        order: list[int],
        start: WalkState | None = None,
        history: list | None = None,
        *,
        beat: float = math.inf,
        value: float = 0.0,
        tail: list[float] | None = None,
        wl: list[float] | None = None,
    ) -> WalkState | None:
        """`l2m.admit_walk` over ``order`` from ``start``; with ``beat`` (and ``value``, Σ w of
        ``start``'s members, ``tail`` of ``order``, weights ``wl``), None as soon as the walk's
        value provably cannot exceed ``beat``.

        Why that is exact: the walk's final set lies in its members plus the UAVs of ``order``
        still to come that fit alone, so its correctly rounded value is at most the float sum of
        those weights, raised by the summation's rounding error bound (n + 2)·2.3e-16.
        """
        p_alone, cap, p_sum = self.p_alone, self.cap, self.p_sum
        members, best, used = ([], [], 0.0) if start is None else start
        prune = tail is not None and beat < math.inf
        if prune:
            slack = 1.0 + (len(order) + len(members) + 2) * 2.3e-16
            if (value + tail[0]) * slack <= beat:
                return None
        for pos, i in enumerate(order):
            if p_alone[i] <= cap and used + p_alone[i] <= p_sum:
                if not members:
                    pl: list[float] | None = [p_alone[i]]
                    idx = [i]
                else:
                    idx = [*members, i]
                    pl = self.powers(idx)
                if pl is not None:
                    if history is not None:
                        history.append((pos, (members, best, used)))
                    members, best, used = idx, pl, sum(pl)
                    if prune:
                        value += wl[i]  # type: ignore[index]
                    continue
            if prune and (value + tail[pos + 1]) * slack <= beat:  # type: ignore[index]
                return None
        return members, best, used


def decode_walks(
    instance: Instance,
    orders: Sequence[np.ndarray],
    members: int,
    passes: int = 1,
    *,
    refine_each: bool = False,
    gamma: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """L2M's decoder (`l2m.decode`: the best exact-test walk over ``orders``), then up to
    ``passes`` rounds of drop-one and refill (`_refine`) on the winning walk or, with
    ``refine_each``, on every distinct walk, the best result kept (``gamma``: the instance's
    SINR targets when the caller has them).

    One admission system serves all walks. Returns (selected, minimal powers, diagnostics:
    order_used, the index in ``orders`` of the walk that won, and its refined_without).
    """
    w = instance.weights
    wl = w.tolist()
    walks = _Walks(instance, gamma)
    # Σ w of the UAVs that fit alone bounds every set; a walk that reaches it is optimal (a
    # common case: half of paper Town04 at K = 10, where the knapsack bound adds one in 30)
    bound = float(w[(walks.b <= walks.cap) & (w > 0)].sum()) * (1 - 1e-9)
    first = [int(i) for i in orders[0] if w[i] > 0] if len(orders) else []
    fits = [i for i in first if walks.p_alone[i] <= walks.cap]
    if len(fits) > 1:
        # When every UAV that fits alone fits together, every walk admits all of them (each
        # subset of a feasible set is feasible), and the first walk, which would end on this
        # very solve, wins: skip the walks.
        pl = walks.powers(fits)
        if pl is not None and _value(wl, (fits,)) >= bound:
            sel, p = state_arrays(instance, (fits, pl, 0.0))
            return sel, p, {"order_used": 0, "refined_without": [], "proven_optimal": True}
    walked: list[tuple] = []
    seen: list[list[int]] = []
    for n, order in enumerate(orders):
        walk = first if n == 0 else [int(i) for i in order if w[i] > 0]
        # a zero-weight UAV only adds interference; the same walk admits the same set
        if walk in seen:
            continue
        seen.append(walk)
        history: list = []
        state = walks.walk(walk, history=history)
        assert state is not None  # no value to beat: the walk runs to its end
        walked.append((_value(wl, state), state, walk, history, n))
    walked.sort(key=lambda r: -r[0])  # best first; stable, so ties keep the earlier order
    if not refine_each:
        walked = walked[:1]
    best: tuple = (-1.0,)
    for val, state, walk, history, n in walked:
        if best[0] >= bound:  # proven optimal: no walk can do better
            break
        val, state, dropped = _refine(
            instance, walks, (val, state), walk, history, members, passes, bound
        )
        if val > best[0] * (1 + 1e-12):  # ties: the earlier walk
            best = (val, state, n, dropped)
    val, state, n, dropped = best
    sel, p = state_arrays(instance, state)
    return sel, p, {"order_used": n, "refined_without": dropped, "proven_optimal": val >= bound}


def _value(wl: list[float], state: tuple) -> float:
    """Σ w over a walk's members, correctly rounded (the same set gives the same float)."""
    return math.fsum(wl[j] for j in state[0])


def _refine(
    instance: Instance,
    walks: _Walks,
    start: tuple[float, tuple],
    walk: list[int],
    history: list,
    members: int,
    passes: int,
    bound: float = np.inf,
) -> tuple[float, tuple, list[str]]:
    """Up to ``passes`` rounds of drop-one and refill on one walk: the walk re-walked without
    each of its first ``members`` admitted UAVs, the best improvement kept, and again from there.

    The walk without member r agrees with the original up to r, so each re-walk resumes from the
    state just before r joined (`greedy_admit`'s history), and stops once it cannot beat the
    best value so far (`_Walks.walk`). ``walks``: the instance's shared walks and cache.
    ``start``: (value, walk state). Returns (value, the best walk state, dropped members' ids).
    """
    wl = instance.weights.tolist()
    val, best = start
    dropped: list[str] = []
    tail = walks.tail(walk, wl) if passes and members > 0 else []
    for _ in range(passes if members > 0 else 0):
        if val >= bound:  # nothing beats a value at the upper bound
            break
        # Dropping a member that no rejected UAV follows gives the same set without it (a
        # subset of a feasible set is feasible), so only members before the last rejection count.
        admitted = {pos for pos, _ in history}
        last_reject = max((q for q in range(len(walk)) if q not in admitted), default=-1)
        found = None
        for pos, state in [h for h in history[:members] if h[0] < last_reject]:
            h2: list = []
            s2 = walks.walk(
                walk[pos + 1 :],
                state,
                h2,
                beat=val * (1 + 1e-12),
                value=sum(wl[j] for j in state[0]),
                tail=tail[pos + 1 :],
                wl=wl,
            )
            if s2 is None:  # provably no improvement
                continue
            v2 = _value(wl, s2)
            if v2 > val * (1 + 1e-12):
                val, best = v2, s2
                found = (pos, h2)
                if val >= bound:
                    break
        if found is None:
            break
        pos, h2 = found
        dropped.append(instance.ids[walk[pos]])
        history = [h for h in history if h[0] < pos] + [(pos + q, st) for q, st in h2]
        walk = walk[:pos] + walk[pos + 1 :]
        tail = walks.tail(walk, wl)
    return val, best, dropped


def _moments(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    std = a.std(axis=0)
    return a.mean(axis=0).astype(np.float32), np.where(std > 1e-6, std, 1.0).astype(np.float32)


@functools.lru_cache(maxsize=1)
def shipped_model() -> SetL2MSolver:
    """The shipped set-L2M weights, loaded once on first use."""
    return SetL2MSolver.load(SHIPPED_WEIGHTS)


@register
class SetL2M(Solver):
    """Permutation-invariant L2M, K ≤ 200; always feasible (exact-test decoder).

    Why the cap: the network serves any K, but the decoder's exact walks grow about as K·m³
    (0.3–0.4 s of CPU at K = 200 on a tight budget with `ensemble`); `auto` serves fleets.
    """

    name = "l2m_set"
    summary = "Set-encoder L2M (pairwise-interference attention), trained on mixed families."
    Options = SetL2MOptions
    capabilities = Capabilities(max_k=MAX_K, learned=True)

    def prepare(self) -> None:
        shipped_model()  # weights load once (NumPy, no torch), outside solve_time_s

    def solve(self, problem: Instance, options: SetL2MOptions) -> Decision:
        return shipped_model().predict(
            problem, options.decoder, options.refine_members, options.refine_passes
        )
