"""Request and response shapes of ingestion (shared by the router, the CLI and the simulator)."""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.timeutil import UtcDatetime

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
UavId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:-]*$")]


class UavCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: UavId = Field(examples=["uav-01"])
    platform: str = Field(
        default="multirotor",
        min_length=1,
        max_length=32,
        pattern=r"^[a-z][a-z0-9_]*$",
        examples=["multirotor", "fixed_wing"],
    )
    camera_profile: dict[str, Any] = Field(
        default_factory=dict, examples=[{"fov_deg": 90, "width": 1280, "height": 720}]
    )

    @field_validator("camera_profile")
    @classmethod
    def _finite_profile(cls, value: dict[str, Any]) -> dict[str, Any]:
        def walk(v: Any, path: str) -> None:
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"camera_profile{path} must be a finite number")
            if isinstance(v, dict):
                for k, item in v.items():
                    walk(item, f".{k}")
            elif isinstance(v, list):
                for i, item in enumerate(v):
                    walk(item, f"[{i}]")

        walk(value, "")
        return value


class UavRead(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    platform: str
    camera_profile: dict[str, Any]
    created_at: UtcDatetime | None = None


class FrameMeta(BaseModel):
    """One frame as a UAV describes it (the ``metadata`` part, or one entry of a batch)."""

    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=0, le=2**62, description="Frame number within the UAV's memory.")
    time: FiniteFloat = Field(description="Capture time in seconds.")
    pose: list[FiniteFloat] = Field(
        min_length=6,
        max_length=6,
        description="[x, y, z, roll, pitch, yaw]: metres and radians, world frame.",
    )
    caption: str | None = Field(default=None, min_length=1, max_length=4096)
    payload_bits: int | None = Field(
        default=None, ge=0, le=2**62, description="Size of the full frame S (default 8 × image)."
    )

    @model_validator(mode="before")
    @classmethod
    def _no_nan_or_inf(cls, data: Any) -> Any:
        """Refuse NaN / inf up front so the error names the field and stays JSON-renderable."""
        if isinstance(data, dict):
            for name in ("time", "payload_bits", "index"):
                v = data.get(name)
                if isinstance(v, float) and not math.isfinite(v):
                    raise ValueError(f"{name} must be a finite number, got {v}")
            pose = data.get("pose")
            if isinstance(pose, list | tuple):
                for i, v in enumerate(pose):
                    if isinstance(v, float) and not math.isfinite(v):
                        raise ValueError(f"pose[{i}] must be a finite number, got {v}")
        return data


class FrameUploadMeta(FrameMeta):
    """The ``metadata`` part of a single-frame upload."""

    round_id: int = Field(default=0, ge=0, description="Round the frame joins (0 = M0).")


class BatchFrame(FrameMeta):
    image_base64: str | None = Field(default=None, description="PNG / JPEG / WebP, base64.")


class FrameBatchCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    round_id: int = Field(default=0, ge=0)
    frames: list[BatchFrame] = Field(min_length=1)


class PilotBatchCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    round_id: int = Field(ge=0, description="The collection round these pilots belong to.")
    frames: list[BatchFrame] = Field(min_length=1)


class FrameRead(BaseModel):
    id: int
    uav_id: str
    index: int
    time: float
    pose: list[float]
    payload_bits: int | None
    image_sha256: str | None
    caption: str | None
    caption_source: str | None
    status: str = Field(examples=["stored"], description="pending | stored | failed")
    error: str | None
    attempts: int
    memory_round: int | None = Field(
        description="Round since which the frame is in the global memory (None: not in it)."
    )
    pilot_rounds: list[int] = Field(default_factory=list)
    created_at: UtcDatetime | None = None


class FrameResult(BaseModel):
    id: int
    index: int
    status: str
    created: bool
    error: str | None = None


class FrameBatchResult(BaseModel):
    frames: list[FrameResult]


class RetryResult(BaseModel):
    attempted: int
    stored: int
    failed: int


class MemoryHitRead(BaseModel):
    id: int
    score: float
    uav_id: str
    round: int
    frame_index: int
    time: float
    pose: list[float]
    caption: str


class MemorySearchResult(BaseModel):
    hits: list[MemoryHitRead]
