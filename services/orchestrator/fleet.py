"""The UAV side of a round: what the fleet reports, sends as pilots, and uploads.

In the field each UAV talks to the ingestion API itself; the orchestrator then only waits. A
``ScenarioFleet`` plays those UAVs from a scenario directory (``services/simulator``), so the
demo, the tests and the benchmarks drive the very same HTTP path with simulated drones.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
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


FLEET_SAMPLINGS = ("random", "keyframe_pair")


def choose_pilots(
    frames: Sequence[Any],
    *,
    uav_id: str,
    round_id: int,
    count: int | None = None,
    ratio: float | None = None,
    sampling: str = "random",
) -> list[Any]:
    """The pilot frames a UAV picks on board from its own flight (§III-A, step 1).

    ``count`` frames, or ``ratio`` ρ of the flight (``services.gae.pilots.pilot_count``).
    ``random``: a uniform draw seeded by (round, UAV). ``keyframe_pair``: every distinct thing
    its captions name, in a key frame sent with a neighbouring frame so the examiner can verify
    it, then an even spread (``services.gae.pilots.sample_keyframe_pairs``). Both need only the
    captions and poses the UAV already has, no embedding model. Returned in flight order.
    """
    from services.gae.pilots import CandidateFrame, pilot_count, sample_keyframe_pairs

    n = pilot_count(len(frames), ratio=ratio, count=count)
    seed = stable_seed("pilots", round_id, uav_id)
    if sampling == "random":
        rng = np.random.default_rng(seed)
        pick = np.sort(rng.choice(len(frames), size=n, replace=False)) if n else []
        return [frames[int(i)] for i in pick]
    if sampling == "keyframe_pair":
        rows = [
            CandidateFrame(
                frame_id=i,
                uav_id=uav_id,
                index=int(f.index),
                time=float(f.time),
                pose=tuple(float(v) for v in f.pose),  # type: ignore[arg-type]
                caption=f.caption or "",
            )
            for i, f in enumerate(frames)
        ]
        picked = sample_keyframe_pairs(rows, count=n, seed=seed) if n else []
        return [frames[p.frame_id] for p in picked]
    raise InvalidInput(
        f"pilot sampling must be one of {FLEET_SAMPLINGS}, got {sampling!r}",
        details={"field": "sampling"},
    )


@dataclass
class ScenarioFleet:
    """Simulated UAVs of one scenario directory."""

    root: Path
    frame_limit: int | None = None  # keep only the first N frames per UAV (small demos/tests)
    uav_limit: int | None = None
    pilot_sampling: str | None = None  # None: the gae_pilot_sampling setting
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

    def pilots(
        self, uav_id: str, *, count: int, round_id: int, sampling: str | None = None
    ) -> list[Any]:
        """Pilot frames the UAV sends (:func:`choose_pilots`; seeded by round and UAV, so a
        resume resends exactly the same ones). ``sampling`` defaults to the fleet's
        ``pilot_sampling``, else the ``gae_pilot_sampling`` setting."""
        if sampling is None:
            sampling = self.pilot_sampling
        if sampling is None:
            from services.config import get_settings

            sampling = get_settings().gae_pilot_sampling
        return choose_pilots(
            self.frames(uav_id), uav_id=uav_id, round_id=round_id, count=count, sampling=sampling
        )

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

    def channel_series(self, uav_ids: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
        """A dynamic scenario's channel over the flight: times (S,) and vectors (S, K, N).

        Rows follow ``uav_ids``; None for a static scenario (one snapshot is all there is).
        Mission time 0 is the start of the upload window, as in the benchmark's Table V.
        """
        ch = self.scenario.channels
        if ch is None or not ch.is_dynamic:
            return None
        rows = [ch.uav_ids.index(u) for u in uav_ids]
        return np.asarray(ch.times_s, dtype=float), np.asarray(ch.h_series)[:, rows]

    def flight_window_s(self) -> float | None:
        """How long a dynamic scenario's channel series lasts (its flight); None if static."""
        ch = self.scenario.channels
        return None if ch is None else ch.span_s

    def flight_statistics(
        self,
        uav_ids: list[str],
        *,
        statistic: str,
        p_max_w: float,
        p_sum_w: float,
        noise_power_w: float,
    ) -> np.ndarray | None:
        """(K, K) gains the slow timescale selects on: ``statistic`` over the flight.

        ``services.allocation.statistics.series_path_gain`` of :meth:`channel_series`, as
        MRC's expectations (``statistical_gains``); None for a static scenario.
        """
        from services.allocation.statistics import series_path_gain, statistical_gains

        series = self.channel_series(uav_ids)
        if series is None:
            return None
        g = series_path_gain(
            series[1],
            statistic=statistic,
            p_max_w=p_max_w,
            p_sum_w=p_sum_w,
            noise_power_w=noise_power_w,
        )
        return statistical_gains(g, int(series[1].shape[-1]))

    def planned_path_gains(self, uav_ids: list[str]) -> np.ndarray | None:
        """Large-scale gains (S, K) along the planned trajectories; None if static.

        What the server knows before take-off: distance and blockage at every snapshot
        (``services.simulator.channels.planned_path_gains``), not the fading.
        """
        from services.simulator.channels import planned_path_gains

        ch = self.scenario.channels
        if ch is None or not ch.is_dynamic:
            return None
        rows = [ch.uav_ids.index(u) for u in uav_ids]
        return planned_path_gains(ch, self.scenario.manifest.comm, rows)


def vectors_payload(h: np.ndarray, *, receiver: str) -> dict[str, Any]:
    """Complex channel vectors, shape (K, N), as the allocation API's ``channel`` object."""
    return {
        "vectors": {"real": np.real(h).tolist(), "imag": np.imag(h).tolist()},
        "receiver": receiver,
    }
