"""Collision-aware approach paths for the open hand: from its current pose to a grasp, checked
against the observed scene (points of the reconstructed objects) with the hand's collision
spheres.

The demonstrated movement primitive is kept where it is free; where it would sweep the hand
through an object (measured: the primitive's path pushed a 25 cm bottle in 5 of 6 trials, the
palm hitting its top), the hand goes up over the objects, across, and down to an entry pose
from which a straight line reaches the pre-grasp pose. Planning in joint space (mplib,
pinocchio + a sampler) would need collision meshes of the unknown objects; the reconstruction
points with the hand spheres are what we have, and straight Cartesian legs are easy to check
densely against them."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from vil_app.geometry.se3 import make_T, rotation_angle_deg


@dataclass(frozen=True)
class ApproachConfig:
    pregrasp_offset: float = 0.10
    """The pre-grasp pose: the grasp backed off this far (m) along the approach axis."""
    shorter_pregrasp: tuple[float, ...] = (0.07, 0.05)
    """Pre-grasp offsets (m) tried next when no entry reaches the first one (an object close by,
    e.g. the bowl beside the mug, can fill the space 10 cm behind a side grasp)."""
    hover_height: float = 0.15
    """First entry tried: this far (m) above the pre-grasp pose (a vertical descent to it)."""
    standoff: float = 0.10
    """Second entry tried: the pre-grasp pose backed off this much further along the approach axis."""
    margin: float = 0.01
    """A hand sphere closer than its radius plus this (m) to an obstacle point collides."""
    transit_clearance: float = 0.05
    """Up-over-down transit: the lowest hand sphere this far (m) above the highest obstacle point."""
    check_spacing: float = 0.01
    """Legs are checked at poses this far apart (m) (and every 5 deg of rotation)."""
    waypoint_spacing: float = 0.04
    """Transit waypoints at most this far apart (m): joint-space interpolation between IK
    solutions far apart would leave the checked path."""


@dataclass(frozen=True)
class ApproachPath:
    """``transit``: poses from the current hand pose (excluded) to ``entry`` (included), at most
    ``waypoint_spacing`` apart; ``entry``
    -> pre-grasp and pre-grasp -> grasp are straight lines. ``kind``: 'primitive' (the movement
    primitive's path was free) or 'over' (up, across, down)."""

    transit: list[np.ndarray]
    T_entry: np.ndarray
    T_pre: np.ndarray
    kind: str
    entry: str  # 'hover' or 'standoff'


def interpolate(T_a: np.ndarray, T_b: np.ndarray, n: int) -> list[np.ndarray]:
    """``n`` poses from ``T_a`` (excluded) to ``T_b`` (included): linear in position, slerp in rotation."""
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]])))
    out = []
    for s in np.linspace(0.0, 1.0, n + 1)[1:]:
        out.append(make_T(slerp([s]).as_matrix()[0], (1.0 - s) * T_a[:3, 3] + s * T_b[:3, 3]))
    return out


def densify(T_start: np.ndarray, poses: list[np.ndarray], spacing: float, max_deg: float = 10.0) -> list[np.ndarray]:
    """The piecewise path ``T_start`` -> poses with waypoints at most ``spacing`` (m) and
    ``max_deg`` apart (``T_start`` excluded)."""
    out, prev = [], T_start
    for T in poses:
        dist = float(np.linalg.norm(T[:3, 3] - prev[:3, 3]))
        ang = float(np.degrees(Rotation.from_matrix(prev[:3, :3].T @ T[:3, :3]).magnitude()))
        out += interpolate(prev, T, max(1, int(np.ceil(max(dist / spacing, ang / max_deg)))))
        prev = T
    return out


def durations_by_length(T_start: np.ndarray, poses: list[np.ndarray], total: float, turn_radius: float,
                        floor: float = 0.1) -> list[float]:
    """``total`` seconds shared out over the steps ``T_start`` -> poses in proportion to each
    step's length (travel plus ``turn_radius`` m per rad of turn): a steady speed. Each step gets
    at least ``floor`` of an equal share (a step in place still needs a positive duration)."""
    n = len(poses)
    prev = [T_start, *poses[:-1]]
    steps = np.array([np.linalg.norm(b[:3, 3] - a[:3, 3])
                      + turn_radius * np.radians(rotation_angle_deg(a[:3, :3], b[:3, :3]))
                      for a, b in zip(prev, poses)])
    if n == 0 or steps.sum() <= 1e-9:
        return [total / max(n, 1)] * n
    share = np.maximum(steps / steps.sum(), floor / n)
    return list(total * share / share.sum())


