"""ARMAR-DE arm IK (pinocchio DLS): FK/IK round trip, joint limits, unreachable poses."""

from __future__ import annotations

import numpy as np
import pytest

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, rotation_angle_deg
from vil_app.motion.ik import ArmKinematics


@pytest.mark.parametrize("side", ["right", "left"])
def test_fk_ik_round_trip(side: str) -> None:
    arm = ArmKinematics(side)
    rng = np.random.default_rng(3)
    for _ in range(8):
        q = arm.random_q(rng)
        T = arm.fk(q)
        res = arm.ik(T, rng=rng)
        assert res.success
        T2 = arm.fk(res.q)
        assert np.linalg.norm(T2[:3, 3] - T[:3, 3]) < 1e-3
        assert rotation_angle_deg(T2[:3, :3], T[:3, :3]) < 0.5
        assert np.all(res.q >= arm.lower - 1e-9) and np.all(res.q <= arm.upper + 1e-9)


def test_table_top_grasp_reachable_and_far_pose_unreachable() -> None:
    arm = ArmKinematics("right")
    R_down = np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    res = arm.ik(make_T(R_down, [0.55, -0.2, 0.85]))
    assert res.success and res.reason == "ok"
    far = make_T(R_down, [2.0, -0.2, 0.85])
    res = arm.ik(far)
    assert not res.success and res.reason == "unreachable"
    with pytest.raises(VilError, match="cannot reach"):
        arm.ik_or_raise(far)


def test_head_look_at_points_the_camera() -> None:
    from vil_app.geometry.se3 import invert_T
    from vil_app.motion.ik import head_look_at
    from vil_app.robots import get_robot

    robot = get_robot("armar-de-sim")
    q = robot.keyframe("home")
    for target in [np.array([1.0, -0.2, 0.75]), np.array([0.8, 0.3, 0.9])]:
        head = head_look_at(robot.link_poses, q, target)
        T = robot.link_poses({**q, **head})[robot.camera.link]
        d = invert_T(T)[:3, :3] @ (target - T[:3, 3])
        assert np.degrees(np.arctan2(np.linalg.norm(d[:2]), d[2])) < 2.0
    # a point too steeply below the head: the pitch stops at its limit
    head = head_look_at(robot.link_poses, q, np.array([0.4, 0.0, 0.75]))
    assert head["Neck_2_Pitch"] == pytest.approx(0.8)
