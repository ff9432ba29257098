"""SE(3), quaternions and sampling helpers; pure numpy."""

from vil_app.geometry.se3 import (
    apply_T,
    invert_T,
    make_T,
    quat_wxyz_to_matrix,
    matrix_to_quat_wxyz,
    random_rotation,
    rotation_angle_deg,
    rotvec_to_matrix,
    look_at_rotation,
)

__all__ = [
    "apply_T",
    "invert_T",
    "make_T",
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "random_rotation",
    "rotation_angle_deg",
    "rotvec_to_matrix",
    "look_at_rotation",
]
