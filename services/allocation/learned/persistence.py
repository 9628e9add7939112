"""The versioned weights file both learned solvers (L2M, DQN) save and load.

One torch file: a dict with ``format`` (which estimator), ``format_version`` and the
estimator's own fields; an optional JSON model card beside it. Loading refuses a missing file,
another estimator's file and another version with a 422 naming ``weights``, so a stale or wrong
``--weights`` never runs silently.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from services.errors import InvalidInput


def save_weights(path: str | Path, blob: dict[str, Any], *, card: dict[str, Any] | None) -> Path:
    """Write ``blob`` with torch; with ``card``, also ``<path>.json`` (a human-readable card)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, path)
    if card is not None:
        path.with_suffix(".json").write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
    return path


def load_weights(
    path: str | Path, *, fmt: str, label: str, version: int, retrain_hint: str = ""
) -> dict[str, Any]:
    """The blob of a file ``save_weights`` wrote for format ``fmt`` at ``version``.

    ``label`` names the estimator in messages ("L2M", "DQN"); ``retrain_hint`` ends the
    version-mismatch message (e.g. how to produce a current file).
    """
    import torch

    path = Path(path)
    article = "an" if label[:1] in "AEFHILMNORSX" else "a"
    if not path.is_file():
        raise InvalidInput(
            f"weights: no {label} weights file at {path}", details={"field": "weights"}
        )
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise InvalidInput(
            f"weights: {path} is not {article} {label} weights file", details={"field": "weights"}
        )
    if blob.get("format_version") != version:
        raise InvalidInput(
            f"weights: {path} has format version {blob.get('format_version')}, {retrain_hint}",
            details={"field": "weights"},
        )
    return blob
