"""ARMAR-DE with its own arm and hand: grasp a bottle, place it into the container, pour from
it into the bowl (canonical objects, hand-designed grasps and goals)."""

from __future__ import annotations

import numpy as np
import pytest

from vil_app.geometry.se3 import make_T
from vil_app.objects import get_category
from vil_app.sim.rearrange import pour_goal
from vil_app.sim.reference_grasps import bottle_body_grasp
from vil_app.sim.robot_sim import RobotSim


@pytest.mark.slow
def test_robot_places_and_pours_bottle() -> None:
    bottle = get_category("bottle").canonical()
    container, bowl = get_category("container").canonical(), get_category("bowl").canonical()
    sim = RobotSim()
    sim.add_object_on_table(bottle, 0.45, -0.35, 0.0, "bottle")
    sim.add_object_on_table(container, 0.65, -0.05, 0.0, "container")
    sim.settle(0.3)
    assert sim.grasp("right", "bottle", bottle_body_grasp(bottle))
    assert sim.holds("right", "bottle")
    sim.place_object("right", "bottle", make_T(t=sim.object_pose("container")[:3, 3] + [0, 0, 0.006]))
    res = sim.check_task("place", "bottle", "container")
    assert res.success, res.reason

    sim = RobotSim()
    sim.add_object_on_table(bottle, 0.45, -0.35, 0.0, "bottle")
    sim.add_object_on_table(bowl, 0.6, -0.1, 0.0, "bowl")
    sim.settle(0.3)
    assert sim.grasp("right", "bottle", bottle_body_grasp(bottle))
    sim.carry_object_to("right", "bottle", sim.object_pose("bowl") @ pour_goal(bottle, bowl, [-np.radians(120), 0, 0]))
    sim.settle(0.5)
    res = sim.check_task("pour", "bottle", "bowl")
    assert res.success, res.reason