class HandPathChecker:
    """Hand spheres (hand frame) against obstacle points (world)."""

    def __init__(self, centres: np.ndarray, radii: np.ndarray, obstacles: np.ndarray, cfg: ApproachConfig) -> None:
        self.centres, self.radii, self.cfg = np.asarray(centres), np.asarray(radii), cfg
        self.points = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
        self.tree = cKDTree(self.points) if len(self.points) else None
        self.top = float(self.points[:, 2].max()) if len(self.points) else -np.inf

    def collides(self, T: np.ndarray) -> bool:
        """The open hand at pose ``T`` (4, 4) is within ``margin`` of an obstacle point."""
        if self.tree is None:
            return False
        c = self.centres @ T[:3, :3].T + T[:3, 3]
        d, _ = self.tree.query(c, distance_upper_bound=float(self.radii.max()) + self.cfg.margin)
        return bool(np.any(d < self.radii + self.cfg.margin))

    def path_collides(self, T_start: np.ndarray, poses: list[np.ndarray]) -> bool:
        """Any pose on the piecewise path ``T_start`` -> poses[0] -> ... (densely interpolated) collides."""
        return any(self.collides(P) for P in densify(T_start, poses, self.cfg.check_spacing, 5.0))

    def lowest_offset(self, R: np.ndarray) -> float:
        """Height of the lowest point of the hand's spheres below the hand origin at rotation ``R`` (<= 0 below)."""
        return float(np.min((self.centres @ R.T)[:, 2] - self.radii))


def hover_pose(T_grasp: np.ndarray, cfg: ApproachConfig) -> np.ndarray:
    """The first entry pose tried: ``hover_height`` above the pre-grasp pose."""
    return make_T(t=[0.0, 0.0, cfg.hover_height]) @ T_grasp @ make_T(t=[0.0, 0.0, -cfg.pregrasp_offset])


def approach_paths(T_now: np.ndarray, T_grasp: np.ndarray, primitive: list[np.ndarray] | None,
                   scene: HandPathChecker, cfg: ApproachConfig) -> Iterator[ApproachPath]:
    """Free approaches from ``T_now`` to the pre-grasp pose of ``T_grasp``, most preferred first
    (the caller takes the first the arm can follow: which is reachable is for IK to say).

    Pre-grasp offsets: ``pregrasp_offset``, then ``shorter_pregrasp``; per offset, entries above
    the pre-grasp (hover) then behind it (stand-off); per entry, the movement primitive
    (``primitive``: its poses from ``T_now`` to the hover pose of :func:`hover_pose`; first offset
    only), then up-over-down with the hand turning while it crosses, then turning first where it
    is (on the way up, low over the objects the turn would sweep the fingers through them).
    ``scene`` holds every obstacle, the source included; the last leg (pre-grasp -> grasp, where
    the fingers surround the source) is the caller's to check against the source's mesh."""
    for offset in (cfg.pregrasp_offset, *cfg.shorter_pregrasp):
        c = dataclasses.replace(cfg, pregrasp_offset=offset)
        yield from _paths_with_offset(T_now, T_grasp, primitive if offset == cfg.pregrasp_offset else None, scene, c)


def plan_approach(T_now: np.ndarray, T_grasp: np.ndarray, primitive: list[np.ndarray] | None,
                  scene: HandPathChecker, cfg: ApproachConfig) -> ApproachPath | None:
    """The first of :func:`approach_paths`, or ``None``."""
    return next(approach_paths(T_now, T_grasp, primitive, scene, cfg), None)


def _paths_with_offset(T_now: np.ndarray, T_grasp: np.ndarray, primitive: list[np.ndarray] | None,
                       scene: HandPathChecker, cfg: ApproachConfig) -> Iterator[ApproachPath]:
    T_pre = T_grasp @ make_T(t=[0.0, 0.0, -cfg.pregrasp_offset])
    entries = {
        "hover": hover_pose(T_grasp, cfg),
        "standoff": T_pre @ make_T(t=[0.0, 0.0, -cfg.standoff]),
    }
    for name, T_entry in entries.items():
        if scene.collides(T_entry) or scene.path_collides(T_entry, [T_pre]):
            continue
        if name == "hover" and primitive is not None and not scene.path_collides(T_now, primitive + [T_entry]):
            yield ApproachPath(densify(T_now, primitive + [T_entry], cfg.waypoint_spacing), T_entry, T_pre,
                               "primitive", name)
        R_now, R_entry = T_now[:3, :3], T_entry[:3, :3]
        low = min(scene.lowest_offset(R_now), scene.lowest_offset(R_entry))
        z = max(scene.top + cfg.transit_clearance - low, T_entry[2, 3])
        T_up, T_across = T_now.copy(), T_entry.copy()
        T_up[2, 3] = T_across[2, 3] = z
        T_turned = make_T(R_entry, T_now[:3, 3])
        T_turned_up = make_T(R_entry, T_up[:3, 3])
        for kind, corners in (("over", [T_up, T_across, T_entry]), ("turn-over", [T_turned, T_turned_up, T_across, T_entry])):
            if not scene.path_collides(T_now, corners):
                yield ApproachPath(densify(T_now, corners, cfg.waypoint_spacing), T_entry, T_pre, kind, name)
