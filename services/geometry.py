"""Camera geometry the product relies on: nadir footprints, panoramic (equirectangular) frames.

Conventions: metres, radians; world x east, y north, z up; yaw 0 looks along +x, counter-
clockwise positive. Pinhole cameras look straight down (nadir); the image's height axis is the
flight direction, its width axis the right-hand side. Panoramic cameras (projection
``equirectangular``) are levelled: image columns are azimuth from the heading, rows elevation,
and their reach is set by resolution. The simulator draws its frames with these models, so
what the product projects from a simulated frame lands where the simulator put it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def footprint_half_extents_m(
    altitude_m: float | np.ndarray, fov_deg: float, width_px: int, height_px: int
) -> tuple[np.ndarray, np.ndarray]:
    """Half-width (across track) and half-length (along track) of a nadir footprint.

    ``fov_deg`` is the horizontal field of view; the vertical one follows from the aspect ratio.
    """
    tan_h = math.tan(math.radians(fov_deg) / 2)
    alt = np.asarray(altitude_m, dtype=float)
    return alt * tan_h, alt * tan_h * height_px / width_px


def in_footprint(
    cam_xy: np.ndarray,
    yaw_rad: np.ndarray,
    half_width_m: np.ndarray,
    half_length_m: np.ndarray,
    points_xy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which ground points fall inside which frame's footprint.

    Parameters
    ----------
    cam_xy : (F, 2) camera positions.
    yaw_rad : (F,) headings.
    half_width_m, half_length_m : (F,) or scalar footprint half extents (above the points).
    points_xy : (O, 2) ground points.

    Returns
    -------
    inside : (F, O) bool.
    right_m, forward_m : (F, O) the points' offsets in the camera's right / forward axes.
    """
    d = points_xy[None, :, :] - cam_xy[:, None, :]  # (F, O, 2)
    c = np.cos(yaw_rad)[:, None]
    s = np.sin(yaw_rad)[:, None]
    forward = d[..., 0] * c + d[..., 1] * s
    right = d[..., 0] * s - d[..., 1] * c
    hw = np.broadcast_to(np.asarray(half_width_m, dtype=float), yaw_rad.shape)[:, None]
    hl = np.broadcast_to(np.asarray(half_length_m, dtype=float), yaw_rad.shape)[:, None]
    inside = (np.abs(right) <= hw) & (np.abs(forward) <= hl)
    return inside, right, forward


# --------------------------------------------------------------------------------------------
# panoramic (360°) cameras: the equirectangular model
# --------------------------------------------------------------------------------------------

EQUIRECTANGULAR = "equirectangular"
"""Projection name of a panoramic camera (a frame sees all round; width = 2 × height)."""
PANORAMIC_MIN_OBJECT_PX = 8.0
"""Pixels a 1-m object must span for a captioner to name it: this sets a panorama's range."""


def is_panoramic(profile: Mapping[str, Any] | None) -> bool:
    """Whether a camera profile is a 360° equirectangular camera: ``projection`` says so, or
    a ``fov_deg`` of 360 without a projection."""
    if not profile:
        return False
    projection = profile.get("projection")
    if projection is not None:
        return str(projection).lower() == EQUIRECTANGULAR
    try:
        return float(profile.get("fov_deg", 0.0)) == 360.0
    except (TypeError, ValueError):
        return False


def panoramic_range_m(width_px: int, *, min_object_px: float = PANORAMIC_MIN_OBJECT_PX) -> float:
    """Slant range at which a 1-m object still spans ``min_object_px`` of an equirectangular
    frame ``width_px`` wide (the image spans 2π in azimuth): a panorama has no edge, so its
    reach is set by resolution. 1920 px → 38.2 m."""
    return float(width_px) / (2.0 * math.pi * float(min_object_px))


def panoramic_ground_radius_m(
    altitude_m: float | np.ndarray, width_px: int, *, min_object_px: float = PANORAMIC_MIN_OBJECT_PX
) -> np.ndarray:
    """Radius of the ground disc a panoramic frame resolves at ``altitude_m`` (0 above range)."""
    r = panoramic_range_m(width_px, min_object_px=min_object_px)
    alt = np.asarray(altitude_m, dtype=float)
    return np.sqrt(np.maximum(r * r - alt * alt, 0.0))


def in_panorama(
    cam_xy: np.ndarray, yaw_rad: np.ndarray, radius_m: np.ndarray, points_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which ground points a panoramic frame resolves: those within its ground disc.

    Same shapes and offsets as :func:`in_footprint` (right / forward in the heading's axes),
    so callers treat both camera models alike.
    """
    d = points_xy[None, :, :] - cam_xy[:, None, :]
    c = np.cos(yaw_rad)[:, None]
    s = np.sin(yaw_rad)[:, None]
    forward = d[..., 0] * c + d[..., 1] * s
    right = d[..., 0] * s - d[..., 1] * c
    r = np.broadcast_to(np.asarray(radius_m, dtype=float), yaw_rad.shape)[:, None]
    return np.hypot(forward, right) <= r, right, forward


def equirect_pixel(
    right_m: float | np.ndarray,
    forward_m: float | np.ndarray,
    drop_m: float | np.ndarray,
    width_px: int,
    height_px: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (u, v) of a point at camera offsets (right, forward) and ``drop_m`` below it.

    Azimuth 0 is the heading, at the image centre column, increasing to the right;
    elevation 0 is the centre row, the nadir the bottom row (a levelled 360° camera).
    """
    az = np.arctan2(np.asarray(right_m, dtype=float), np.asarray(forward_m, dtype=float))
    el = np.arctan2(-np.asarray(drop_m, dtype=float), np.hypot(right_m, forward_m))
    return width_px * (0.5 + az / (2 * math.pi)), height_px * (0.5 - el / math.pi)


def equirect_to_ground(
    u_px: float, v_px: float, pose: tuple[float, ...] | list[float], width_px: int, height_px: int
) -> list[float] | None:
    """Ground position ``[x, y, 0]`` of pixel (u, v) of a panoramic frame at ``pose``.

    The inverse of :func:`equirect_pixel` on flat ground at z = 0 (``pose`` is
    ``[x, y, z, roll, pitch, yaw]``, z the height above the ground); None for a pixel at or
    above the horizon, which never meets the ground.
    """
    x, y, z, yaw = float(pose[0]), float(pose[1]), float(pose[2]), float(pose[5])
    az = (float(u_px) / width_px - 0.5) * 2 * math.pi
    el = (0.5 - float(v_px) / height_px) * math.pi
    if el >= -1e-6 or z <= 0:
        return None
    rho = z / math.tan(-el)
    forward, right = rho * math.cos(az), rho * math.sin(az)
    c, s = math.cos(yaw), math.sin(yaw)
    return [round(x + forward * c + right * s, 3), round(y + forward * s - right * c, 3), 0.0]
