"""One RGB-D view of a table with objects and no hand (the robot's head camera): the table plane,
then the object clouds above it as Euclidean clusters.

Points on the robot's own body are removed first using its link geometry at the measured joint
configuration (proprioception, not scene knowledge)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.perception.scene import TableConfig, TablePlane, estimate_table, pointmap_world
from vil_app.rendering.camera import Intrinsics


@dataclass(frozen=True)
class SingleViewConfig:
    """Tabletop segmentation of one view."""

    table: TableConfig = field(default_factory=TableConfig)
    cluster_eps_m: float = 0.015
    """DBSCAN neighbourhood radius (Open3D ``cluster_dbscan``)."""
    cluster_min_points: int = 10
    min_object_points: int = 60
    """Clusters smaller than this are noise (flying pixels, table texture artefacts)."""
    self_filter_margin_m: float = 0.02
    """Points within this distance of a robot link are the robot's own body."""
    max_points_per_object: int = 3000


@dataclass(frozen=True)
class SingleViewObservation:
    """Table and object clouds (world frame) seen in one view, largest cluster first."""

    table: TablePlane
    clouds: tuple[np.ndarray, ...]
    pixel_masks: tuple[np.ndarray, ...]
    """(H, W) bool mask of each cluster's pixels."""
    n_robot_points: int


def _self_filter(points: np.ndarray, robot_meshes: list[trimesh.Trimesh], margin: float) -> np.ndarray:
    """Mask of points within ``margin`` of any robot link mesh."""
    import open3d as o3d

    if not robot_meshes or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    scene = o3d.t.geometry.RaycastingScene()
    for m in robot_meshes:
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(m.vertices, np.float32)), o3d.core.Tensor(np.asarray(m.faces, np.uint32))
        )
    d = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    return d < margin


def segment_tabletop(
    depth_m: np.ndarray,
    K: Intrinsics,
    T_world_cam: np.ndarray,
    cfg: SingleViewConfig = SingleViewConfig(),
    robot_meshes: list[trimesh.Trimesh] | None = None,
    n_objects: int = 2,
) -> SingleViewObservation:
    """Find the table and the ``n_objects`` largest object clusters above it."""
    import open3d as o3d

    pm = pointmap_world(depth_m, K, T_world_cam)
    flat = pm.reshape(-1, 3)
    valid = np.isfinite(flat).all(axis=1)
    if valid.sum() < 0.05 * len(flat):
        raise VilError(f"the head camera image has almost no valid depth ({int(valid.sum())} pixels)")
    idx_valid = np.nonzero(valid)[0]
    pts = flat[idx_valid]
    robot = _self_filter(pts, robot_meshes or [], cfg.self_filter_margin_m)
    table = estimate_table(pts[~robot], cfg.table, where=" in the head camera view")
    keep = table.in_workspace(pts) & ~robot
    obj_idx = idx_valid[keep]
    obj_pts = pts[keep]
    if len(obj_pts) < cfg.min_object_points:
        raise VilError("no object found on the table in the head camera view")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj_pts))
    labels = np.asarray(pcd.cluster_dbscan(cfg.cluster_eps_m, cfg.cluster_min_points, print_progress=False))
    sizes = [(int((labels == k).sum()), k) for k in range(int(labels.max()) + 1 if len(labels) else 0)]
    sizes = sorted([s for s in sizes if s[0] >= cfg.min_object_points], reverse=True)
    if len(sizes) < n_objects:
        raise VilError(
            f"found {len(sizes)} object(s) on the table but the task needs {n_objects}; "
            "check that both objects are in the head camera's view and not touching"
        )
    clouds, masks = [], []
    rng = np.random.default_rng(0)
    h, w = depth_m.shape
    for _, k in sizes[:n_objects]:
        sel = labels == k
        c = obj_pts[sel]
        if len(c) > cfg.max_points_per_object:
            c = c[rng.choice(len(c), cfg.max_points_per_object, replace=False)]
        clouds.append(c)
        m = np.zeros(h * w, dtype=bool)
        m[obj_idx[sel]] = True
        masks.append(m.reshape(h, w))
    return SingleViewObservation(table, tuple(clouds), tuple(masks), int(robot.sum()))
