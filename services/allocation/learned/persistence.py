"""The versioned weights files the learned solvers save and load.

Two containers, one contract. The paper's L2M and the DQN write one torch file (a dict with
``format``, ``format_version`` and the estimator's fields); set-L2M writes a NumPy ``.npz``
(`save_arrays`: named float arrays plus the same fields as JSON, no pickle), so serving it never
imports torch. Either may have a JSON model card beside it. Loading refuses a missing file,
another estimator's file and another version with a 422 naming ``weights``, so a stale or wrong
``--weights`` never runs silently.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from services.errors import InvalidInput

META = "__meta__"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed entry time: the same arrays give the same bytes


def save_weights(path: str | Path, blob: dict[str, Any], *, card: dict[str, Any] | None) -> Path:
    """Write ``blob`` with torch; with ``card``, also ``<path>.json`` (a human-readable card)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, path)
    return _write_card(path, card)


def load_weights(
    path: str | Path, *, fmt: str, label: str, version: int, retrain_hint: str = ""
) -> dict[str, Any]:
    """The blob of a file ``save_weights`` wrote for format ``fmt`` at ``version``.

    ``label`` names the estimator in messages ("L2M", "DQN"); ``retrain_hint`` ends the
    version-mismatch message (e.g. how to produce a current file).
    """
    import torch

    path = _existing(path, label)
    blob = torch.load(path, map_location="cpu", weights_only=True)
    return _checked(blob, path, fmt=fmt, label=label, version=version, retrain_hint=retrain_hint)


def save_arrays(
    path: str | Path,
    arrays: dict[str, np.ndarray],
    meta: dict[str, Any],
    *,
    card: dict[str, Any] | None,
) -> Path:
    """Write a NumPy ``.npz``: ``arrays`` by name and ``meta`` (JSON) under ``__meta__``.

    Byte-reproducible: entries in sorted order with a fixed timestamp, so the same training
    writes the same file. With ``card``, also ``<path>.json``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    entries = {**arrays, META: np.array(json.dumps(meta, sort_keys=True))}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            array = np.ascontiguousarray(entries[name])
            with zf.open(info, "w") as f:
                np.lib.format.write_array(f, array, allow_pickle=False)
    return _write_card(path, card)


def load_arrays(
    path: str | Path, *, fmt: str, label: str, version: int, retrain_hint: str = ""
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(meta, arrays) of a file `save_arrays` wrote for format ``fmt`` at ``version``."""
    path = _existing(path, label)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        meta = json.loads(str(arrays.pop(META).reshape(-1)[0]))
    except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile):
        meta = None
    meta = _checked(meta, path, fmt=fmt, label=label, version=version, retrain_hint=retrain_hint)
    return meta, arrays


def _write_card(path: Path, card: dict[str, Any] | None) -> Path:
    if card is not None:
        path.with_suffix(".json").write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
    return path


def _existing(path: str | Path, label: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(
            f"weights: no {label} weights file at {path}", details={"field": "weights"}
        )
    return path


def _checked(
    blob: Any, path: Path, *, fmt: str, label: str, version: int, retrain_hint: str
) -> dict[str, Any]:
    article = "an" if label[:1] in "AEFHILMNORSX" else "a"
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
