"""Request and response shapes of ingestion (shared by the router, the CLI and the simulator)."""

from __future__ import annotations

import json
import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.timeutil import UtcDatetime
from services.types import (
    Int32,
    Int64,
    Metres,
    Pixels,
    Seconds,
    Text,
    UavId,
    clean_json,
)

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
# base64 of the largest image the settings may allow (max_image_bytes is checked after decoding).
MAX_IMAGE_BASE64_CHARS = 200 * 1024 * 1024


class UavCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: UavId = Field(examples=["uav-01"])
    platform: Text = Field(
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
    def _clean_profile(cls, value: dict[str, Any]) -> dict[str, Any]:
        """Finite numbers and clean text throughout (it is stored as JSON as given)."""
        return clean_json(value, "camera_profile")


class UavRead(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    platform: str
    camera_profile: dict[str, Any]
    created_at: UtcDatetime | None = None


# Request examples shown in the OpenAPI document (tests/api_contract validates each one).
EXAMPLE_BATCH_FRAMES: list[dict[str, Any]] = [
    {
        "index": 0,
        "time": 12.5,
        "pose": [105.2, -48.7, 60.0, 0.0, 0.05, 1.571],
        "caption": "A red pickup truck parked beside a white warehouse; two people at the door.",
        "payload_bits": 8_000_000,
    },
    {
        "index": 1,
        "time": 13.0,
        "pose": [107.9, -48.1, 60.2, 0.0, 0.05, 1.571],
        "caption": "A blue sedan turning left at the crossroads north of the warehouse.",
    },
]
EXAMPLE_FRAME_UPLOAD: dict[str, Any] = {**EXAMPLE_BATCH_FRAMES[0], "round_id": 0}
# ``openapi_extra`` of the multipart single-frame upload: the form's ``metadata`` part is a JSON
# string, so its example cannot come from a model and is attached to the operation instead.
FRAME_UPLOAD_OPENAPI_EXTRA: dict[str, Any] = {
    "requestBody": {
        "content": {
            "multipart/form-data": {
                "examples": {
                    "captioned": {
                        "summary": "A frame with its caption and no image",
                        "value": {"metadata": json.dumps(EXAMPLE_FRAME_UPLOAD)},
                    }
                }
            }
        }
    }
}


class DetectionIn(BaseModel):
    """One onboard-detector output: a label and either a pixel box or a ground position.

    A ``box`` is projected onto the ground from the frame's pose and the UAV's
    ``camera_profile`` (nadir camera with ``width``, ``height``, ``fov_deg``) at upload; a
    ``position`` is taken as already on the ground, in the memory's frame.
    """

    model_config = ConfigDict(extra="forbid")

    label: Text = Field(min_length=1, max_length=200, examples=["fire truck"])
    box: list[Pixels] | None = Field(
        default=None, min_length=4, max_length=4, description="[x_min, y_min, x_max, y_max] px"
    )
    position: list[Metres] | None = Field(
        default=None, min_length=2, max_length=3, description="[x, y] or [x, y, z], metres"
    )
    score: FiniteFloat | None = Field(default=None, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _box_or_position(self) -> DetectionIn:
        if (self.box is None) == (self.position is None):
            raise ValueError("a detection needs exactly one of box (pixels) or position (metres)")
        if self.box is not None and not (self.box[0] <= self.box[2] and self.box[1] <= self.box[3]):
            raise ValueError("box must be [x_min, y_min, x_max, y_max] with min <= max")
        return self


class FrameMeta(BaseModel):
    """One frame as a UAV describes it (the ``metadata`` part, or one entry of a batch)."""

    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=0, le=2**62, description="Frame number within the UAV's memory.")
    time: Seconds = Field(description="Capture time in seconds (0 to 1e10).")
    pose: list[Metres] = Field(
        min_length=6,
        max_length=6,
        description="[x, y, z, roll, pitch, yaw]: metres and radians, world frame "
        "(each within ±1e7).",
    )
    caption: Text | None = Field(default=None, min_length=1, max_length=4096)
    payload_bits: Int64 | None = Field(
        default=None, ge=0, le=2**62, description="Size of the full frame S (default 8 × image)."
    )
    detections: list[DetectionIn] | None = Field(
        default=None,
        max_length=100,
        description="Optional onboard-detector output; `where` answers use its ground positions.",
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

    round_id: Int32 = Field(default=0, description="Round the frame joins (0 = M0).")


class BatchFrame(FrameMeta):
    image_base64: Text | None = Field(
        default=None,
        max_length=MAX_IMAGE_BASE64_CHARS,
        description="PNG / JPEG / WebP, base64 (decoded size ≤ max_image_bytes).",
    )


class FrameBatchCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"round_id": 0, "frames": EXAMPLE_BATCH_FRAMES}]},
    )

    round_id: Int32 = 0
    frames: list[BatchFrame] = Field(min_length=1)


class PilotBatchCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"round_id": 1, "frames": EXAMPLE_BATCH_FRAMES}]},
    )

    round_id: Int32 = Field(description="The collection round these pilots belong to.")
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
    status: str = Field(examples=["stored"], description="pending | stored | failed | folded")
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
