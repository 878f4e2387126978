"""The ASV's forward pinhole camera: configuration, extrinsics and projection.

Frames: world is east-north-up (metres); the camera frame is x right, y down, z forward
(optical axis). Pose ``(east_m, north_m, heading_rad)`` is the ASV's; the camera sits
``mount_height_m`` above the water on the ASV's centre, looking along the heading, tilted by
``pitch_deg`` (negative: down). Pixels: ``u`` to the right, ``v`` down, origin at the top-left
corner of the image, pixel ``(i, j)`` covering ``[i, i+1) x [j, j+1)``.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

Pose = tuple[float, float, float]


class CameraConfig(BaseModel):
    """Onboard RGB camera; defaults are those of a small ASV's bow camera."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(default=640, ge=16, le=4096, description="pixels")
    height: int = Field(default=480, ge=16, le=4096, description="pixels")
    hfov_deg: float = Field(default=80.0, gt=10, lt=170, description="horizontal field of view")
    mount_height_m: float = Field(default=1.5, gt=0.2, le=20, description="lens above the water")
    pitch_deg: float = Field(default=-3.0, ge=-30, le=30, description="tilt; negative looks down")
    #: Objects and structures farther than this are not drawn (their truth box is None).
    max_range_m: float = Field(default=400.0, gt=10)
    #: Near clipping distance along the optical axis.
    near_m: float = Field(default=0.3, gt=0.01, le=5)


class PinholeCamera:
    """Intrinsics and world-to-image projection for one ``CameraConfig``."""

    def __init__(self, config: CameraConfig) -> None:
        self.config = config
        self.width, self.height = config.width, config.height
        self.fx = 0.5 * config.width / math.tan(math.radians(config.hfov_deg) / 2)
        self.fy = self.fx  # square pixels
        self.cx, self.cy = 0.5 * config.width, 0.5 * config.height
        self.pitch = math.radians(config.pitch_deg)
        #: Image row (float) of the horizon: the camera has no roll, so it is one row.
        self.horizon_v = self.cy + self.fy * math.tan(self.pitch)

    # ------------------------------------------------------------------ extrinsics
    def rotation(self, heading_rad: float) -> np.ndarray:
        """World (east, north, up) -> camera (right, down, forward) rotation, shape (3, 3)."""
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        level = np.array([c, s, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        right = np.array([s, -c, 0.0])
        forward = cp * level + sp * up
        down = sp * level - cp * up
        return np.stack([right, down, forward])

    def origin(self, pose: Pose) -> np.ndarray:
        """Lens position in the world (east, north, up), metres."""
        return np.array([pose[0], pose[1], self.config.mount_height_m])

    def to_camera(self, points_world: np.ndarray, pose: Pose) -> np.ndarray:
        """World points (N, 3) -> camera-frame points (N, 3), metres."""
        return (points_world - self.origin(pose)) @ self.rotation(pose[2]).T

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) with z > 0 -> pixel coordinates (N, 2) as (u, v)."""
        z = points_cam[:, 2]
        return np.stack(
            [self.cx + self.fx * points_cam[:, 0] / z, self.cy + self.fy * points_cam[:, 1] / z], axis=1
        )

    # ------------------------------------------------------------------ rays
    def column_offsets(self, width: int | None = None) -> np.ndarray:
        """Normalised image x, (u - cx) / fx, at the centre of each of ``width`` columns."""
        width = width or self.width
        u = (np.arange(width) + 0.5) * (self.width / width)
        return (u - self.cx) / self.fx

    def row_offsets(self, rows: np.ndarray) -> np.ndarray:
        """Normalised image y, (v - cy) / fy, at pixel-centre rows ``rows`` (float array)."""
        return (rows + 0.5 - self.cy) / self.fy

    def row_elevation(self, rows: np.ndarray) -> np.ndarray:
        """Elevation angle (radians, up positive) of the image centre column at ``rows``."""
        return self.pitch - np.arctan(self.row_offsets(rows))

    def sea_row_geometry(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where pixel rows below the horizon meet the water.

        Returns:
            ``(forward_m, lateral_scale)`` per row: the hit point of pixel ``(u, v)`` is
            ``forward_m[v]`` metres ahead (level heading) and ``lateral_scale[v] * x_n(u)`` metres
            to the right, with ``x_n`` from ``column_offsets``.
        """
        y = self.row_offsets(rows)
        sp, cp = math.sin(self.pitch), math.cos(self.pitch)
        drop = np.maximum(y * cp - sp, 1e-6)  # downward component of the ray
        t = self.config.mount_height_m / drop
        return t * (y * sp + cp), t
