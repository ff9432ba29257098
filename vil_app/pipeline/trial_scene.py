"""The world of one execution trial: which novel instances, where they stand, how they are
posed. This is the benchmark protocol's side (it knows the true objects); the robot's side only
sees the head camera image."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, random_rotation
from vil_app.objects import get_category
from vil_app.objects.base import ObjectInstance
from vil_app.objects.mesh_import import load_object_mesh

PoseMode = Literal["upright", "arbitrary"]


@dataclass(frozen=True)
class TrialSceneConfig:
    """Where objects are placed, in the robot's base frame (robot at the origin facing +x; the
    table's top at ``table_height``)."""

    table_height: float = 0.75
    source_region: tuple[float, float, float, float] = (0.50, 0.64, -0.34, -0.14)
    """x_min, x_max, y_min, y_max of the source's base centre (right-hand side)."""
    target_region: tuple[float, float, float, float] = (0.50, 0.66, -0.04, 0.14)
    min_separation: float = 0.06
    """Minimum gap between the two objects' footprints (m)."""
    handle_visible_deg: float = 80.0
    """Mugs: the handle points at most this far from the direction to the head camera (the
    paper places mugs so that the handle is visible)."""
    camera_xy: tuple[float, float] = (0.05, 0.0)
    arbitrary_max_tilt_deg: float = 180.0


@dataclass(frozen=True)
class TrialScene:
    source: ObjectInstance
    target: ObjectInstance
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    pose_mode: str
    settle_with_physics: bool = False
    notes: dict[str, str] = field(default_factory=dict)


def _footprint_radius(obj: ObjectInstance) -> float:
    v = np.asarray(obj.mesh.vertices)
    return float(np.max(np.linalg.norm(v[:, :2], axis=1)))


def _upright_yaw(obj: ObjectInstance, xy: np.ndarray, cfg: TrialSceneConfig, rng: np.random.Generator) -> float:
    if "handle_centre" not in obj.keypoints:
        return float(rng.uniform(-np.pi, np.pi))
    to_cam = np.arctan2(cfg.camera_xy[1] - xy[1], cfg.camera_xy[0] - xy[0])
    h = np.asarray(obj.keypoints["handle_centre"])
    handle_angle = float(np.arctan2(h[1], h[0]))
    lim = np.radians(cfg.handle_visible_deg)
    return float(to_cam - handle_angle + rng.uniform(-lim, lim))


def _rest_height(obj: ObjectInstance, R: np.ndarray) -> float:
    """Height of the canonical origin above the table when the rotated object touches it."""
    v = np.asarray(obj.mesh.vertices) @ R.T
    return float(-v[:, 2].min())


def make_trial_scene(
    source: ObjectInstance,
    target: ObjectInstance,
    pose_mode: PoseMode,
    rng: np.random.Generator,
    cfg: TrialSceneConfig = TrialSceneConfig(),
) -> TrialScene:
    """Random placement of ``source`` and ``target`` on the table. Upright: random yaw (mugs with
    the handle visible). Arbitrary: the source in a uniformly random orientation, put down on
    the table and left to settle where physics puts it (``settle_with_physics``)."""
    rs, rt = _footprint_radius(source), _footprint_radius(target)
    for _ in range(200):
        ps = np.array([rng.uniform(*cfg.source_region[:2]), rng.uniform(*cfg.source_region[2:])])
        pt = np.array([rng.uniform(*cfg.target_region[:2]), rng.uniform(*cfg.target_region[2:])])
        if np.linalg.norm(ps - pt) >= rs + rt + cfg.min_separation:
            break
    else:
        raise VilError("could not place the two objects apart on the table; they are too large")
    yaw_t = float(rng.uniform(-np.pi, np.pi))
    Rt = make_T(np.array([[np.cos(yaw_t), -np.sin(yaw_t), 0], [np.sin(yaw_t), np.cos(yaw_t), 0], [0, 0, 1]]))[:3, :3]
    T_t = make_T(Rt, [pt[0], pt[1], cfg.table_height + 0.001])
    if pose_mode == "upright":
        yaw = _upright_yaw(source, ps, cfg, rng)
        Rs = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        T_s = make_T(Rs, [ps[0], ps[1], cfg.table_height + 0.001])
        return TrialScene(source, target, T_s, T_t, pose_mode)
    Rs = random_rotation(rng)
    T_s = make_T(Rs, [ps[0], ps[1], cfg.table_height + _rest_height(source, Rs) + 0.01])
    return TrialScene(source, target, T_s, T_t, pose_mode, settle_with_physics=True)


def trial_instances(
    source_category: str,
    target_category: str,
    split: str,
    index: int,
    objects: tuple[Path, ...] = (),
) -> tuple[ObjectInstance, ObjectInstance]:
    """Novel instances for trial ``index``: from the category generators' ``split``, or the
    user's own meshes (``objects`` = source mesh, target mesh)."""
    if objects:
        if len(objects) != 2:
            raise VilError(f"--objects takes two meshes (source, target), got {len(objects)}")
        src, _ = load_object_mesh(objects[0], category=source_category)
        tgt, _ = load_object_mesh(objects[1], category=target_category)
        return src, tgt
    return (
        get_category(source_category).sample(split, index),  # type: ignore[arg-type]
        get_category(target_category).sample(split, index),  # type: ignore[arg-type]
    )
