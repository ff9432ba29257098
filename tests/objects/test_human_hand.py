"""The articulated human hand model: FK, palm frame (docs/hand_frame.md), mesh, pre-shapes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, random_rotation
from vil_app.objects import human_hand as hh


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return make_T(random_rotation(rng), rng.uniform(-0.5, 0.5, 3))


def test_fk_count_order_and_bone_lengths() -> None:
    rng = np.random.default_rng(0)
    T = _random_pose(rng)
    q = rng.uniform(hh.JOINT_LOWER, hh.JOINT_UPPER)
    kp = hh.forward_kinematics(T, q)
    assert kp.shape == (21, 3)
    assert hh.KEYPOINT_NAMES[0] == "wrist" and hh.KEYPOINT_NAMES[1:5] == ("thumb1", "thumb2", "thumb3", "thumb4")
    assert hh.KEYPOINT_NAMES[5] == "index1" and hh.KEYPOINT_NAMES[17] == "pinky1"
    np.testing.assert_allclose(kp[0], T[:3, 3], atol=1e-12)
    # bone lengths do not depend on the joint angles
    L = hh.segment_lengths()
    for f in range(4):
        chain = kp[[5 + 4 * f, 6 + 4 * f, 7 + 4 * f, 8 + 4 * f]]
        np.testing.assert_allclose(np.linalg.norm(np.diff(chain, axis=0), axis=1), L[3 + 3 * f : 6 + 3 * f], atol=1e-9)
    # flat hand: fingertips ahead of the wrist (+y), middle finger longest, adult size
    kp0 = hh.forward_kinematics(np.eye(4), np.zeros(20))
    assert 0.17 < kp0[12, 1] < 0.21
    assert kp0[12, 1] > kp0[8, 1] and kp0[12, 1] > kp0[20, 1]
    assert kp0[4, 0] > 0.05  # right thumb on +x


def test_flexion_moves_towards_the_palm_normal() -> None:
    q = np.zeros(20)
    q[4:8] = [1.0, 0.0, 1.0, 0.5]
    kp = hh.forward_kinematics(np.eye(4), q)
    assert kp[8, 2] > 0.03  # index tip moved along +z (palm side)


def test_batched_and_torch_fk_agree() -> None:
    rng = np.random.default_rng(1)
    T = np.stack([_random_pose(rng) for _ in range(16)])
    q = rng.uniform(hh.JOINT_LOWER, hh.JOINT_UPPER, (16, 20))
    kp = hh.forward_kinematics(T, q)
    assert kp.shape == (16, 21, 3)
    np.testing.assert_allclose(kp[3], hh.forward_kinematics(T[3], q[3]), atol=1e-12)
    for side in ("right", "left"):
        qt = torch.tensor(q, requires_grad=True)
        kt = hh.forward_kinematics_torch(torch.tensor(T), qt, side=side)
        np.testing.assert_allclose(kt.detach().numpy(), hh.forward_kinematics(T, q, side=side), atol=1e-9)
        kt.sum().backward()
        assert qt.grad is not None and torch.isfinite(qt.grad).all() and qt.grad.abs().sum() > 0
    with pytest.raises(VilError):
        hh.forward_kinematics(T, q[:3])


@pytest.mark.parametrize("side", ["right", "left"])
def test_palm_frame_matches_hand_frame_doc(side: str) -> None:
    rng = np.random.default_rng(2)
    T = _random_pose(rng)
    q = hh.preshape("open")
    P = hh.palm_frame(T, q, side=side)
    R = P[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    kp = hh.forward_kinematics(T, q, side=side)
    wrist, idx, mid, pinky = kp[0], kp[5], kp[9], kp[17]
    # +y: wrist -> middle knuckle
    y = (mid - wrist) / np.linalg.norm(mid - wrist)
    np.testing.assert_allclose(R[:, 1], y, atol=1e-9)
    # origin: half-way from the knuckle midpoint to the wrist, on the palm surface (+z)
    centre = 0.5 * (0.5 * (idx + pinky) + wrist)
    off = P[:3, 3] - centre
    np.testing.assert_allclose(off, R[:, 2] * hh.HandDimensions().palm_half_thickness, atol=1e-9)
    # +z: the side the fingers flex to (the palm normal)
    q_curl = np.zeros(20)
    q_curl[4:] = [0.8, 0.0, 0.6, 0.3] * 4
    tips = hh.forward_kinematics(T, q_curl, side=side)[[8, 12, 16, 20]]
    assert np.all((tips - P[:3, 3]) @ R[:, 2] > 0.01)
    # +x: towards the thumb for a right hand, away from it for a left hand
    thumb_x = (kp[2] - P[:3, 3]) @ R[:, 0]
    assert (thumb_x > 0) == (side == "right")
    # keypoint-based estimate and the wrist inverse relation
    np.testing.assert_allclose(hh.palm_frame_from_keypoints(kp, side=side), P, atol=1e-9)
    np.testing.assert_allclose(hh.wrist_from_palm(P, side=side), T, atol=1e-12)


def test_mesh_size_and_budget() -> None:
    m = hh.hand_mesh(np.eye(4), hh.preshape("open"))
    assert 3000 <= len(m.faces) <= 6000
    hand_only = hh.hand_mesh(np.eye(4), np.zeros(20), with_forearm=False)
    ext = hand_only.bounds[1] - hand_only.bounds[0]
    assert 0.18 < ext[1] < 0.23  # wrist to middle fingertip ~19 cm + fingertip radius
    assert 0.12 < ext[0] < 0.20  # flat spread hand, thumb out
    kp = hh.forward_kinematics(np.eye(4), np.zeros(20))
    palm_breadth = kp[5, 0] - kp[17, 0] + 2 * hh.HandDimensions().palm_half_thickness
    assert 0.075 < palm_breadth < 0.10  # adult palm breadth ~8.5 cm
    assert 0.02 < ext[2] < 0.05  # flat hand thickness
    left = hh.hand_mesh(np.eye(4), np.zeros(20), side="left", with_forearm=False)
    np.testing.assert_allclose(left.bounds[:, 0], -hand_only.bounds[::-1, 0], atol=1e-9)


def test_preshapes() -> None:
    for name in ("open", "power", "pinch"):
        q = hh.preshape(name)
        assert q.shape == (20,) and np.all(q >= hh.JOINT_LOWER) and np.all(q <= hh.JOINT_UPPER)
    # a smaller cylinder needs a tighter wrap
    assert hh.preshape("power", diameter=0.02)[4] > hh.preshape("power", diameter=0.08)[4]
    kp = hh.forward_kinematics(np.eye(4), hh.closed_shape("pinch"))
    assert np.linalg.norm(kp[4] - kp[8]) < 0.03  # thumb meets the index in a closed pinch
    with pytest.raises(VilError):
        hh.preshape("fist")
