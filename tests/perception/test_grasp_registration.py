"""The final source registration: clouds decide what they show, the hand prior the rest."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import apply_T, make_T, rotation_angle_deg, rotvec_to_matrix
from vil_app.perception.grasp import GraspConfig, pre_grasp_cloud, register_motion, rest_observation


def _box_half(rng: np.random.Generator, n: int = 1500) -> np.ndarray:
    """Three faces of a 6 x 4 x 10 cm box (what a camera sees of it): no symmetry."""
    half = np.array([0.03, 0.02, 0.05])
    pts = []
    for axis in range(3):
        p = rng.uniform(-half, half, (n // 3, 3))
        p[:, axis] = half[axis]
        pts.append(p)
    return np.concatenate(pts) + np.array([0.4, 0.0, 0.05])


def _cylinder(rng: np.random.Generator, n: int = 1500) -> np.ndarray:
    """A full cylinder wall (radius 3.5 cm, 20 cm high): turning about its axis is invisible."""
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0, 0.2, n)
    return np.stack([0.4 + 0.035 * np.cos(a), 0.035 * np.sin(a), z], 1)


def _motion(rotvec: np.ndarray, t: np.ndarray, about: np.ndarray) -> np.ndarray:
    R = rotvec_to_matrix(rotvec)
    return make_T(R, about - R @ about + t)


def test_registration_corrects_a_wrong_hand_prior() -> None:
    rng = np.random.default_rng(0)
    cloud = _box_half(rng)
    true = _motion(np.array([0.0, 1.2, 0.3]), np.array([0.05, 0.2, 0.15]), cloud.mean(0))
    obs = apply_T(true, cloud) + rng.normal(0, 0.001, cloud.shape)
    prior = _motion(np.radians([8.0, -10.0, 6.0]), np.array([0.02, -0.015, 0.01]), apply_T(true, cloud).mean(0)) @ true
    M, cost = register_motion(cloud, obs, prior, (prior,), GraspConfig())
    assert np.isfinite(cost)
    # (the weak prior still pulls by a degree or two)
    assert rotation_angle_deg(M[:3, :3], true[:3, :3]) < 2.5
    assert np.linalg.norm(apply_T(M, cloud).mean(0) - apply_T(true, cloud).mean(0)) < 0.003
    # the prior alone is far off: the clouds did the work
    assert rotation_angle_deg(prior[:3, :3], true[:3, :3]) > 12


def test_turn_about_a_symmetry_axis_comes_from_the_prior() -> None:
    rng = np.random.default_rng(1)
    cloud = _cylinder(rng)
    axis_pt = np.array([0.4, 0.0, 0.1])
    true = _motion(np.array([1.3, 0.0, 0.0]), np.array([0.0, 0.1, 0.2]), axis_pt)
    obs = apply_T(true, cloud) + rng.normal(0, 0.001, cloud.shape)
    # the prior: the true motion turned 30 deg about the object's own axis (world z before the
    # motion) and tilted 8 deg; the clouds fix the tilt, nothing in them fixes the turn
    spin = _motion(np.radians([0.0, 0.0, 30.0]), np.zeros(3), axis_pt)
    tilt = _motion(np.radians([8.0, 0.0, 0.0]), np.zeros(3), apply_T(true, axis_pt[None])[0])
    prior = tilt @ true @ spin
    M, _ = register_motion(cloud, obs, prior, (prior,), GraspConfig())
    axis_est, axis_true = M[:3, :3] @ [0, 0, 1.0], true[:3, :3] @ [0, 0, 1.0]
    assert np.degrees(np.arccos(np.clip(axis_est @ axis_true, -1, 1))) < 1.5
    # the turn about the axis stays the prior's (within a few degrees)
    assert abs(rotation_angle_deg(M[:3, :3], true[:3, :3]) - 30.0) < 4.0


def test_rest_observation_crops_near_the_predictions_and_pre_grasp_cloud_follows_the_track() -> None:
    rng = np.random.default_rng(2)
    cloud = _box_half(rng, 600)
    far = cloud + np.array([0.3, 0.0, 0.0])
    obs = rest_observation([np.concatenate([cloud, far])], [cloud], GraspConfig())
    assert len(obs) > 100 and np.all(obs[:, 0] < 0.5)
    shift = make_T(None, np.array([0.0, 0.0, 0.01]))
    T = np.stack([np.eye(4), shift])
    seen = (cloud, apply_T(shift, cloud))
    pre = pre_grasp_cloud(T, seen, 1)
    assert abs(pre[:, 2].mean() - (cloud[:, 2].mean() + 0.01)) < 0.002
