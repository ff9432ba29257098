"""ARMAR-DE in a SAPIEN scene: head camera sees the table, look_at, PD tracking of IK
waypoints, and grasping a cylinder with the robot's own hand."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T, rotation_angle_deg
from vil_app.objects.base import ObjectInstance
from vil_app.sim.robot_sim import RobotSim


def _cylinder() -> ObjectInstance:
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.15, sections=32)
    mesh.apply_translation([0, 0, 0.075])
    return ObjectInstance("cylinder", "cylinder_r30", mesh, {})


def test_head_camera_sees_table_and_object() -> None:
    sim = RobotSim()
    sim.add_object_on_table(_cylinder(), 0.6, -0.1, 0.3, "cyl")
    assert abs(sim.object_pose("cyl")[2, 3] - sim.table_top) < 0.002
    head = sim.look_at(np.array([0.6, -0.1, 0.8]))
    sim.settle(0.5)
    T_cam = sim.T_world_camera()
    d = invert_T(T_cam)[:3, :3] @ (np.array([0.6, -0.1, 0.8]) - T_cam[:3, 3])
    assert np.degrees(np.arctan2(np.linalg.norm(d[:2]), d[2])) < 8.0  # optical axis on the target
    frame = sim.render_head_camera()
    assert frame.depth.shape == (288, 320)
    table = frame.seg == 1
    assert table.mean() > 0.2  # the table fills a good part of the image
    assert (frame.seg == 2).sum() > 50  # the cylinder is visible
    assert np.all(frame.depth[table] > 0.3) and np.all(frame.depth[table] < 3.0)
    assert set(head) == {"Neck_1_Yaw", "Neck_2_Pitch"}


def test_execute_hand_poses_tracks_ik_waypoints() -> None:
    sim = RobotSim()
    R_down = np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    poses = [make_T(R_down, [0.5, -0.25, 1.0]), make_T(R_down, [0.6, -0.15, 0.95])]
    res = sim.execute_hand_poses("right", poses, [1.0, 1.0])
    assert res.final_error < 0.01
    T = sim.link_pose("right_palm")
    assert np.linalg.norm(T[:3, 3] - poses[-1][:3, 3]) < 0.01
    assert rotation_angle_deg(T[:3, :3], poses[-1][:3, :3]) < 2.0
    with pytest.raises(VilError, match="unreachable"):
        sim.plan_hand_poses("right", [make_T(R_down, [1.8, -0.2, 0.9])])


def test_a_fast_joint_move_is_slowed_to_the_velocity_limits() -> None:
    sim = RobotSim()
    names = sim.arm("right").joint_names
    q0 = np.array([sim.qpos()[n] for n in names])
    j = names.index("ArmR7_Wri1")
    q1 = q0.copy()
    q1[j] += 0.5  # half a radian of the wrist asked in 0.05 s: 10 rad/s, its URDF limit is 2 rad/s
    res = sim.track_arm("right", q1[None], [0.05])
    limit = sim.cfg.joint_speed_fraction * sim.robot.velocity_limits["ArmR7_Wri1"]
    assert res.steps * sim.dt >= 0.5 / limit - sim.dt
    assert abs(sim.qpos()["ArmR7_Wri1"] - q1[j]) < 0.05  # PD lag 0.1 s after the end


@pytest.mark.slow
def test_robot_hand_grasps_and_lifts_cylinder() -> None:
    sim = RobotSim()
    sim.add_object(_cylinder(), make_T(t=[0.55, -0.2, 0.75]), "cyl")
    sim.settle(0.2)
    # side grasp from the robot's side: approach +x, hand x down, axis at hand (., 0.02, 0.04)
    R = np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]])
    T_obj_hand = make_T(R, [0.0, 0.0, 0.08]) @ np.linalg.inv(make_T(t=[0.0, 0.02, 0.04]))
    assert sim.grasp("right", "cyl", T_obj_hand)
    assert sim.holds("right", "cyl")
    sim.release("right")
    sim.settle(0.5)
    assert not sim.holds("right", "cyl")
