"""Poses defined by a category generator's semantic keypoints (for the show command, benchmarks
and tests): the grasp a human would demonstrate on each category, in the canonical frame."""

from __future__ import annotations

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T

# categories whose instances are rotationally symmetric about the principal axis (yaw ambiguous)
SYMMETRIC = frozenset({"bottle", "bowl"})


def _frame(position: np.ndarray, approach: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Hand-frame convention (docs/hand_frame.md): +z approach, +y towards the fingers (here: up)."""
    z = approach / np.linalg.norm(approach)
    y = up - np.dot(up, z) * z
    y /= np.linalg.norm(y)
    return make_T(np.stack([np.cross(y, z), y, z], axis=1), position)


def semantic_grasp(instance) -> np.ndarray:
    """``T_obj_grasp`` of a side grasp at the category's semantic part: mug handle, bottle neck,
    bowl and container rim; approach towards the principal axis, fingers up."""
    kp = instance.keypoints
    up = np.asarray(instance.principal_axis, dtype=np.float64)
    keys = {"mug": "handle_centre", "bottle": "neck_centre", "bowl": "rim_px", "container": "rim_px"}
    if instance.category not in keys or keys[instance.category] not in kp:
        raise VilError(f"no semantic grasp defined for category {instance.category!r}")
    p = np.asarray(kp[keys[instance.category]], dtype=np.float64)
    radial = p - np.dot(p, up) * up
    return _frame(p, -radial, up)
