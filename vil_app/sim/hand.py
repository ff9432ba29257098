"""The ARMAR-DE hand in SAPIEN: coupled finger drives and the drive-controlled floating hand.

Coupling (fingers, thumb -> 14 joints) is implemented with PD drives: each finger joint's drive
target is ``actuator value * closed angle`` (the URDF ``<mimic>`` multipliers). With limited drive
force, a finger that touches the object stops while the others go on closing, which mimics the
real hand's underactuated, shape-adaptive closing better than rigid gear constraints would.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from vil_app.geometry.se3 import invert_T, make_T
from vil_app.paths import robots_dir
from vil_app.robots.armar_de_description import HAND, hand_actuated_coupling
from vil_app.sim.scene import PhysicsConfig, T_from_pose, pose_from_T

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import sapien

FLOAT_JOINTS = ("float_x", "float_y", "float_z", "float_rx", "float_ry", "float_rz")
HAND_COLLISION_GROUP = 1 << 3  # bit in collision group word 2: hand links never collide with each other


class HandDrive:
    """Drives the 14 finger joints of one hand from two actuator values in [0, 1]."""

    def __init__(self, articulation: sapien.physx.PhysxArticulation, prefix: str) -> None:
        coupling = hand_actuated_coupling(prefix)
        self.joints: list[tuple[sapien.physx.PhysxArticulationJoint, str, float]] = []
        for j in articulation.get_active_joints():
            if j.name in coupling:
                act, closed = coupling[j.name]
                self.joints.append((j, act, closed))
        if len(self.joints) != 14:
            raise ValueError(f"expected 14 finger joints with prefix {prefix!r}, found {len(self.joints)}")
        for j, _, _ in self.joints:
            j.set_drive_properties(HAND.finger_stiffness, HAND.finger_damping, HAND.finger_force_limit, "force")
            j.set_friction(0.0)
        self.values = {"fingers": 0.0, "thumb": 0.0}

    def set(self, fingers: float, thumb: float | None = None) -> None:
        """Drive targets for closing values (0 open, 1 fully closed; ``thumb`` defaults to
        ``fingers``). Targets beyond the contact angle make the fingers squeeze."""
        thumb = fingers if thumb is None else thumb
        self.values = {"fingers": float(fingers), "thumb": float(thumb)}
        for j, act, closed in self.joints:
            j.set_drive_target(float(self.values[act] * closed))


def set_no_self_collision(links: list[sapien.physx.PhysxArticulationLinkComponent], bit: int = HAND_COLLISION_GROUP) -> None:
    """Hand links share an 'ignore' bit (collision group word 2) so they never collide with
    each other; they still collide with everything else."""
    for link in links:
        for shape in link.get_collision_shapes():
            g = list(shape.get_collision_groups())
            g[2] |= bit
            shape.set_collision_groups(g)


def set_link_material(links: list[sapien.physx.PhysxArticulationLinkComponent], material: sapien.physx.PhysxMaterial) -> None:
    for link in links:
        for shape in link.get_collision_shapes():
            shape.set_physical_material(material)


class FloatingHand:
    """The hand alone on six drive-controlled virtual joints (x, y, z, rx, ry, rz) attached to a
    fixed root. The root is placed at a reference pose ``T_world_ref``; the hand's pose is the
    reference composed with the virtual joints, tracked by stiff PD drives so contacts push back."""

    def __init__(self, scene: sapien.Scene, side: str = "right", cfg: PhysicsConfig = PhysicsConfig()) -> None:
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        path = Path(robots_dir()) / "armar_de_hand" / f"armar_de_hand_{side}.urdf"
        self.articulation = loader.load(str(path))
        self.articulation.set_solver_position_iterations(cfg.solver_position_iterations)
        self.articulation.set_solver_velocity_iterations(cfg.solver_velocity_iterations)
        self.links = self.articulation.get_links()
        for link in self.links:
            link.set_disable_gravity(True)  # an arm holds the hand
        self.hand_links = [l for l in self.links if l.name == "palm" or l.name.startswith("Hand")]
        self.hand_link_names = {l.name for l in self.hand_links}
        set_no_self_collision(self.links)
        set_link_material(self.hand_links, sapien.physx.PhysxMaterial(cfg.hand_static_friction, cfg.hand_dynamic_friction, 0.0))
        joints = {j.name: j for j in self.articulation.get_active_joints()}
        self.float_joints = [joints[n] for n in FLOAT_JOINTS]
        for k, j in enumerate(self.float_joints):
            # stiff but near critically damped (over-damped drives on light links go unstable
            # in contact)
            if k < 3:
                j.set_drive_properties(2.0e4, 6.0e2, 1.0e4, "force")
            else:
                j.set_drive_properties(1.5e3, 15.0, 1.0e3, "force")
        self.fingers = HandDrive(self.articulation, "HandR_" if side == "right" else "HandL_")
        self.palm = next(l for l in self.links if l.name == "palm")
        self.dof = self.articulation.dof
        self._float_idx = [self.articulation.get_active_joints().index(j) for j in self.float_joints]
        self.T_world_ref = np.eye(4)

    @property
    def T_world_ref(self) -> np.ndarray:
        """The virtual joints' reference frame (the articulation's root)."""
        return self._T_world_ref

    @T_world_ref.setter
    def T_world_ref(self, T: np.ndarray) -> None:
        self._T_world_ref = np.asarray(T, dtype=np.float64)
        self._T_ref_world = invert_T(self._T_world_ref)

    def reset(self, T_world_ref: np.ndarray, offset: np.ndarray | None = None) -> None:
        """Teleport: root at ``T_world_ref``, virtual joints at ``offset`` (6,), hand open."""
        self.T_world_ref = T_world_ref
        self.articulation.set_root_pose(pose_from_T(self.T_world_ref))
        q = np.zeros(self.dof, dtype=np.float32)
        off = np.zeros(6) if offset is None else np.asarray(offset, dtype=np.float64)
        q[self._float_idx] = off
        self.articulation.set_qpos(q)
        self.articulation.set_qvel(np.zeros(self.dof, dtype=np.float32))
        self.set_float_target(off)
        self.fingers.set(0.0)

    def preshape_qpos(self, offset: np.ndarray, fingers: float, thumb: float) -> np.ndarray:
        """Joint positions with the virtual joints at ``offset`` and the fingers at a pre-shape."""
        q = np.zeros(self.dof, dtype=np.float32)
        q[self._float_idx] = offset
        active = self.articulation.get_active_joints()
        for j, act, closed in self.fingers.joints:
            q[active.index(j)] = (fingers if act == "fingers" else thumb) * closed
        return q

    def set_float_target(self, offset: np.ndarray) -> None:
        """Virtual-joint targets: translation (in the reference frame) then rx, ry, rz (rad)."""
        for j, v in zip(self.float_joints, np.asarray(offset, dtype=np.float64)):
            j.set_drive_target(float(v))

    def offset_for(self, T_world_hand: np.ndarray) -> np.ndarray:
        """Virtual-joint values that put the palm at ``T_world_hand`` (small rotations only:
        x-y-z intrinsic angles of the reference-to-hand rotation, |ry| < 90 deg)."""
        T_ref_hand = self._T_ref_world @ T_world_hand
        R = T_ref_hand[:3, :3]
        # R = Rx(a) Ry(b) Rz(c) in closed form: called at every physics step of a trial, where
        # scipy's Rotation.from_matrix(...).as_euler("XYZ") took 0.2-0.8 ms, about a quarter of a
        # grasp check's CPU time; the same angles to 2e-15 rad (200k random rotations)
        a = np.arctan2(-R[1, 2], R[2, 2])
        b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
        c = np.arctan2(-R[0, 1], R[0, 0])
        return np.array([T_ref_hand[0, 3], T_ref_hand[1, 3], T_ref_hand[2, 3], a, b, c])

    def T_world_palm(self) -> np.ndarray:
        return T_from_pose(self.palm.entity_pose)

    def finger_qpos(self) -> np.ndarray:
        q = self.articulation.get_qpos()
        return np.delete(q, self._float_idx)


def T_from_offset(T_world_ref: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Forward map of the virtual joints (inverse of ``FloatingHand.offset_for``)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("XYZ", offset[3:]).as_matrix()
    return T_world_ref @ make_T(R, offset[:3])
