"""Which turns about an object's axis leave its surface in place (placement goals may be turned
by them): any for a cylinder, 180 deg for a box, none for an off-axis box."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T
from vil_app.grasping.inference import symmetric_yaws

YAWS = (45.0, 90.0, 180.0)


def _points(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.asarray(trimesh.sample.sample_surface(mesh, 4000, seed=1)[0])


def test_cylinder_any_yaw() -> None:
    assert symmetric_yaws(_points(trimesh.creation.cylinder(0.07, 0.06)), np.eye(4), YAWS) == list(YAWS)


def test_box_half_turn_only() -> None:
    box = _points(trimesh.creation.box([0.26, 0.16, 0.09]))
    assert symmetric_yaws(box, np.eye(4), YAWS) == [180.0]


def test_frame_off_the_axis_breaks_symmetry() -> None:
    cyl = _points(trimesh.creation.cylinder(0.07, 0.06))
    assert symmetric_yaws(cyl, make_T(t=[0.05, 0.0, 0.0]), YAWS) == []
