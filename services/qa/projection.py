"""Detector boxes → ground positions, from the frame's pose and the UAV's camera profile.

A `where` answer from the observer's pose is off by up to half a camera footprint (tens of
metres at 100 m altitude); a detector box says where in the image the object is, so projecting
its centre onto the ground puts the answer on the object. The camera model is
``services.geometry``, which the simulator draws with: a nadir camera, image width across track
(right), image height along track (forward, up in the image), flat ground at z = 0,
footprint half extents from :func:`footprint_half_extents_m`. A panoramic camera (profile
``projection: equirectangular``, fov 360°) is levelled: a box centre's column is its azimuth
from the heading, its row its elevation, and :func:`services.geometry.equirect_to_ground`
intersects that ray with the ground. Both are the exact inverse of how the simulator draws its
boxes, so simulated detections project back onto their objects.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from services.errors import InvalidInput
from services.geometry import (
    EQUIRECTANGULAR,
    equirect_to_ground,
    footprint_half_extents_m,
    is_panoramic,
)

NADIR_PITCH_DEG = -90.0
_PITCH_TOL_DEG = 1.0
PINHOLE = "pinhole"


class Intrinsics(NamedTuple):
    """What projecting a box needs of a camera; ``projection`` is pinhole (nadir) or
    equirectangular (360°, ``fov_deg`` 360)."""

    width: int
    height: int
    fov_deg: float
    projection: str = PINHOLE


def camera_intrinsics(profile: Mapping[str, Any] | None) -> Intrinsics | None:
    """The intrinsics of a UAV camera profile, or None when incomplete.

    A panoramic profile needs only width and height (it sees all round; ``fov_deg``, if
    given, must be 360). Raises InvalidInput for a pinhole camera that is not nadir
    (``pitch_deg`` ≠ −90): projecting an oblique view needs the terrain, which the memory
    does not hold.
    """
    if not profile:
        return None
    if is_panoramic(profile):
        try:
            width, height = int(profile["width"]), int(profile["height"])
            fov = float(profile.get("fov_deg", 360.0))
        except (KeyError, TypeError, ValueError):
            return None
        if width <= 0 or height <= 0 or fov != 360.0:
            return None
        return Intrinsics(width, height, 360.0, EQUIRECTANGULAR)
    try:
        width = int(profile["width"])
        height = int(profile["height"])
        fov = float(profile["fov_deg"])
    except (KeyError, TypeError, ValueError):
        return None
    if width <= 0 or height <= 0 or not 0.0 < fov < 180.0:
        return None
    pitch = float(profile.get("pitch_deg", NADIR_PITCH_DEG))
    if abs(pitch - NADIR_PITCH_DEG) > _PITCH_TOL_DEG:
        raise InvalidInput(
            f"detections: boxes can be projected only for a nadir camera (pitch_deg -90), "
            f"the UAV's camera_profile has pitch_deg {pitch}; send positions instead",
            details={"field": "camera_profile.pitch_deg"},
        )
    return Intrinsics(width, height, fov)


def project_box(
    box_px: Sequence[float],
    pose: Sequence[float],
    intrinsics: Intrinsics | tuple[int, int, float],
) -> list[float] | None:
    """Ground position ``[x, y, 0]`` (metres, world frame) of a box centre.

    Parameters
    ----------
    box_px : ``[x_min, y_min, x_max, y_max]`` in pixels, origin top-left.
    pose : the frame's ``[x, y, z, roll, pitch, yaw]``; z is the height above the ground,
        yaw the heading (0 along +x, counter-clockwise). Roll and pitch are taken as zero
        (a gimballed nadir camera).
    intrinsics : from :func:`camera_intrinsics` (a plain ``(width, height, fov)`` is pinhole).

    None for a panoramic box whose centre is at or above the horizon (its ray never meets
    the ground).
    """
    width, height, fov = (int(intrinsics[0]), int(intrinsics[1]), float(intrinsics[2]))
    u = 0.5 * (float(box_px[0]) + float(box_px[2]))
    v = 0.5 * (float(box_px[1]) + float(box_px[3]))
    if len(intrinsics) > 3 and intrinsics[3] == EQUIRECTANGULAR:
        return equirect_to_ground(u, v, list(pose), width, height)
    x, y, z, yaw = float(pose[0]), float(pose[1]), float(pose[2]), float(pose[5])
    half_w, _ = footprint_half_extents_m(max(z, 0.0), fov, width, height)
    ppm = width / (2.0 * max(float(half_w), 1e-9))  # pixels per metre on the ground
    right_m = (u - width / 2.0) / ppm
    forward_m = (height / 2.0 - v) / ppm
    c, s = math.cos(yaw), math.sin(yaw)
    # inverse of geometry.in_footprint: forward = dx c + dy s, right = dx s - dy c
    return [
        round(x + forward_m * c + right_m * s, 3),
        round(y + forward_m * s - right_m * c, 3),
        0.0,
    ]


def ground_detections(
    detections: Sequence[Mapping[str, Any]],
    pose: Sequence[float],
    intrinsics: Intrinsics | tuple[int, int, float] | None,
    *,
    field: str = "detections",
) -> list[dict[str, Any]]:
    """Detections as the memory stores them: ``{"label", "position": [x, y, z], "score"}``.

    A detection that already has a ground ``position`` keeps it; a ``box`` is projected with
    :func:`project_box`. Raises InvalidInput naming the entry when a box cannot be projected
    (the UAV has no usable camera profile).
    """
    out: list[dict[str, Any]] = []
    for i, det in enumerate(detections):
        pos = det.get("position")
        if pos is None:
            box = det.get("box")
            if intrinsics is None:
                raise InvalidInput(
                    f"{field}[{i}].box: the UAV has no camera_profile with width, height and "
                    "fov_deg to project it; register one (POST /uavs) or send a position",
                    details={"field": f"{field}[{i}].box"},
                )
            pos = project_box(box, pose, intrinsics)  # type: ignore[arg-type]
            if pos is None:
                raise InvalidInput(
                    f"{field}[{i}].box: its centre is at or above the horizon of the 360° "
                    "frame, so it meets no ground; send a position",
                    details={"field": f"{field}[{i}].box"},
                )
        xyz = [float(v) for v in pos][:3]
        row: dict[str, Any] = {"label": str(det["label"]), "position": xyz + [0.0] * (3 - len(xyz))}
        if det.get("score") is not None:
            row["score"] = float(det["score"])
        out.append(row)
    return out
