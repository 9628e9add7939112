"""The per-slot MLP both learned solvers use, and its NumPy forward pass.

Training runs in torch; inference runs the same weights in NumPy (float64), which is faster than
torch for one small instance and keeps ``predict`` free of torch threading. Both L2M and DQN
build, restore and export the network the same way, so it lives here once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def build_mlp(n_in: int, hidden: Sequence[int]) -> Any:
    """Shared per-slot MLP: n_in → hidden... → 1 logit (ReLU)."""
    import torch

    layers: list[Any] = []
    width = n_in
    for h in hidden:
        layers += [torch.nn.Linear(width, int(h)), torch.nn.ReLU()]
        width = int(h)
    layers.append(torch.nn.Linear(width, 1))
    return torch.nn.Sequential(*layers)


def restore_mlp(state_dict: dict[str, Any], n_in: int, hidden: Sequence[int]) -> Any:
    """The network of a saved ``state_dict``, in eval mode."""
    model = build_mlp(n_in, hidden)
    model.load_state_dict(state_dict)
    model.eval()
    return model


def numpy_layers(model: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(W, b)`` of every linear layer, float64, ``W`` shaped (n_in, n_out) for ``x @ W``."""
    import torch

    return [
        (
            m.weight.detach().numpy().T.astype(np.float64),
            m.bias.detach().numpy().astype(np.float64),
        )
        for m in model
        if isinstance(m, torch.nn.Linear)
    ]


def mlp_numpy(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The MLP's single output for inputs ``x`` (..., n_in): shape (...) (ReLU between layers)."""
    a = x.astype(np.float64)
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        a = a @ w + b
        if i < last:
            np.maximum(a, 0.0, out=a)
    return a[..., 0]
