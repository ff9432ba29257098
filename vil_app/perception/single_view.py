"""One RGB-D view of a table with objects and no hand (the robot's head camera): the table plane,
then the object clouds above it as Euclidean clusters.

Points on the robot's own body are removed first using its link geometry at the measured joint
configuration (proprioception, not scene knowledge)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.perception.scene import (
    TableConfig,
    TablePlane,
    estimate_table,
    icp_point_to_point,
    pointmap_world,
    project,
)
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
    fragment_attach_m: float = 0.03
    """A cluster beyond the ``n_objects`` largest whose nearest point is this close to one of
    them (and at least twice as far from every other) is a piece of that object
    (:func:`attach_fragments`)."""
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


def _off_known(points: np.ndarray, robot_meshes: list[trimesh.Trimesh], robot_margin: float,
               exclude_points: np.ndarray | None, exclude_margin: float, table: TablePlane | None = None,
               table_margin: float = 0.0) -> np.ndarray:
    """Mask of the points that are none of what the robot already knows: farther than
    ``exclude_margin`` from ``exclude_points`` (another object), more than ``table_margin`` above
    ``table`` (where given), and off its own body (``_self_filter``, run last on what is left:
    it is the costly test)."""
    from scipy.spatial import cKDTree

    keep = np.ones(len(points), dtype=bool)
    if exclude_points is not None and len(exclude_points) and len(points):
        keep &= cKDTree(exclude_points).query(points)[0] > exclude_margin
    if table is not None and len(points):
        keep &= table.height(points) > table_margin
    if np.any(keep):
        keep[keep] = ~_self_filter(points[keep], robot_meshes, robot_margin)
    return keep


def in_height_band(points: np.ndarray, table: TablePlane, band: tuple[float, float]) -> np.ndarray:
    """Mask of the points whose height above the table lies strictly inside ``band`` (m)."""
    h = table.height(np.asarray(points, dtype=np.float64))
    return (h > band[0]) & (h < band[1])


def _in_image(points: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray, w: int, h: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image coordinates (N, 2) and depths (N,) of world ``points``, and the mask of those in
    front of the camera and inside a ``w`` x ``h`` image."""
    uv, z = project(np.asarray(points, dtype=np.float64), K, T_world_cam)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < w) & (uv[:, 1] < h)
    return uv, z, ok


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


def attach_fragments(points: np.ndarray, labels: np.ndarray, kept: list[int], attach_m: float) -> np.ndarray:
    """Relabel every cluster not in ``kept`` whose nearest point lies within ``attach_m`` of
    exactly one kept cluster (the others at least twice as far) as that cluster.

    Why: a mug seen from above shows its outer front wall and, through the opening, its inner
    far wall; the two meet only along the thin rim at the sides, which the depth noise breaks
    now and then. Measured (place_mug trial 9 of seed 0, a second look after a missed grasp):
    the mug came out as two clusters 2.8 cm apart (216 and 168 points) with no image link, the
    smaller was dropped as a third object, and MIMO reconstructed half a mug upside down; the
    first look, linked in the image, had kept 381 of its 384 points. Objects on the table stand
    apart (the trial scenes keep 6 cm between them), so a fragment this close belongs to one."""
    from scipy.spatial import cKDTree

    out = labels.copy()
    if not kept:
        return out
    trees = [cKDTree(points[labels == k]) for k in kept]
    for k in range(int(labels.max()) + 1 if len(labels) else 0):
        sel = labels == k
        if k in kept or not sel.any():
            continue
        d = np.array([t.query(points[sel], k=1)[0].min() for t in trees])
        order = np.argsort(d)
        if d[order[0]] < attach_m and (len(d) == 1 or d[order[1]] >= 2.0 * d[order[0]]):
            out[sel] = kept[int(order[0])]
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
    kept = [k for _, k in sizes[:n_objects]]
    labels = attach_fragments(obj_pts, labels, kept, cfg.fragment_attach_m)
    kept.sort(key=lambda k: -int((labels == k).sum()))  # largest first, as before the pieces joined
    clouds, masks = [], []
    rng = np.random.default_rng(0)
    h, w = depth_m.shape
    for k in kept:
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
    wide_search_m: float = 0.15
    """The wide search: points this close to the predicted surface (and off the robot, the
    target and the table) are the held object wherever it slid to in the hand."""
    wide_turns_deg: float = 45.0
    """... registered from the prediction and from the prediction turned this much either way
    about each world axis (through its centre), each shifted onto the points' centroid."""
    table_margin_m: float = 0.01
    consistency_tol_m: float = 0.015
    """Depths within this of the hypothesised surface agree with it (the depth noise and the
    reconstruction's error)."""
    consistency_block_px: int = 2
    """The view is compared in blocks of this many pixels square (model points are sparse)."""
    wide_margin: float = 0.05
    """A wide-search hypothesis wins only where it explains the view by this much more than the
    prediction and ICP from it (near the prediction is likelier; a cup's turn about its own axis
    scored within 0.01 either way)."""


