"""A bottle-like cylinder lying on the table and set rolling comes to rest while the scene
settles (angular damping standing in for rolling resistance); without it, it rolls on."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.objects.base import ObjectInstance
from vil_app.sim.robot_sim import RobotSceneConfig, RobotSim
from vil_app.sim.scene import rigid_body


def _rolling(damping: float) -> tuple[bool, float]:
    sim = RobotSim(RobotSceneConfig())
    m = trimesh.creation.cylinder(radius=0.03, height=0.2, sections=32)
    T = make_T(rotvec_to_matrix([np.pi / 2, 0.0, 0.0]), [0.7, 0.0, sim.table_top + 0.031])  # axis along y
    sim.add_object(ObjectInstance("bottle", "cyl", m, {}), T, "cyl")
    body = rigid_body(sim.objects["cyl"][1])
    body.set_angular_velocity(np.array([0.0, 1.5, 0.0]))  # about its axis: it rolls along x
    x0 = sim.object_pose("cyl")[0, 3]
    rests = sim.settle_until_rest(0.5, 4.0, rolling_damping=damping)
    assert abs(body.get_angular_damping() - 0.05) < 1e-6  # PhysX's default, restored
    return rests, float(sim.object_pose("cyl")[0, 3] - x0)


def test_a_rolling_bottle_comes_to_rest() -> None:
    rests, rolled = _rolling(2.0)
    assert rests
    assert abs(rolled) < 0.15
    rests_free, rolled_free = _rolling(0.0)
    assert not rests_free
    assert abs(rolled_free) > abs(rolled)
