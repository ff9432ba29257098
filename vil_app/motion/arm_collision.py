"""The arm behind the hand (upper arm to wrist) against the observed scene, along joint trajectories.

The hand's own spheres check the approach paths (``motion.approach``); the links behind it were
not checked, and the forearm met the target object during the last centimetres of a side grasp
(measured in a place_bottle trial: the hand stopped 5.5 cm short of the grasp, the bottle
untouched). The links' collision shapes come from the URDF through pinocchio's geometry model;
each is covered by spheres (a cylinder by spheres of its radius along its axis) and checked
against the obstacle points with a KD-tree and against the table plane. A mesh-based checker
(hpp-fcl) would need meshes of the unknown objects; we have their points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from vil_app.motion.ik import ArmKinematics

ARM_LINKS = ("upper_arm", "elbow", "forearm", "wrist_1", "wrist_2")


@dataclass(frozen=True)
class ArmCheckConfig:
    links: tuple[str, ...] = ARM_LINKS
    """Links of the arm (without the side prefix) that are checked."""
    margin: float = 0.01
    """A sphere closer than its radius plus this (m) to an obstacle point collides."""
    table_margin: float = 0.005
    """A sphere closer than its radius plus this (m) to the table plane collides."""


def _shape_spheres(geometry: object) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres (shape frame) and radii covering a sphere or a cylinder (along z)."""
    name = type(geometry).__name__
    if name == "Sphere":
        return np.zeros((1, 3)), np.array([float(geometry.radius)])  # type: ignore[attr-defined]
    if name == "Cylinder":
        r, half = float(geometry.radius), float(geometry.halfLength)  # type: ignore[attr-defined]
        n = max(2, int(np.ceil(2.0 * half / r)) + 1)
        z = np.linspace(-half, half, n)
        return np.stack([np.zeros(n), np.zeros(n), z], axis=1), np.full(n, r)
    raise ValueError(f"no sphere cover for a {name} collision shape")


class ArmSpheres:
    """Sphere cover of one arm's links, posed by the chain's joint values (base frame)."""

    def __init__(self, arm: ArmKinematics, urdf: str, cfg: ArmCheckConfig = ArmCheckConfig()) -> None:
        self.arm, self.cfg = arm, cfg
        self.geom = pin.buildGeomFromUrdf(arm.model, urdf, pin.GeometryType.COLLISION)
        self.geom_data = pin.GeometryData(self.geom)
        wanted = {f"{arm.side}_{link}" for link in cfg.links}
        self.items: list[tuple[int, np.ndarray, np.ndarray]] = []
        for i, obj in enumerate(self.geom.geometryObjects):
            if obj.name.rsplit("_", 1)[0] in wanted:
                c, r = _shape_spheres(obj.geometry)
                self.items.append((i, c, r))
        if not self.items:
            raise ValueError(f"none of the links {sorted(wanted)} has a collision shape in {urdf}")
        self.radii = np.concatenate([r for _, _, r in self.items])
        # the spheres on the link the palm is fixed to move with the palm alone: where a hand
        # pose puts them needs no IK (GraspPlanner's goal pre-check)
        last = arm.model.njoints - 1
        rigid = np.concatenate([np.full(len(r), self.geom.geometryObjects[i].parentJoint == last)
                                for i, _, r in self.items])
        q_ref = 0.5 * (arm.lower + arm.upper)
        T_ref = arm.fk(q_ref)
        c_ref = self.centres(q_ref)[rigid]
        self.hand_rigid = rigid
        self.hand_centres = (c_ref - T_ref[:3, 3]) @ T_ref[:3, :3]
        """(R, 3) centres of the spheres fixed to the palm, in the palm frame."""

    def centres(self, q: np.ndarray) -> np.ndarray:
        """(S, 3) sphere centres in the robot's base frame for chain joint values ``q``."""
        pin.forwardKinematics(self.arm.model, self.arm.data, np.asarray(q, dtype=np.float64))
        pin.updateGeometryPlacements(self.arm.model, self.arm.data, self.geom, self.geom_data)
        out = []
        for i, c, _ in self.items:
            M = self.geom_data.oMg[i]
            out.append(c @ M.rotation.T + M.translation)
        return np.concatenate(out)


class ArmPathChecker:
    """The arm's spheres along a joint trajectory against obstacle points and the table (world)."""

    def __init__(self, spheres: ArmSpheres, T_world_base: np.ndarray, obstacles: np.ndarray,
                 table_height: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        """``table_height(points) -> (N,)``: height of world points above the table, +inf where
        they are not over it (e.g. ``TablePlane.height_over_table``)."""
        self.spheres, self.T = spheres, np.asarray(T_world_base, dtype=np.float64)
        pts = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
        self.tree = cKDTree(pts) if len(pts) else None
        self.table_height = table_height

    def clearance(self, q: np.ndarray) -> float:
        """Least distance (m) between a sphere's surface and an obstacle point or the table."""
        c = self.spheres.centres(q) @ self.T[:3, :3].T + self.T[:3, 3]
        r = self.spheres.radii
        gaps = [np.inf]
        if self.tree is not None:
            d, _ = self.tree.query(c, distance_upper_bound=float(r.max()) + 0.1)
            gaps.append(float(np.min(d - r)))
        if self.table_height is not None:
            gaps.append(float(np.min(self.table_height(c) - r)))
        return min(gaps)

    def _hits(self, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Per (K, S) sphere centres (world) with radii (S,): (K,) whether any collides."""
        cfg = self.spheres.cfg
        hit = np.zeros(len(centres), dtype=bool)
        if self.tree is not None:
            d, _ = self.tree.query(centres.reshape(-1, 3), distance_upper_bound=float(radii.max()) + cfg.margin)
            hit |= np.any(d.reshape(len(centres), -1) < radii + cfg.margin, axis=1)
        if self.table_height is not None:
            h = self.table_height(centres.reshape(-1, 3)).reshape(len(centres), -1)
            hit |= np.any(h < radii + cfg.table_margin, axis=1)
        return hit

    def wrist_collides(self, T_world_palm: np.ndarray) -> bool:
        """Whether the spheres fixed to the palm collide when the palm is at ``T_world_palm``: a
        goal that fails this fails :meth:`first_collision` at any IK solution of it, and
        costs no IK to reject (in place_bottle trials with the wrist at a box's rim, 126 of
        200 goal attempts were such goals and the trial ran out of attempts)."""
        s = self.spheres
        if not np.any(s.hand_rigid):
            return False
        T = np.asarray(T_world_palm, dtype=np.float64)
        c = s.hand_centres @ T[:3, :3].T + T[:3, 3]
        return bool(self._hits(c[None], s.radii[s.hand_rigid])[0])

    def first_collision(self, q_path: np.ndarray) -> int:
        """Index of the first configuration in ``q_path`` (K, dof) that collides, or -1."""
        c_all = np.stack([self.spheres.centres(q) for q in np.asarray(q_path)])
        c_all = c_all @ self.T[:3, :3].T + self.T[:3, 3]
        idx = np.flatnonzero(self._hits(c_all, self.spheres.radii))
        return int(idx[0]) if len(idx) else -1
