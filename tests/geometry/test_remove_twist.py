"""Swing-twist: the turn about an axis is dropped, the tilt of the axis is kept."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import (
    make_T,
    random_rotation,
    remove_twist,
    remove_twist_about_line,
    rotation_angle_deg,
    rotvec_to_matrix,
)


def test_remove_twist_keeps_the_swing() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = random_rotation(rng)
        S = remove_twist(R, axis)
        # the axis goes where R sends it
        assert np.allclose(S @ axis, R @ axis, atol=1e-9)
        # what is left of R is a pure turn about the axis
        T = S.T @ R
        assert np.allclose(T @ axis, axis, atol=1e-9)
        # and the swing is the smallest rotation taking the axis there
        tilt = np.degrees(np.arccos(np.clip(axis @ (R @ axis), -1.0, 1.0)))
        assert abs(rotation_angle_deg(S, np.eye(3)) - tilt) < 1e-6
    assert rotation_angle_deg(remove_twist(rotvec_to_matrix(np.array([0.0, 0.0, 1.3])), np.array([0.0, 0.0, 1.0])), np.eye(3)) < 1e-9


def test_remove_twist_about_a_line_off_the_origin() -> None:
    """A mug turned about its own axis (which misses the origin) and then tilted: without the
    turn about that axis, only the tilt is left, and the axis still goes where it went."""
    rng = np.random.default_rng(5)
    point, direction = np.array([0.6, -0.3, 0.8]), np.array([0.0, 0.0, 1.0])
    spin = make_T(rotvec_to_matrix(np.array([0.0, 0.0, 1.2])))
    about_axis = make_T(t=point) @ spin @ make_T(t=-point)
    # a pure turn about the line is nothing at all without it
    assert np.allclose(remove_twist_about_line(about_axis, point, direction), np.eye(4), atol=1e-9)
    for _ in range(10):
        T = make_T(random_rotation(rng), rng.normal(scale=0.05, size=3)) @ about_axis
        S = remove_twist_about_line(T, point, direction)
        # every point on the line goes where T sends it; the axis direction too
        for s_ in (-0.1, 0.0, 0.2):
            x = np.append(point + s_ * direction, 1.0)
            assert np.allclose(S @ x, T @ x, atol=1e-9)
        # and S differs from T by a turn about the line only
        D = np.linalg.inv(S) @ T
        assert np.allclose(D[:3, :3] @ direction, direction, atol=1e-9)
        assert np.allclose(D @ np.append(point, 1.0), np.append(point, 1.0), atol=1e-9)
