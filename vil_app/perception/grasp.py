"""Grasp timing and the grasp/relation poses from the tracked hand and objects.

t_g (Bi-KVIL rule, REFERENCE.md 6): a frame is *grasping* when the hand is within
``contact_dist_m`` of the source and still relative to it (palm motion below ``still_m`` per
frame at 15 fps, scaled by the frame rate; the source is at rest then); the grasp is the last
such frame before the source starts moving with the hand. t_T: the first frame from which the
source stays at its final pose (placed and let go, or held at the pouring pose).

Object frames: the observed source cloud has no canonical frame, so its frame is defined as the
world axes moved to the centroid of the source's fused cloud at t_g (``T_world_source``); the
target's likewise at t_T. The grasp pose is the palm (docs/hand_frame.md) in that source frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T, invert_T, make_T, perpendicular_basis, rotation_angle_deg, rotvec_to_matrix
from vil_app.perception.revolution import (
    Profile,
    RevolutionAxis,
    RevolutionConfig,
    fit_axis,
    floor_height,
    is_revolution,
    register_to_profile,
)
from vil_app.perception.scene import TablePlane


@dataclass(frozen=True)
class GraspConfig:
    """Grasp timing thresholds and the final registration."""

    contact_dist_m: float = 0.10
    """Bi-KVIL: the hand is near the object below this distance."""
    still_m: float = 0.005
    """The palm counts as still (grasping, not yet lifting) below this motion per frame (15 fps)."""
    max_walkback: int = 4
    """At most this many frames between the grasp and the detected start of the object's motion
    (the detection lags by up to that much: a bottle lifted by its neck was found moving 4 frames
    after it had left the table; with 2, t_g came 2 frames late in 4 of 28 benchmark demos, the
    bottle 1.2-1.6 cm up already)."""
    move_thresh_m: float = 0.003
    """The source 'starts moving' once its centroid has left its rest position by this much."""
    rest_dist_m: float = 0.006
    """t_T: the source is at its final pose once within this distance (and ``rest_angle_deg``)."""
    rest_angle_deg: float = 4.0
    icp_max_dist_m: float = 0.01
    icp_coarse_dist_m: tuple[float, ...] = (0.04, 0.02)
    """Coarse ICP passes (correspondence distances, m) before the ``icp_max_dist_m`` ones: the
    hand's pose, from keypoints of a hand closed around a bottle, drifted 5-8 cm / 30-45 deg
    over the bundled pour_bottle demo (ground truth), beyond a 1 cm correspondence search."""
    icp_iterations: int = 40
    max_correction_m: float = 0.08
    max_correction_deg: float = 45.0
    """The registration may correct the hand's motion by at most this much, and only where it
    fits the view at t_T better than the hand's motion does."""
    min_fitness: float = 0.5
    """... and where at least this share of the points seen at t_T lie on the moved model."""
    trust_hand_fitness: float = 0.7
    """The hand's motion is kept as it is where this share of the points seen at t_T already
    lie within ``icp_max_dist_m`` of the model it moves: ICP on a partial view of a nearly
    symmetric body then slides it (on the bundled pour_mug demo: 1.1 cm / 5 deg from the truth
    by the hand, 2.7 cm / 18 deg after ICP)."""
    revolution: RevolutionConfig = field(default_factory=RevolutionConfig)
    """A source that is a body of revolution is registered by its profile (see
    :func:`register_revolution`)."""
    view_margin_m: float = 0.04
    """The source's view: points within this margin of where the registration starts it ..."""
    view_target_dist_m: float = 0.008
    """... that are farther than this from the target's model ..."""
    voxel_m: float = 0.003
    min_view_points: int = 30
    min_revolution_fitness: float = 0.8
    """The profile registration is used where at least this share of the view lies on it (and
    more than at the start)."""


@dataclass(frozen=True, eq=False)
class GraspResult:
    t_g: int
    t_T: int
    T_world_source_tg: np.ndarray
    T_world_target_tT: np.ndarray
    T_source_palm: np.ndarray
    source_motion: np.ndarray
    """World-frame rigid motion of the source from t_g to t_T (registered)."""
    T_target_source_tT: np.ndarray
    min_hand_distance: np.ndarray
    """(N,) smallest hand-source distance per frame (inf where the hand is not seen)."""


def centroid_track(T_world_obj: np.ndarray, model: np.ndarray) -> np.ndarray:
    c = model.mean(0)
    return np.einsum("nij,j->ni", T_world_obj[:, :3, :3], c) + T_world_obj[:, :3, 3]


