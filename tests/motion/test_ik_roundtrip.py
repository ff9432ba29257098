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
