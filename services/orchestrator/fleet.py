"""The UAV side of a round: what the fleet reports, sends as pilots, and uploads.

In the field each UAV talks to the ingestion API itself; the orchestrator then only waits. A
``ScenarioFleet`` plays those UAVs from a scenario directory (``services/simulator``), so the
demo, the tests and the benchmarks drive the very same HTTP path with simulated drones.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from services.errors import InvalidInput, NotFound


def frame_body(frame: Any) -> dict[str, Any]:
    """A simulator frame as the ingestion API's batch frame shape."""
    return {
        "index": int(frame.index),
        "time": float(frame.time),
        "pose": [float(v) for v in frame.pose],
        "caption": frame.caption,
        "payload_bits": int(frame.payload_bits),
    }


def stable_seed(*parts: object) -> int:
    """A seed derived from values, identical in every process (unlike ``hash``)."""
    digest = hashlib.sha256("|".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:4], "little")


@dataclass
class ScenarioFleet:
    """Simulated UAVs of one scenario directory."""

    root: Path
    frame_limit: int | None = None  # keep only the first N frames per UAV (small demos/tests)
    uav_limit: int | None = None
    _frames: dict[str, list[Any]] = field(default_factory=dict, repr=False)

    @cached_property
    def scenario(self) -> Any:
        from services.simulator.scenario import load_scenario

        return load_scenario(self.root, with_observations=False)

    @property
    def uav_ids(self) -> list[str]:
        ids = [u.id for u in self.scenario.uavs]
        return ids[: self.uav_limit] if self.uav_limit else ids

    @property
    def initial_memory_uavs(self) -> list[str]:
        keep = set(self.uav_ids)
        return [u for u in self.scenario.manifest.initial_memory_uavs if u in keep]

    def frames(self, uav_id: str) -> list[Any]:
        if uav_id not in self._frames:
            if uav_id not in self.uav_ids:
                raise NotFound(f"uav_id {uav_id!r} is not in scenario {self.root}")
            rows = self.scenario.frames_of(uav_id)
            self._frames[uav_id] = rows[: self.frame_limit] if self.frame_limit else rows
        return self._frames[uav_id]

    def uav_spec(self, uav_id: str) -> dict[str, Any]:
        u = self.scenario.uav(uav_id)
        frames = self.frames(uav_id)
        return {
            "id": u.id,
            "platform": u.platform,
            "camera_profile": {
                "width": u.camera.width,
                "height": u.camera.height,
                "fov_deg": u.camera.fov_deg,
                "pitch_deg": u.camera.pitch_deg,
            },
            "frames_total": len(frames),
            "payload_bits": float(sum(f.payload_bits for f in frames)),
            "coverage_m2": float(u.coverage_m2)
            * (len(frames) / max(u.frame_count, 1) if self.frame_limit else 1.0),
        }

    def pilots(self, uav_id: str, *, count: int, round_id: int) -> list[Any]:
        """Pilot frames the UAV sends (random, seeded by round and UAV, so a resume resends
        exactly the same ones)."""
        frames = self.frames(uav_id)
        n = min(count, len(frames))
        rng = np.random.default_rng(stable_seed("pilots", round_id, uav_id))
        pick = np.sort(rng.choice(len(frames), size=n, replace=False)) if n else []
        return [frames[i] for i in pick]

    def channel(self, uav_ids: list[str], *, receiver: str, at_s: float | None = None) -> dict:
        """The channel payload of ``/allocate`` (complex vectors) for these UAVs.

        ``at_s`` picks the snapshot of a dynamic scenario closest to that mission time; the
        static snapshot otherwise (channel statistics before flight).
        """
        ch = self.scenario.channels
        if ch is None:
            raise InvalidInput(
                f"scenario {self.root} has no channels.npz", details={"field": "channel"}
            )
        rows = [ch.uav_ids.index(u) for u in uav_ids]
        h = ch.h
        if at_s is not None and ch.is_dynamic:
            s = int(np.argmin(np.abs(ch.times_s - at_s)))
            h = ch.h_series[s]
        h = np.asarray(h)[rows]
        return vectors_payload(h, receiver=receiver)


def vectors_payload(h: np.ndarray, *, receiver: str) -> dict[str, Any]:
    """Complex channel vectors, shape (K, N), as the allocation API's ``channel`` object."""
    return {
        "vectors": {"real": np.real(h).tolist(), "imag": np.imag(h).tolist()},
        "receiver": receiver,
    }