def grasp_timing(
    fps: float,
    src_T: np.ndarray,
    src_model: np.ndarray,
    palm: np.ndarray,
    hand_ok: np.ndarray,
    hand_dist: np.ndarray,
    cfg: GraspConfig,
) -> tuple[int, int]:
    """(t_g, t_T) from the source track, the palm poses and the hand-source distances."""
    n = len(src_T)
    pos = centroid_track(src_T, src_model)
    disp = np.linalg.norm(pos - pos[0], axis=1)
    moving = disp > cfg.move_thresh_m
    # first frame from which the source keeps moving away (two frames in a row, to skip blips)
    starts = [t for t in range(1, n - 1) if moving[t] and moving[t + 1]]
    near = np.nonzero(hand_ok & (hand_dist < cfg.contact_dist_m))[0]
    if len(near) == 0:
        seen = np.nonzero(hand_ok)[0]
        if len(seen) == 0:
            raise VilError("the hand was not found in any frame", stage="perception")
        best = int(seen[np.argmin(hand_dist[seen])])
        raise VilError(f"the hand never comes within {cfg.contact_dist_m * 100:.0f} cm of an object (closest: "
                       f"{hand_dist[best] * 100:.1f} cm at frame {best}; hand seen in frames {_ranges(seen)})",
                       stage="perception")
    if not starts:
        raise VilError(f"the hand never grasps an object: no object moves with the hand (the hand is near the "
                       f"objects in frames {_ranges(near)}, but no object leaves its place)", stage="perception")
    t_move = starts[0]
    if hand_dist[max(0, t_move - 3):t_move + 3].min() > cfg.contact_dist_m:
        raise VilError(f"an object moves at frame {t_move} but the hand is not near it (closest "
                       f"{hand_dist[max(0, t_move - 3):t_move + 3].min() * 100:.1f} cm); the hand never touches the moving object",
                       stage="perception")
    # Bi-KVIL: the hand is near and still relative to the object until the object starts moving
    # with it; the detected start of the motion lags (a registration must beat 'stayed put'), so
    # walk back along the palm while it is still moving: the grasp is the last frame it was still
    thr = cfg.still_m * 15.0 / fps
    t_g = t_move
    while (t_g > max(0, t_move - cfg.max_walkback) and hand_ok[t_g] and hand_ok[t_g - 1]
           and np.linalg.norm(palm[t_g, :3, 3] - palm[t_g - 1, :3, 3]) > thr):
        t_g -= 1
    if hand_dist[t_g] >= cfg.contact_dist_m:
        t_g = t_move - 1
    # t_T: first frame from which the source stays at its final pose
    end = n - 1
    far = np.array([np.linalg.norm(pos[t] - pos[end]) > cfg.rest_dist_m
                    or rotation_angle_deg(src_T[t, :3, :3], src_T[end, :3, :3]) > cfg.rest_angle_deg for t in range(n)])
    moving_idx = np.nonzero(far[t_move:])[0]
    t_T = t_move + int(moving_idx[-1]) + 1 if len(moving_idx) else t_move + 1
    return int(t_g), int(min(max(t_T, t_move + 1), n - 1))


def register_motion(src_pts_tg: np.ndarray, src_pts_tT: np.ndarray, init: np.ndarray, cfg: GraspConfig) -> np.ndarray:
    """World-frame motion taking the source cloud at t_g onto its cloud at t_T: ICP from ``init``
    (the hand's motion), coarse to fine, where the hand's motion does not explain the view at
    t_T (``trust_hand_fitness``); kept only if it explains the view better than ``init`` and
    stays within the allowed correction.

    The view at t_T (partial, the hand in front of it) is registered onto the t_g model, not the
    other way: then every seen point must find the model, while the model's unseen side costs
    nothing (the other direction matched 21 % of the model on the pour_bottle demo).
    (A second start from the tracked object motion was tried: its ICP fitness picks wrong
    rotations of near-symmetric partial clouds, so the hand's motion is the only start.)"""
    import open3d as o3d

    reg = o3d.pipelines.registration
    if len(src_pts_tg) < 10 or len(src_pts_tT) < 10:
        return init
    model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_pts_tg))
    seen = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_pts_tT))
    crit = reg.ICPConvergenceCriteria(max_iteration=cfg.icp_iterations)
    est = reg.TransformationEstimationPointToPoint()
    init = np.asarray(init, dtype=np.float64)
    T_back = invert_T(init)  # the view at t_T moved back onto the model at t_g
    if reg.evaluate_registration(seen, model, cfg.icp_max_dist_m, T_back).fitness >= cfg.trust_hand_fitness:
        return init
    fine = cfg.icp_max_dist_m * 0.5
    for dist in (*cfg.icp_coarse_dist_m, cfg.icp_max_dist_m, fine):
        r = reg.registration_icp(seen, model, dist, T_back, est, crit)
        T_back = np.asarray(r.transformation).copy()
    before = reg.evaluate_registration(seen, model, fine, invert_T(init)).fitness
    T = invert_T(T_back)
    dT = invert_T(init) @ T
    if (r.fitness < cfg.min_fitness or r.fitness <= before or np.linalg.norm(dT[:3, 3]) > cfg.max_correction_m
            or rotation_angle_deg(np.eye(3), dT[:3, :3]) > cfg.max_correction_deg):
        return init
    return T