@dataclass(frozen=True)
class HeldObjectEstimate:
    """``T_correction``: the world motion that takes the predicted object pose to the observed one
    (identity = the object sits in the hand as planned); ``n_points`` observed points used;
    ``fitness`` share of them matched by the model within ``icp_fine_dist_m``; ``consistency``
    the view's agreement with the located model (:func:`view_consistency`); ``hypothesis`` which
    start won (``predicted``, ``local`` or ``wide``)."""

    T_correction: np.ndarray
    n_points: int
    fitness: float
    rmse: float
    consistency: float = float("nan")
    hypothesis: str = "local"


def view_consistency(depth_m: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray, model_world: np.ndarray,
                     observed_world: np.ndarray, tol: float, block: int) -> float:
    """How well a hypothesised object surface explains one depth view, in [0, 1]: over the image
    blocks the model covers (nearest model point per block) and those the held object's observed
    points cover, the share where the view sees the model's surface (within ``tol``), against
    those where the view sees through it (depth behind the model: the object is not there) and
    observed points the model leaves unexplained. Blocks where something nearer hides the model
    (the hand) count for neither. Render-and-compare on points, which is what ICP's one-sided
    fitness (observed onto model) cannot tell: a model turned away from the view still fits."""
    h, w = depth_m.shape
    hb, wb = h // block, w // block
    d = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, np.inf)[: hb * block, : wb * block]
    seen = d.reshape(hb, block, wb, block).min(axis=(1, 3)).ravel()

    def keys(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uv, z, ok = _in_image(points, K, T_world_cam, wb * block, hb * block)
        b = (uv[ok] // block).astype(np.int64)
        return b[:, 1] * wb + b[:, 0], z[ok]

    k_m, z_m = keys(model_world)
    zbuf = np.full(hb * wb, np.inf)
    np.minimum.at(zbuf, k_m, z_m)
    cover = np.isfinite(zbuf)
    ds, dm = seen[cover], zbuf[cover]
    agree = int(np.count_nonzero(np.abs(ds - dm) < tol))
    through = int(np.count_nonzero(np.isfinite(ds) & (ds > dm + tol)))
    k_o, _ = keys(observed_world)
    k_o = np.unique(k_o)
    unexplained = int(np.count_nonzero(~cover[k_o]))
    total = agree + through + unexplained
    return agree / total if total else 0.0


def locate_held_object(
    depth_m: np.ndarray,
    K: Intrinsics,
    T_world_cam: np.ndarray,
    model_points: np.ndarray,
    robot_meshes: list[trimesh.Trimesh],
    exclude_points: np.ndarray | None = None,
    cfg: HeldObjectConfig = HeldObjectConfig(),
    table: TablePlane | None = None,
) -> HeldObjectEstimate | None:
    """Where the held object really is: the view's points off the robot (self-filter with its
    link meshes at the measured joints), off the table and away from ``exclude_points`` (the
    target), near the predicted surface ``model_points`` (world), registered to the prediction
    by ICP (Open3D, observed onto model, so that only the visible part counts). Three kinds of
    hypothesis compete by :func:`view_consistency`: the prediction itself, ICP from it on the
    points near it (``search_radius_m``), and ICP from turned and shifted starts on the points
    of the wide search (an object that slid farther in the hand than the local search reaches).
    ``None`` when too little of it is visible."""
    from scipy.spatial import cKDTree

    flat = pointmap_world(depth_m, K, T_world_cam).reshape(-1, 3)
    pts = flat[np.isfinite(flat).all(axis=1)]
    model = np.asarray(model_points, dtype=np.float64)
    model_tree = cKDTree(model)
    dist = model_tree.query(pts, distance_upper_bound=cfg.wide_search_m)[0]
    keep = dist < cfg.wide_search_m
    pts, dist = pts[keep], dist[keep]
    off = _off_known(pts, robot_meshes, cfg.self_filter_margin_m, exclude_points, cfg.exclude_margin_m, table,
                     cfg.table_margin_m)
    pts, dist = pts[off], dist[off]
    if len(pts) < cfg.min_points:
        return None
    near = pts[dist < cfg.search_radius_m]
    centre = model.mean(axis=0)

    def score(T: np.ndarray) -> float:
        return view_consistency(depth_m, K, T_world_cam, model @ T[:3, :3].T + T[:3, 3], pts,
                                cfg.consistency_tol_m, cfg.consistency_block_px)

    def register(obs: np.ndarray, T_start: np.ndarray, coarse: float) -> tuple[np.ndarray, float, float]:
        moved = model @ T_start[:3, :3].T + T_start[:3, 3]
        vis = _facing_camera(moved, T_world_cam[:3, 3], cfg.min_points)
        T_obs, fitness, rmse = icp_point_to_point(obs, model[vis], np.linalg.inv(T_start), coarse,
                                                  cfg.icp_fine_dist_m, cfg.icp_iterations)
        # ICP moved the observation onto the model; the object moved the other way
        return np.linalg.inv(T_obs), fitness, rmse

    from scipy.spatial.transform import Rotation

    found: list[tuple[float, HeldObjectEstimate]] = []
    local = len(near) >= cfg.min_points
    if local:
        fit = float(np.mean(model_tree.query(near)[0] < cfg.icp_fine_dist_m))
        found.append((score(np.eye(4)), HeldObjectEstimate(np.eye(4), len(near), fit, float("nan"), hypothesis="predicted")))
        T, fit, rmse = register(near, np.eye(4), cfg.icp_max_dist_m)
        found.append((score(T), HeldObjectEstimate(T, len(near), fit, rmse, hypothesis="local")))
    a = np.radians(cfg.wide_turns_deg)
    turns = [np.zeros(3)] + [s * a * e for e in np.eye(3) for s in (1.0, -1.0)]
    for rv in turns:
        R = Rotation.from_rotvec(rv).as_matrix()
        T0 = np.eye(4)
        T0[:3, :3] = R
        T0[:3, 3] = centre - R @ centre
        moved = model @ R.T + T0[:3, 3]
        vis = _facing_camera(moved, T_world_cam[:3, 3], cfg.min_points)
        T0[:3, 3] += pts.mean(axis=0) - moved[vis].mean(axis=0)
        T, fit, rmse = register(pts, T0, 2.0 * cfg.icp_max_dist_m)
        found.append((score(T), HeldObjectEstimate(T, len(pts), fit, rmse, hypothesis="wide")))
    # a wide-search pose has to beat the prediction and ICP near it (where there are such) by the margin
    ranked = [(sc - (cfg.wide_margin if local and e.hypothesis == "wide" else 0.0), sc, e) for sc, e in found]
    _, best_score, best = max(ranked, key=lambda f: f[0])
    return HeldObjectEstimate(best.T_correction, best.n_points, best.fitness, best.rmse, best_score, best.hypothesis)


def _facing_camera(points: np.ndarray, camera: np.ndarray, min_points: int) -> np.ndarray:
    """Indices of the points on the side the camera sees (hidden point removal, Katz et al.
    2007): the back and inner walls would pull the visible surface onto them. All points where
    fewer than ``min_points`` would be left."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    diameter = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    _, visible = pcd.hidden_point_removal(camera, 100.0 * max(diameter, float(np.linalg.norm(points.mean(axis=0) - camera))))
    visible = np.asarray(visible)
    return visible if len(visible) >= min_points else np.arange(len(points))


@dataclass(frozen=True)
class LeftBehindConfig:
    """Telling, after a lift, whether the source stayed on the table (the grasp missed it)."""

    band_m: tuple[float, float] = (0.01, 0.04)
    """Heights above the table (m) looked at: the source's foot. A source that was lifted (at
    least ``ExecuteConfig.lift_check_height``, 5 cm) has left this band."""
    cluster_eps_m: float = 0.015
    """The band's points are clustered (DBSCAN, Open3D): a source the missed grasp pushed or
    knocked over is looked for wherever it lies, and flying pixels do not add up."""
    min_share: float = 0.3
    """The source stayed where the largest cluster has at least this share of the points its
    foot had before the grasp."""
    self_filter_margin_m: float = 0.015
    exclude_margin_m: float = 0.015

    def __post_init__(self) -> None:
        lo, hi = self.band_m
        if not 0.0 <= lo < hi:
            raise VilError(f"config LeftBehindConfig.band_m must be (low, high) heights with 0 <= low < high, "
                           f"got {self.band_m!r}")
        if not (self.min_share > 0 and self.cluster_eps_m > 0):
            raise VilError(f"config LeftBehindConfig.min_share and cluster_eps_m must be > 0, got "
                           f"{self.min_share!r} and {self.cluster_eps_m!r}")


def foot_in_view(depth_m: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray, foot: np.ndarray,
                 tol: float = 0.02) -> float:
    """Share of ``foot`` points (world) the view is informative about: seen where they are, or
    seen through (the place is empty), as opposed to hidden behind something nearer (the hand)
    or out of the image."""
    h, w = depth_m.shape
    uv, z, inside = _in_image(foot, K, T_world_cam, w, h)
    u, v = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    if not np.any(inside):
        return 0.0
    d = depth_m[v[inside], u[inside]]
    informative = np.isfinite(d) & (d > 0) & (d > z[inside] - tol)
    return float(np.count_nonzero(informative)) / len(foot)


def source_left_behind(depth_m: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray, source_before: np.ndarray,
                       table: TablePlane, robot_meshes: list[trimesh.Trimesh], exclude_points: np.ndarray,
                       cfg: LeftBehindConfig = LeftBehindConfig()) -> tuple[bool, float]:
    """Whether the source is still on the table after a lift: the largest cluster of points in
    the foot band, off the robot and away from ``exclude_points`` (the target), against the
    source's points in that band before the grasp (``source_before``). The robot's own check
    (its camera, its joints), for deciding to grasp again; returns (stayed, share). (A thumb
    that met a mug's side pushed it 20 cm across the table as the hand closed.)"""
    import open3d as o3d

    n_before = int(np.count_nonzero(in_height_band(source_before, table, cfg.band_m)))
    if n_before == 0:
        return False, 0.0
    flat = pointmap_world(depth_m, K, T_world_cam).reshape(-1, 3)
    pts = flat[np.isfinite(flat).all(axis=1)]
    pts = pts[in_height_band(pts, table, cfg.band_m)]
    pts = pts[_off_known(pts, robot_meshes, cfg.self_filter_margin_m, exclude_points, cfg.exclude_margin_m)]
    if len(pts) == 0:
        return False, 0.0
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).cluster_dbscan(cfg.cluster_eps_m, 5))
    largest = int(np.bincount(labels[labels >= 0]).max()) if np.any(labels >= 0) else 0
    share = largest / n_before
    return share >= cfg.min_share, float(share)
