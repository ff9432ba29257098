"""Swing-twist: the turn about an axis is dropped, the tilt of the axis is kept."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import random_rotation, remove_twist, rotation_angle_deg, rotvec_to_matrix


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