def registration_start(kind: str, palm_tg: np.ndarray, palm_tT: np.ndarray, src_tg: np.ndarray,
                       src_tT: np.ndarray) -> np.ndarray:
    """The source's world motion t_g -> t_T that :func:`register_motion` starts from.

    In the hand from t_g on, the source turns as the hand turns: the rotation is the hand's (the
    tracked object's own rotation, from partial views of near-symmetric bodies, was 20-141 deg off
    in 8 of 14 benchmark demos). Where it is at t_T: a pour still holds it, so the translation is
    the hand's too; a place has let go of it, and the hand has moved on (up to 12 cm in the
    benchmark's demos) while the resting source is in view: there its tracked centroid gives the
    translation."""
    M = palm_tT @ invert_T(palm_tg)
    if kind == "place":
        M[:3, 3] = src_tT.mean(axis=0) - M[:3, :3] @ src_tg.mean(axis=0)
    return M


def resting_cloud(T_world_obj: np.ndarray, seen_points: tuple[np.ndarray, ...], t_g: int, voxel_m: float) -> np.ndarray:
    """The source as it was seen resting before the grasp: its observed points over the frames
    up to t_g where its tracked pose is the one at t_g, fused (voxel grid). Unlike the tracker's
    model, no point here was placed with a carried pose (a bottle's model, grown while it was
    carried 2-8 cm off along its axis, stretched along it)."""
    import open3d as o3d

    same = [t for t in range(t_g + 1) if np.abs(T_world_obj[t] - T_world_obj[t_g]).max() < 1e-9 and len(seen_points[t])]
    if not same:
        return np.zeros((0, 3))
    P = np.concatenate([seen_points[t] for t in same])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P.astype(np.float64)))
    out = np.asarray(pcd.voxel_down_sample(voxel_m).points)
    return out[np.lexsort(out.T[::-1])]


def source_view(points_world: np.ndarray, hand_mask: np.ndarray, table: TablePlane, predicted: np.ndarray,
                target_cloud: np.ndarray, placed: bool, cfg: GraspConfig) -> np.ndarray:
    """The source's points in one frame, segmented afresh (the tracker assigns points near its
    own, possibly slid, pose): valid, in the workspace, not hand, within ``cfg.view_margin_m`` of
    the ``predicted`` source cloud (and, for a placed source, of the target it was put in), not
    on the target's model; for a placed source the largest connected cluster of those."""
    import open3d as o3d
    from scipy import ndimage
    from scipy.spatial import cKDTree

    ok = np.isfinite(points_world[..., 0]) & ~ndimage.binary_dilation(hand_mask, iterations=3)
    P = points_world[ok]
    P = P[table.in_workspace(P)]
    box = np.concatenate([predicted, target_cloud]) if placed else predicted
    lo, hi = box.min(0) - cfg.view_margin_m, box.max(0) + cfg.view_margin_m
    P = P[np.all((P >= lo) & (P <= hi), axis=1)]
    if len(P) and len(target_cloud):
        P = P[cKDTree(target_cloud).query(P)[0] > cfg.view_target_dist_m]
    if len(P) == 0:
        return P
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P.astype(np.float64))).voxel_down_sample(cfg.voxel_m)
    V = np.asarray(pcd.points)
    V = V[np.lexsort(V.T[::-1])]
    if placed and len(V) >= 10:
        lab = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(V)).cluster_dbscan(eps=0.01, min_points=5))
        if (lab >= 0).any():
            V = V[lab == np.bincount(lab[lab >= 0]).argmax()]
    return V


