"""Conversions between :class:`MemoryRecord` and the rows of a Milvus memory collection.

Kept apart from the store's calls so the validation of what is written (and the shape of what
is read back) can be read and tested without a Milvus client.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.errors import InvalidInput
from services.memory.schemas import (
    MAX_CAPTION_BYTES,
    MAX_UAV_ID_CHARS,
    SCALAR_FIELDS,
    MemoryHit,
    MemoryRecord,
    finite_value,
    round_number,
)

MAX_DETECTIONS = 100


@dataclass(frozen=True)
class Layout:
    """What a collection holds beyond the oldest schema (Milvus Lite cannot add fields).

    ``detections``: the JSON field of detector output. ``rounds``: the issue #23 layout, one
    partition per round (a round-filtered search reads only its partitions), scalar indexes on
    ``INDEXED_SCALARS``, and a ``time_end`` field (keyframe intervals).
    """

    detections: bool
    rounds: bool


def output_fields(layout: Layout, *, with_id: bool = True) -> list[str]:
    """The scalar fields a read asks for in a collection of ``layout``."""
    fields = [f for f in SCALAR_FIELDS if with_id or f != "id"]
    if layout.detections:
        fields.append("detections")
    if layout.rounds:
        fields.append("time_end")
    return fields


def vector(value: Any, dim: int, name: str, *, unit: bool = False) -> list[float]:
    """``value`` as ``dim`` finite float32 numbers (scaled to length 1 when ``unit``)."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a list of numbers", details={"field": name}) from exc
    if arr.shape[0] != dim:
        raise InvalidInput(
            f"{name} must have {dim} numbers, got {arr.shape[0]}", details={"field": name}
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be finite (no NaN/inf)", details={"field": name})
    if unit:  # scaled to length 1; a zero vector stays zero (similarity 0 to everything)
        norm = float(np.linalg.norm(arr))
        arr = arr / norm if norm > 0.0 else arr
    return arr.astype(np.float32).tolist()


def to_row(rec: MemoryRecord, i: int, dim: int, layout: Layout) -> dict[str, Any]:
    """The validated Milvus row of ``rec`` (``i``: its place in the request, for errors)."""
    where = f"records[{i}]"
    if isinstance(rec.id, bool) or not isinstance(rec.id, int | np.integer):
        raise InvalidInput(f"{where}.id must be an integer", details={"field": "id"})
    uav_id = str(rec.uav_id)
    if not uav_id or len(uav_id) > MAX_UAV_ID_CHARS:
        raise InvalidInput(
            f"{where}.uav_id must have 1..{MAX_UAV_ID_CHARS} characters",
            details={"field": "uav_id"},
        )
    caption = str(rec.caption)
    if len(caption.encode("utf-8")) > MAX_CAPTION_BYTES:
        raise InvalidInput(
            f"{where}.caption is longer than {MAX_CAPTION_BYTES} UTF-8 bytes",
            details={"field": "caption"},
        )
    row: dict[str, Any] = {
        "id": int(rec.id),
        "uav_id": uav_id,
        "round": round_number(rec.round, f"{where}.round"),
        "frame_index": int(finite_value(rec.frame_index, f"{where}.frame_index")),
        "time": finite_value(rec.time, f"{where}.time"),
        "caption": caption,
        "embedding": vector(rec.embedding, dim, f"{where}.embedding", unit=True),
    }
    for f in ("x", "y", "z", "roll", "pitch", "yaw"):
        row[f] = finite_value(getattr(rec, f), f"{where}.{f}")
    row["position"] = [row["x"], row["y"], row["z"]]
    if layout.detections:
        row["detections"] = detections(rec.detections, f"{where}.detections")
    if layout.rounds:
        end = row["time"] if rec.time_end is None else rec.time_end
        row["time_end"] = finite_value(end, f"{where}.time_end")
        if row["time_end"] < row["time"]:
            raise InvalidInput(
                f"{where}.time_end is before its time", details={"field": "time_end"}
            )
    return row


def gap(row: dict[str, Any], t: float) -> float:
    """Seconds from ``t`` to the row's ``[time, time_end]`` (0 inside it)."""
    t0 = float(row["time"])
    t1 = float(row.get("time_end", t0))
    return max(t0 - t, t - t1, 0.0)


def _time_end(row: dict[str, Any]) -> float | None:
    end = row.get("time_end")
    return None if end is None or float(end) == float(row["time"]) else float(end)


def record(row: dict[str, Any]) -> MemoryRecord:
    """A row read back (embedding ``()`` when it was not asked for)."""
    emb = row.get("embedding")
    return MemoryRecord(
        **{f: row[f] for f in SCALAR_FIELDS},
        embedding=() if emb is None else np.asarray(emb, dtype=np.float32),
        detections=row.get("detections") or (),
        time_end=_time_end(row),
    )


def hit(row: dict[str, Any], score: float, source: Any) -> MemoryHit:
    """A row read back as a search hit."""
    return MemoryHit(
        **{f: row[f] for f in SCALAR_FIELDS},
        score=score,
        source=source,
        detections=row.get("detections") or (),
        time_end=_time_end(row),
    )


def detections(value: Any, where: str) -> list[dict[str, Any]]:
    """Validated detections for the JSON field: label, finite [x, y, z] position, score."""
    items = list(value or ())
    if len(items) > MAX_DETECTIONS:
        raise InvalidInput(
            f"{where} has {len(items)} entries, over {MAX_DETECTIONS}", details={"field": where}
        )
    out = []
    for j, det in enumerate(items):
        if not isinstance(det, dict) or not str(det.get("label", "")).strip():
            raise InvalidInput(f"{where}[{j}] needs a label", details={"field": where})
        pos = det.get("position")
        if not isinstance(pos, list | tuple) or not 2 <= len(pos) <= 3:
            raise InvalidInput(f"{where}[{j}].position must be [x, y, z]", details={"field": where})
        xyz = [finite_value(v, f"{where}[{j}].position") for v in pos]
        row: dict[str, Any] = {
            "label": str(det["label"])[:200],
            "position": xyz + [0.0] * (3 - len(xyz)),
        }
        if det.get("score") is not None:
            row["score"] = finite_value(det["score"], f"{where}[{j}].score")
        out.append(row)
    return out
