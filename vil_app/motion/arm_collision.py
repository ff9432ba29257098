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

    def first_collision(self, q_path: np.ndarray) -> int:
        """Index of the first configuration in ``q_path`` (K, dof) that collides, or -1."""
        cfg = self.spheres.cfg
        c_all = np.stack([self.spheres.centres(q) for q in np.asarray(q_path)])
        c_all = c_all @ self.T[:3, :3].T + self.T[:3, 3]
        r = self.spheres.radii
        hit = np.zeros(len(c_all), dtype=bool)
        if self.tree is not None:
            d, _ = self.tree.query(c_all.reshape(-1, 3), distance_upper_bound=float(r.max()) + cfg.margin)
            hit |= np.any(d.reshape(len(c_all), -1) < r + cfg.margin, axis=1)
        if self.table_height is not None:
            h = self.table_height(c_all.reshape(-1, 3)).reshape(len(c_all), -1)
            hit |= np.any(h < r + cfg.table_margin, axis=1)
        idx = np.flatnonzero(hit)
        return int(idx[0]) if len(idx) else -1
