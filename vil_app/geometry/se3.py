"""Rigid transforms as 4x4 float64 arrays named ``T_<to>_<from>``.

Quaternions here are always ``quat_wxyz`` (SAPIEN's order); SciPy uses xyzw, so conversions go
through these helpers.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (or a batch ``(..., 4, 4)``)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def apply_T(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Transform ``(N, 3)`` points by ``T``."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(np.roll(q, -1, axis=-1)).as_matrix()


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    return np.roll(Rotation.from_matrix(R).as_quat(), 1, axis=-1)


def rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(v).as_matrix()


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Axis times angle (rad) of a rotation matrix."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def random_rotation(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Uniform random rotation(s) on SO(3)."""
    return Rotation.random(n, random_state=rng).as_matrix()


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float | np.ndarray:
    """Geodesic angle between rotations, in degrees."""
    R = np.swapaxes(R_a, -1, -2) @ R_b
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def look_at_rotation(forward: np.ndarray, up_hint: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Rotation whose z axis is ``forward`` and whose y axis points as far from ``up_hint`` as
    possible (OpenCV camera: x right, y down, z forward)."""
    z = np.asarray(forward, dtype=np.float64)
    z = z / np.linalg.norm(z)
    up = np.asarray(up_hint, dtype=np.float64)
    if abs(np.dot(up, z)) > 0.999:
        up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to the unit vector ``d`` and to each other (``d`` (3,) or each
    row of ``d`` (N, 3)): ``e1 = d x h`` with ``h`` the x axis (the y axis where ``d`` is near x),
    ``e2 = d x e1``."""
    d = np.asarray(d, dtype=np.float64)
    rows = np.atleast_2d(d)
    helper = np.where(np.abs(rows[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(rows, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(rows, e1)
    return (e1, e2) if d.ndim == 2 else (e1[0], e2[0])


def remove_twist(R: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The swing part of rotation ``R`` (swing-twist decomposition): ``R`` without its turn about
    the unit ``axis``. For an object symmetric about ``axis`` that turn is unobservable."""
    from scipy.spatial.transform import Rotation

    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    p = float(np.dot([x, y, z], a)) * a
    twist = np.array([p[0], p[1], p[2], w])
    n = float(np.linalg.norm(twist))
    if n < 1e-12:  # a half turn about an axis orthogonal to ``axis``: no twist to remove
        return np.asarray(R, dtype=np.float64).copy()
    return (Rotation.from_quat([x, y, z, w]) * Rotation.from_quat(twist / n).inv()).as_matrix()


def remove_twist_about_line(T: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Rigid motion ``T`` without its turn about the line through ``point`` along ``direction``:
    the swing part of its rotation, and ``point`` still carried where ``T`` carries it."""
    R = remove_twist(T[:3, :3], direction)
    return make_T(R, T[:3, :3] @ point + T[:3, 3] - R @ point)
