"""The arm's sphere cover (from the URDF's collision shapes) against SAPIEN's own links and
contacts: an object where the checker sees the forearm is touched by the simulated forearm; the
same object moved away is neither touched nor flagged; the table counts only beneath it."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T
from vil_app.motion.arm_collision import ArmPathChecker, ArmSpheres
from vil_app.objects.base import ObjectInstance
from vil_app.sim.robot_sim import RobotSim


def _box_points(centre: np.ndarray, size: float) -> tuple[trimesh.Trimesh, np.ndarray]:
    m = trimesh.creation.box([size, size, size])
    pts = np.asarray(trimesh.sample.sample_surface(m, 2000, seed=0)[0]) + centre
    return m, pts


def _forearm_contact(sim: RobotSim, name: str) -> bool:
    for c in sim.scene.get_contacts():
        names = {b.entity.name for b in c.bodies}
        if name in names and "right_forearm" in names:
            return True
    return False


def _right_arm() -> tuple[RobotSim, ArmSpheres, np.ndarray, np.ndarray]:
    """A robot scene, the right arm's sphere cover, its joint values now and the base pose."""
    sim = RobotSim()
    spheres = ArmSpheres(sim.arm("right"), str(sim.robot.urdf_path))
    return sim, spheres, sim.chain_q("right"), sim.link_pose("platform")


def test_sphere_cover_matches_the_simulated_forearm() -> None:
    sim, spheres, q, T_wb = _right_arm()
    # the pinocchio geometry agrees with SAPIEN's link poses: the elbow's sphere sits at its link
    c_world = spheres.centres(q) @ T_wb[:3, :3].T + T_wb[:3, 3]
    assert np.min(np.linalg.norm(c_world - sim.link_pose("right_elbow")[:3, 3], axis=1)) < 1e-3

    # a block hanging on the forearm's middle sphere: flagged, and SAPIEN reports the contact
    forearm = sim.link_pose("right_forearm")
    mid = forearm[:3, :3] @ np.array([0.0, 0.0, -0.182]) + forearm[:3, 3]
    side = forearm[:3, :3] @ np.array([1.0, 0.0, 0.0])
    centre = mid + side * (0.038 + 0.02 - 0.005)  # 5 mm into the forearm's cylinder
    mesh, pts = _box_points(centre, 0.04)
    checker = ArmPathChecker(spheres, T_wb, pts)
    assert checker.first_collision(q[None]) == 0
    # 10 cm further out: free for both
    far = centre + side * 0.10
    _, pts_far = _box_points(far, 0.04)
    sim.add_object(ObjectInstance("box", "block", mesh, {}), make_T(t=centre), "block")
    sim.add_object(ObjectInstance("box", "far", mesh, {}), make_T(t=far), "far")
    sim.step(2)  # (free blocks: pushed out and falling after a few steps)
    assert _forearm_contact(sim, "block")
    assert not _forearm_contact(sim, "far")
    assert ArmPathChecker(spheres, T_wb, pts_far).first_collision(q[None]) == -1
    assert ArmPathChecker(spheres, T_wb, pts_far).clearance(q) > 0.05


def test_table_counts_only_beneath_the_arm() -> None:
    sim, spheres, q, T_wb = _right_arm()
    z_elbow = float(sim.link_pose("right_elbow")[2, 3])

    def plane_at(z: float, over: bool):
        return lambda p: np.where(np.full(len(p), over), p[:, 2] - z, np.inf)

    assert ArmPathChecker(spheres, T_wb, np.empty((0, 3)), plane_at(z_elbow + 0.1, True)).first_collision(q[None]) == 0
    assert ArmPathChecker(spheres, T_wb, np.empty((0, 3)), plane_at(z_elbow + 0.1, False)).first_collision(q[None]) == -1
    assert ArmPathChecker(spheres, T_wb, np.empty((0, 3)), plane_at(z_elbow - 0.3, True)).first_collision(q[None]) == -1
    # along a trajectory, the first configuration that dips into the table is flagged
    q_down = q.copy()
    q_down[spheres.arm.joint_names.index("ArmR2_Sho1")] += 0.6
    lows = [float(np.min((spheres.centres(x) @ T_wb[:3, :3].T + T_wb[:3, 3])[:, 2] - spheres.radii)) for x in (q, q_down)]
    assert abs(lows[0] - lows[1]) > 0.02
    z_mid = 0.5 * (lows[0] + lows[1])
    path = np.stack([q, q, q_down]) if lows[1] < lows[0] else np.stack([q_down, q_down, q])
    assert ArmPathChecker(spheres, T_wb, np.empty((0, 3)), plane_at(z_mid, True)).first_collision(path) == 2


def test_the_wrist_check_at_a_palm_pose_agrees_with_the_whole_arm_at_its_joints() -> None:
    sim, spheres, q, T_wb = _right_arm()
    assert 0 < np.count_nonzero(spheres.hand_rigid) < len(spheres.radii)
    rng = np.random.default_rng(0)
    for _ in range(3):  # the palm-fixed spheres follow the palm at any joint values
        x = spheres.arm.random_q(rng)
        T_world_palm = T_wb @ spheres.arm.fk(x)
        c_world = spheres.centres(x)[spheres.hand_rigid] @ T_wb[:3, :3].T + T_wb[:3, 3]
        predicted = spheres.hand_centres @ T_world_palm[:3, :3].T + T_world_palm[:3, 3]
        assert np.max(np.linalg.norm(predicted - c_world, axis=1)) < 1e-9
    T_world_palm = T_wb @ spheres.arm.fk(q)
    wrist = spheres.hand_centres[0] @ T_world_palm[:3, :3].T + T_world_palm[:3, 3]
    _, at_wrist = _box_points(wrist + [0.0, 0.0, spheres.radii[spheres.hand_rigid][0] + 0.015], 0.02)
    blocked = ArmPathChecker(spheres, T_wb, at_wrist)
    assert blocked.wrist_collides(T_world_palm) and blocked.first_collision(q[None]) == 0
    # an obstacle at the elbow blocks the arm, not the wrist: the pre-check does not judge it
    elbow = sim.link_pose("right_elbow")[:3, 3]
    _, at_elbow = _box_points(elbow, 0.04)
    beside = ArmPathChecker(spheres, T_wb, at_elbow)
    assert not beside.wrist_collides(T_world_palm) and beside.first_collision(q[None]) == 0
