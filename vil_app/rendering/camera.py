"""Pinhole camera model (OpenCV convention: x right, y down, z forward)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vil_app.geometry.se3 import look_at_rotation, make_T


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float) -> "Intrinsics":
        fx = width / (2.0 * np.tan(np.radians(hfov_deg) / 2.0))
        fy = height / (2.0 * np.tan(np.radians(vfov_deg) / 2.0))
        return cls(width, height, fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def azure_kinect_nfov(cls) -> "Intrinsics":
        """Azure Kinect depth NFOV unbinned: 640x576, 75x65 deg."""
        return cls.from_fov(640, 576, 75.0, 65.0)

    @classmethod
    def azure_kinect_nfov_binned(cls) -> "Intrinsics":
        """Azure Kinect depth NFOV 2x2 binned: 320x288, 75x65 deg."""
        return cls.from_fov(320, 288, 75.0, 65.0)

    def scaled(self, factor: float) -> "Intrinsics":
        return Intrinsics(
            int(round(self.width * factor)),
            int(round(self.height * factor)),
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
        )


def look_at(
    eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])
) -> np.ndarray:
    """``T_world_cam`` of a camera at ``eye`` looking at ``target`` with image-up towards ``up``."""
    eye = np.asarray(eye, dtype=np.float64)
    R = look_at_rotation(np.asarray(target, dtype=np.float64) - eye, up)
    return make_T(R, eye)


def backproject(depth: np.ndarray, K: Intrinsics, mask: np.ndarray | None = None) -> np.ndarray:
    """Pixels with valid depth (> 0) to ``(N, 3)`` points in the camera frame."""
    h, w = depth.shape
    v, u = np.nonzero((depth > 0) if mask is None else (mask & (depth > 0)))
    z = depth[v, u].astype(np.float64)
    x = (u - K.cx) / K.fx * z
    y = (v - K.cy) / K.fy * z
    return np.stack([x, y, z], axis=1)
