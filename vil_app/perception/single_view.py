"""One RGB-D view of a table with objects and no hand (the robot's head camera): the table plane,
then the object clouds above it as Euclidean clusters.

Points on the robot's own body are removed first using its link geometry at the measured joint
configuration (proprioception, not scene knowledge)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.perception.scene import TableConfig, TablePlane, estimate_table, icp_point_to_point, pointmap_world
from vil_app.rendering.camera import Intrinsics


@dataclass(frozen=True)
class SingleViewConfig:
    """Tabletop segmentation of one view."""

    table: TableConfig = field(default_factory=TableConfig)
    cluster_eps_m: float = 0.015
    """DBSCAN neighbourhood radius (Open3D ``cluster_dbscan``)."""
    cluster_min_points: int = 10
    merge_depth_step_m: float = 0.02
    """Clusters linked in the image through neighbouring pixels whose depths differ by less
    than this are merged into one object (:func:`merge_image_connected`)."""
    merge_radius_px: int = 5
    """... pixels at most this far apart in the image count as linked."""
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


def merge_image_connected(labels: np.ndarray, pixel_index: np.ndarray, depth_m: np.ndarray,
                          depth_step_m: float, radius_px: int = 3) -> np.ndarray:
    """Merge point clusters that are one surface in the image: linked through object pixels at
    most ``radius_px`` apart whose depths differ by less than ``depth_step_m``.

    Why: the walls of an open box seen edge-on leave only a thin line of pixels along the rim,
    too sparse in 3D for one DBSCAN cluster (measured: a container split in two halves and the
    bottle beside it dropped as the third cluster). In the image that line still connects the
    halves, with gaps of a pixel or two where the depth noise drops pixels; two objects apart on
    the table, or one in front of the other (a depth step), stay apart. ``labels`` (N,) are DBSCAN labels (-1 noise) of the object points whose flat pixel
    indices are ``pixel_index``; returns relabelled clusters (noise points kept at -1)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    h, w = depth_m.shape
    grid = np.full(h * w, -1, dtype=np.int64)
    grid[pixel_index] = np.arange(len(pixel_index))
    grid = grid.reshape(h, w)
    depth = np.asarray(depth_m, dtype=np.float64)
    rows, cols = [], []
    offsets = [(dy, dx) for dy in range(radius_px + 1) for dx in range(-radius_px, radius_px + 1)
               if (dy > 0 or dx > 0) and dy * dy + dx * dx <= radius_px * radius_px]
    for dy, dx in offsets:  # each pixel and its neighbour at (+dy, +dx)
        sa = (slice(0, h - dy), slice(max(0, -dx), w - max(0, dx)))
        sb = (slice(dy, h), slice(max(0, dx), w - max(0, -dx)))
        a, b, da, db = grid[sa], grid[sb], depth[sa], depth[sb]
        ok = (a >= 0) & (b >= 0) & (np.abs(da - db) < depth_step_m)
        rows.append(a[ok])
        cols.append(b[ok])
    n = len(pixel_index)
    r, c = np.concatenate(rows), np.concatenate(cols)
    _, comp = connected_components(coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n)), directed=False)
    # clusters sharing an image component are one object
    k = int(labels.max()) + 1 if len(labels) else 0
    sel = labels >= 0
    if k < 2 or not sel.any():
        return labels
    m = int(comp.max()) + 1
    link = coo_matrix((np.ones(int(sel.sum())), (labels[sel], k + comp[sel])), shape=(k + m, k + m))
    _, group = connected_components(link, directed=False)
    out = np.where(sel, group[np.clip(labels, 0, None)], -1)
    _, out_sel = np.unique(out[sel], return_inverse=True)
    out[sel] = out_sel
    return out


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
    labels = merge_image_connected(labels, obj_idx, depth_m, cfg.merge_depth_step_m, cfg.merge_radius_px)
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


@dataclass(frozen=True)
class HeldObjectConfig:
    """Re-locating an object held in the robot's hand in one view."""

    self_filter_margin_m: float = 0.015
    search_radius_m: float = 0.05
    """Points within this distance of the predicted object surface are candidates."""
    exclude_margin_m: float = 0.01
    """Points this close to another known object (the target) are not the held one."""
    icp_max_dist_m: float = 0.03
    icp_fine_dist_m: float = 0.01
    icp_iterations: int = 40
    min_points: int = 40


@dataclass(frozen=True)
class HeldObjectEstimate:
    """``T_correction``: the world motion that takes the predicted object pose to the observed one
    (identity = the object sits in the hand as planned); ``n_points`` observed points used;
    ``fitness`` share of them matched by the model within ``icp_fine_dist_m``."""

    T_correction: np.ndarray
    n_points: int
    fitness: float
    rmse: float


def locate_held_object(
    depth_m: np.ndarray,
    K: Intrinsics,
    T_world_cam: np.ndarray,
    model_points: np.ndarray,
    robot_meshes: list[trimesh.Trimesh],
    exclude_points: np.ndarray | None = None,
    cfg: HeldObjectConfig = HeldObjectConfig(),
) -> HeldObjectEstimate | None:
    """Where the held object really is: the view's points off the robot (self-filter with its
    link meshes at the measured joints), near the predicted surface ``model_points`` (world) and
    away from ``exclude_points``, registered to the prediction by ICP (Open3D, observed onto
    model, so that only the visible part counts). ``None`` when too little of it is visible."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    flat = pointmap_world(depth_m, K, T_world_cam).reshape(-1, 3)
    pts = flat[np.isfinite(flat).all(axis=1)]
    model = np.asarray(model_points, dtype=np.float64)
    near = cKDTree(model).query(pts, distance_upper_bound=cfg.search_radius_m)[0] < cfg.search_radius_m
    pts = pts[near]
    if exclude_points is not None and len(exclude_points) and len(pts):
        pts = pts[cKDTree(exclude_points).query(pts)[0] > cfg.exclude_margin_m]
    if len(pts):
        pts = pts[~_self_filter(pts, robot_meshes, cfg.self_filter_margin_m)]
    if len(pts) < cfg.min_points:
        return None
    mod = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model))
    # only the side of the prediction the camera can see: the back and inner walls would pull
    # the visible surface onto them (hidden point removal, Katz et al. 2007)
    cam = T_world_cam[:3, 3]
    diameter = float(np.linalg.norm(model.max(axis=0) - model.min(axis=0)))
    _, visible = mod.hidden_point_removal(cam, 100.0 * max(diameter, float(np.linalg.norm(model.mean(axis=0) - cam))))
    if len(visible) >= cfg.min_points:
        model = model[np.asarray(visible)]
    T_obs, fitness, rmse = icp_point_to_point(pts, model, np.eye(4), cfg.icp_max_dist_m, cfg.icp_fine_dist_m,
                                              cfg.icp_iterations)
    # ICP moved the observation onto the prediction; the object moved the other way
    return HeldObjectEstimate(np.linalg.inv(T_obs), len(pts), fitness, rmse)