def body_of_revolution(rest: np.ndarray, table: TablePlane, cfg: GraspConfig) -> RevolutionAxis | None:
    """The resting source's axis where it is a body of revolution (a bottle; a mug's handle
    breaks the symmetry), else None."""
    if len(rest) < 50:
        return None
    axis = fit_axis(rest, table.normal, cfg.revolution)
    return axis if is_revolution(axis, cfg.revolution) else None


def register_revolution(rest: np.ndarray, axis: RevolutionAxis, view: np.ndarray, start: np.ndarray,
                        table: TablePlane, cfg: GraspConfig) -> np.ndarray | None:
    """The motion t_g -> t_T of a source that is a body of revolution about ``axis``: its resting
    cloud's profile registered to the view, from ``start`` and from ``start`` moved onto the
    view's centroid, each also upside down; the spin about the axis stays the hand's (a view
    cannot see it). None where the view is too small or explains too little.

    On the benchmark's 14 bottle demos (2026-12-18) ICP from the hand's motion was kept in 4
    (the trust test) and slid elsewhere; the profile registration put 9 within 1.5 cm / 10 deg."""
    rc = cfg.revolution
    if len(view) < cfg.min_view_points:
        return None
    floor = floor_height(axis, table.normal, float(table.height(axis.point[None])[0]), rc)
    profile = Profile(rest, axis, rc, floor)
    # the start as it is and upside down (turned half a turn about its axis' middle, which a hand
    # fit 140 deg off needs), each also moved onto the view's centroid
    flipped = start @ make_T(rotvec_to_matrix(perpendicular_basis(axis.direction)[0] * np.pi), None)
    flipped[:3, 3] += apply_T(start, axis.point[None])[0] - apply_T(flipped, axis.point[None])[0]
    starts = []
    for s in (start, flipped):
        centred = s.copy()
        centred[:3, 3] += view.mean(0) - apply_T(s, rest).mean(0)
        starts += [s, centred]
    fit0 = float((profile.distance((view - start[:3, 3]) @ start[:3, :3]) < rc.inlier_m).mean())
    M, fit = register_to_profile(profile, view, starts, rc)
    if fit < cfg.min_revolution_fitness or fit <= fit0:
        return None
    return M


def object_frame(points_world: np.ndarray) -> np.ndarray:
    """World axes at the centroid of a cloud (the frame we give an observed object)."""
    return make_T(None, np.asarray(points_world).mean(0))


def grasp_poses(t_g: int, t_T: int, palm: np.ndarray, src_cloud_tg: np.ndarray, src_cloud_tT_model: np.ndarray,
                src_seen_tT: np.ndarray, tgt_cloud_tT: np.ndarray, motion_track: np.ndarray,
                cfg: GraspConfig, motion: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Source frame at t_g, target frame at t_T, palm in the source frame, the registered source
    motion t_g -> t_T (``motion`` where already registered, else :func:`register_motion` from
    ``motion_track``) and the source pose in the target frame at t_T."""
    T_ws = object_frame(src_cloud_tg)
    T_wt = object_frame(tgt_cloud_tT)
    T_sp = invert_T(T_ws) @ palm[t_g]
    if motion is None:  # refine the tracked motion by registering the t_g cloud onto what is seen at t_T
        motion = register_motion(src_cloud_tg, src_seen_tT if len(src_seen_tT) >= 30 else src_cloud_tT_model, motion_track, cfg)
    T_ts = invert_T(T_wt) @ motion @ T_ws
    return T_ws, T_wt, T_sp, motion, T_ts


def hand_source_distance(hand_points: list[np.ndarray | None], src_T: np.ndarray, model: np.ndarray) -> np.ndarray:
    """Per frame, the smallest distance between the hand's points (keypoints/surface samples)
    and the source's model at its tracked pose; inf where the hand is not seen."""
    from scipy.spatial import cKDTree

    out = np.full(len(src_T), np.inf)
    sub = model[:: max(1, len(model) // 800)]
    for t, hp in enumerate(hand_points):
        if hp is None or len(hp) == 0:
            continue
        out[t] = float(cKDTree(apply_T(src_T[t], sub)).query(hp, k=1)[0].min())
    return out


def _ranges(idx: np.ndarray) -> str:
    """'3-7, 10, 12-15' for sorted frame numbers."""
    idx = [int(i) for i in idx]
    if not idx:
        return "none"
    out, a, b = [], idx[0], idx[0]
    for i in idx[1:]:
        if i == b + 1:
            b = i
            continue
        out.append(f"{a}-{b}" if b > a else f"{a}")
        a = b = i
    out.append(f"{a}-{b}" if b > a else f"{a}")
    return ", ".join(out)
