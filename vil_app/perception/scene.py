"""Scene geometry: depth back-projection, the table plane (Open3D RANSAC) and the workspace above it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T, make_T
from vil_app.rendering.camera import Intrinsics


@dataclass(frozen=True)
class TableConfig:
    """Table plane estimation and the workspace box above it."""

    voxel_m: float = 0.01
    """Voxel size the cloud is thinned to before RANSAC."""
    ransac_threshold_m: float = 0.008
    """Inlier distance of the plane RANSAC."""
    ransac_iterations: int = 500
    max_tilt_deg: float = 30.0
    """The table normal must be within this angle of world +z (DESIGN.md: world z is up)."""
    min_inlier_fraction: float = 0.2
    """A plane must hold at least this fraction of the thinned cloud to count as the table."""
    workspace_min_height_m: float = 0.012
    """Points lower than this above the plane belong to the table (noise band)."""
    workspace_max_height_m: float = 0.6
    hull_margin_m: float = 0.02
    """The workspace extends this far beyond the table's visible outline."""
    seed: int = 0


def pointmap(depth_m: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Organised camera-frame points ``(H, W, 3)``; NaN where depth is missing (0 or not finite)."""
    h, w = depth_m.shape
    if (h, w) != (K.height, K.width):
        raise VilError(f"depth image is {w}x{h} but the camera intrinsics say {K.width}x{K.height}")
    z = depth_m.astype(np.float64)
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    u = (np.arange(w, dtype=np.float64) - K.cx) / K.fx
    v = (np.arange(h, dtype=np.float64) - K.cy) / K.fy
    out = np.empty((h, w, 3))
    out[..., 0] = u[None, :] * z
    out[..., 1] = v[:, None] * z
    out[..., 2] = z
    return out


def pointmap_world(depth_m: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray) -> np.ndarray:
    """Organised world-frame points ``(H, W, 3)``; NaN where depth is missing."""
    pc = pointmap(depth_m, K)
    return pc @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def project(points_world: np.ndarray, K: Intrinsics, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(N, 2)`` (u, v) and camera depth ``(N,)`` of world points."""
    T_cam_world = np.linalg.inv(T_world_cam)
    pc = apply_T(T_cam_world, points_world)
    z = pc[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    uv = np.stack([K.fx * pc[:, 0] / zs + K.cx, K.fy * pc[:, 1] / zs + K.cy], axis=1)
    return uv, z


@dataclass(frozen=True)
class TablePlane:
    """The table: plane ``normal . p + offset = 0`` (normal up, world frame), a table frame
    (origin on the plane below the inliers' centroid, +z the normal) and the convex outline of
    its visible part in that frame."""

    normal: np.ndarray
    offset: float
    T_world_table: np.ndarray
    hull_xy: np.ndarray
    inlier_rms_m: float
    cfg: TableConfig

    def height(self, points_world: np.ndarray) -> np.ndarray:
        """Signed height of world points above the plane (metres)."""
        return np.asarray(points_world, np.float64) @ self.normal + self.offset

    def over_table(self, points_world: np.ndarray, margin: float | None = None) -> np.ndarray:
        """Boolean mask: points above or below the table's visible outline grown by ``margin``
        (default ``cfg.hull_margin_m``)."""
        p = np.asarray(points_world, np.float64).reshape(-1, 3)
        local = (p - self.T_world_table[:3, 3]) @ self.T_world_table[:3, :2]
        return _inside_convex(local, self.hull_xy, self.cfg.hull_margin_m if margin is None else margin)

    def height_over_table(self, points_world: np.ndarray, margin: float | None = None) -> np.ndarray:
        """Height above the plane of points over the table's outline, +inf for the others (an arm
        beside the table may be lower than its top)."""
        p = np.asarray(points_world, np.float64).reshape(-1, 3)
        return np.where(self.over_table(p, margin), self.height(p), np.inf)

    def in_workspace(self, points_world: np.ndarray) -> np.ndarray:
        """Boolean mask: above the table's noise band, below the workspace top, over the table."""
        p = np.asarray(points_world, np.float64)
        h = self.height(p)
        ok = np.isfinite(h) & (h > self.cfg.workspace_min_height_m) & (h < self.cfg.workspace_max_height_m)
        if ok.any():
            idx = np.nonzero(ok)[0]
            ok[idx[~self.over_table(p[ok])]] = False
        return ok


def _inside_convex(xy: np.ndarray, hull: np.ndarray, margin: float) -> np.ndarray:
    """Points inside a counter-clockwise convex polygon grown by ``margin``."""
    a = hull
    b = np.roll(hull, -1, axis=0)
    e = b - a
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    # outward normals of a CCW polygon; signed distance of each point to each edge line
    d = np.einsum("nmk,mk->nm", xy[:, None, :] - a[None], n)
    return (d <= margin).all(axis=1)


def ransac_plane(points: np.ndarray, threshold: float, iterations: int, rng: np.random.Generator,
                 chunk: int = 64) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane ``n . x + d = 0`` (unit ``n``) through 3 of ``points`` with the most points
    within ``threshold``, of ``iterations`` random triples; returns ``n``, ``d`` and the inlier
    indices.

    Written here rather than Open3D's ``segment_plane``, which is not reproducible: with a fixed
    seed and one OpenMP thread, 16 of 300 calls on one head-camera cloud returned another plane,
    and that 4 um shift of the table changed a whole execute trial's outcome between processes.
    Here the triples come from ``rng`` and the best one is the first with the most inliers."""
    p = np.asarray(points, np.float64)
    idx = rng.integers(0, len(p), size=(iterations, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, a[ok])
    if len(n) == 0:
        raise VilError("every RANSAC sample of the points was degenerate (collinear)")
    counts = np.concatenate([(np.abs(p @ n[i:i + chunk].T + d[i:i + chunk]) < threshold).sum(axis=0)
                             for i in range(0, len(n), chunk)])
    best = int(np.argmax(counts))
    inliers = np.nonzero(np.abs(p @ n[best] + d[best]) < threshold)[0]
    return n[best], float(d[best]), inliers


def estimate_table(points_world: np.ndarray, cfg: TableConfig = TableConfig(), where: str = "") -> TablePlane:
    """Find the table as the largest near-horizontal plane of a world-frame cloud (RANSAC)."""
    import open3d as o3d
    from scipy.spatial import ConvexHull

    p = np.asarray(points_world, np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 100:
        raise VilError(f"too few valid depth points ({len(p)}) to find the table{where}")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    rest = np.asarray(pcd.voxel_down_sample(cfg.voxel_m).points)
    rest = rest[np.lexsort(rest.T[::-1])]  # an order that does not depend on the voxel hash map's
    n_total = len(rest)
    rng = np.random.default_rng(cfg.seed)
    cos_tilt = np.cos(np.radians(cfg.max_tilt_deg))
    for _ in range(4):
        if len(rest) < 0.5 * cfg.min_inlier_fraction * n_total or len(rest) < 10:
            break
        n, d, inl = ransac_plane(rest, cfg.ransac_threshold_m, cfg.ransac_iterations, rng)
        if n[2] < 0:
            n, d = -n, -d
        if n[2] >= cos_tilt and len(inl) >= cfg.min_inlier_fraction * n_total:
            pts = rest[inl]
            # refine on all points within the threshold by least squares
            full_d = p @ n + d
            near = p[np.abs(full_d) < cfg.ransac_threshold_m]
            c = near.mean(axis=0)
            _, _, vt = np.linalg.svd(near - c, full_matrices=False)
            n2 = vt[2] if vt[2][2] > 0 else -vt[2]
            d2 = -float(n2 @ c)
            rms = float(np.sqrt(np.mean((near @ n2 + d2) ** 2)))
            x = np.array([1.0, 0.0, 0.0]) - n2[0] * n2
            x /= np.linalg.norm(x)
            y = np.cross(n2, x)
            origin = c - (c @ n2 + d2) * n2
            T = make_T(np.stack([x, y, n2], axis=1), origin)
            local = (pts - origin) @ np.stack([x, y], axis=1)
            hull = local[ConvexHull(local).vertices]
            return TablePlane(normal=n2, offset=d2, T_world_table=T, hull_xy=hull, inlier_rms_m=rms, cfg=cfg)
        rest = np.delete(rest, inl, axis=0)
    raise VilError(
        f"no table plane found{where}: no near-horizontal plane (within {cfg.max_tilt_deg} deg of world +z) "
        f"holds {cfg.min_inlier_fraction:.0%} of the depth points; check camera.yaml's T_world_cam"
    )


def icp_point_to_point(src: np.ndarray, dst: np.ndarray, init: np.ndarray, max_dist: float, fine_dist: float,
                       iterations: int) -> tuple[np.ndarray, float, float]:
    """Point-to-point ICP (Open3D) of ``src`` onto ``dst`` from ``init``, coarse (``max_dist``) then
    fine (``fine_dist``); returns the transform, fitness (share of ``src`` matched) and inlier RMSE."""
    import open3d as o3d

    reg = o3d.pipelines.registration

    def pcd(points: np.ndarray):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))

    s, d = pcd(src), pcd(dst)
    crit = reg.ICPConvergenceCriteria(max_iteration=iterations)
    est = reg.TransformationEstimationPointToPoint()
    r = reg.registration_icp(s, d, max_dist, init, est, crit)
    r = reg.registration_icp(s, d, fine_dist, r.transformation, est, crit)
    return np.asarray(r.transformation).copy(), float(r.fitness), float(r.inlier_rmse)
