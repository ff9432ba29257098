"""Grasp timing and the grasp/relation poses from the tracked hand and objects.

t_g (Bi-KVIL rule, REFERENCE.md 6): a frame is *grasping* when the hand is within
``contact_dist_m`` of the source and still relative to it (palm motion below ``still_m`` per
frame at 15 fps, scaled by the frame rate; the source is at rest then); the grasp is the last
such frame before the source starts moving with the hand. t_T: the first frame from which the
source stays at its final pose (placed and let go, or held at the pouring pose).

Object frames: the observed source cloud has no canonical frame, so its frame is defined as the
world axes moved to the centroid of the source's fused cloud at t_g (``T_world_source``); the
target's likewise at t_T. The grasp pose is the palm (docs/hand_frame.md) in that source frame.

The source's motion t_g -> t_T (:func:`register_motion`): the per-frame track drifts while the
object is held (hand occlusion, a partial near-symmetric view each frame) and the hand's motion
carries the hand fit's errors at both frames (10-25 deg at t_g in side grasps), so neither is
used as it is. The source's clean pre-grasp view (pooled while it rests, moved to t_g) is
registered onto the points seen near it in the frames where it rests from t_T on (hand and
target pixels removed), by robust point-to-plane Levenberg-Marquardt with the hand's motion as a
weak prior: the clouds fix what they show (position, the axis of a bottle), the prior what they
cannot (the turn of a symmetric object about its axis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T, invert_T, make_T, rotation_angle_deg


@dataclass(frozen=True)
class GraspConfig:
    """Grasp timing thresholds and the final registration."""

    contact_dist_m: float = 0.10
    """Bi-KVIL: the hand is near the object below this distance."""
    still_m: float = 0.005
    """The palm counts as still (grasping, not yet lifting) below this motion per frame (15 fps)."""
    max_walkback: int = 2
    """At most this many frames between the grasp and the detected start of the object's motion
    (the detection lags by about that much)."""
    move_thresh_m: float = 0.003
    """The source 'starts moving' once its centroid has left its rest position by this much."""
    rest_dist_m: float = 0.006
    """t_T: the source is at its final pose once within this distance (and ``rest_angle_deg``)."""
    rest_angle_deg: float = 4.0
    reg_scale_m: float = 0.004
    """Scale of the robust (Cauchy) point-to-plane loss of the final registration."""
    reg_max_dist_m: float = 0.03
    """Observed points farther than this from the moved cloud count as unexplained (saturated)."""
    reg_iterations: int = 30
    prior_rot_deg: float = 15.0
    prior_pos_m: float = 0.03
    prior_weight: float = 0.1
    """The hand's motion is a prior of the registration: departing from it by ``prior_rot_deg``
    (and the cloud's centre by ``prior_pos_m``) costs ``prior_weight``, a small share of one
    point's misfit, so the clouds decide what they show and the hand what they cannot (the turn
    of a near-symmetric object about its axis)."""
    rest_frames: int = 5
    """Frames from t_T on (the source at rest there) pooled into the t_T observation."""
    crop_m: float = 0.04
    """Observed points within this distance of a predicted source cloud enter the registration."""
    hand_clearance_m: float = 0.02
    """Observed points this close to the fitted hand's bones are left out of the t_T view."""
    max_points: int = 1200
    """Points per cloud in the registration (evenly subsampled)."""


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


def cloud_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals (unoriented) of a cloud from its k nearest neighbours' covariance."""
    from scipy.spatial import cKDTree

    k = min(k, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    Q = points[idx] - points[idx].mean(1, keepdims=True)
    _, v = np.linalg.eigh(np.einsum("nki,nkj->nij", Q, Q))
    return v[:, :, 0]


def _even(points: np.ndarray, n: int) -> np.ndarray:
    return points[np.linspace(0, len(points) - 1, n).astype(int)] if len(points) > n else points


def register_motion(src_pts_tg: np.ndarray, src_pts_tT: np.ndarray, prior: np.ndarray, starts: tuple[np.ndarray, ...],
                    cfg: GraspConfig) -> tuple[np.ndarray, float]:
    """World-frame motion taking the source cloud at t_g onto what is seen of it at t_T.

    Minimises the mean robust point-to-plane distance of the observed t_T points to the moved
    t_g cloud plus a penalty for departing from ``prior`` (the hand's motion), by
    Levenberg-Marquardt from each of ``starts``; the lowest total cost wins. Returns the motion
    and its cost. Too few points: the prior as it is (cost inf)."""
    from scipy.spatial import cKDTree

    from vil_app.geometry.se3 import rotvec_to_matrix

    if len(src_pts_tg) < 10 or len(src_pts_tT) < 10:
        return prior.copy(), float("inf")
    model = _even(np.asarray(src_pts_tg, np.float64), cfg.max_points)
    obs = _even(np.asarray(src_pts_tT, np.float64), cfg.max_points)
    nrm = cloud_normals(model)
    c = model.mean(0)
    s2 = cfg.reg_scale_m ** 2
    sig_r, sig_t, lam = np.radians(cfg.prior_rot_deg), cfg.prior_pos_m, cfg.prior_weight
    c_prior = prior[:3, :3] @ c + prior[:3, 3]
    R_prior = prior[:3, :3]

    def evaluate(M: np.ndarray) -> tuple[float, tuple]:
        R, t = M[:3, :3], M[:3, 3]
        P, N = model @ R.T + t, nrm @ R.T
        dist, j = cKDTree(P).query(obs, k=1)
        inl = dist < cfg.reg_max_dist_m
        r = np.where(inl, np.einsum("ij,ij->i", obs - P[j], N[j]), cfg.reg_max_dist_m)
        e_rot = _rotvec(R @ R_prior.T)
        e_pos = R @ c + t - c_prior
        cost = float(np.mean(np.log1p(r * r / s2)) + lam * ((e_rot @ e_rot) / sig_r ** 2 + (e_pos @ e_pos) / sig_t ** 2))
        return cost, (P[j], N[j], r, inl, e_rot, e_pos)

    best: tuple[float, np.ndarray] | None = None
    for start in starts:
        M = start.copy()
        f, parts = evaluate(M)
        mu = 1e-3
        for _ in range(cfg.reg_iterations):
            Pj, Nj, r, inl, e_rot, e_pos = parts
            cc = M[:3, :3] @ c + M[:3, 3]
            J = np.concatenate([-np.cross(Pj - cc, Nj), -Nj], 1)
            w = np.where(inl, 1.0 / (s2 + r * r), 0.0) / len(obs)
            H = (J * w[:, None]).T @ J + np.diag([lam / sig_r ** 2] * 3 + [lam / sig_t ** 2] * 3)
            g = (J * w[:, None]).T @ r
            g[:3] += lam * e_rot / sig_r ** 2
            g[3:] += lam * e_pos / sig_t ** 2
            improved = False
            while mu < 1e6:
                x = -np.linalg.solve(H + mu * np.diag(np.diag(H)), g)
                dR = rotvec_to_matrix(x[:3])
                Mn = make_T(dR @ M[:3, :3], dR @ (M[:3, 3] - cc) + cc + x[3:])
                fn, pn = evaluate(Mn)
                if fn < f:
                    M, f, parts, improved = Mn, fn, pn, True
                    mu = max(mu / 3.0, 1e-7)
                    break
                mu *= 4.0
            if not improved or np.linalg.norm(x[:3]) < 1e-5 and np.linalg.norm(x[3:]) < 1e-6:
                break
        if best is None or f < best[0]:
            best = (f, M)
    assert best is not None
    return best[1], best[0]


def _rotvec(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def rest_observation(points_per_frame: list[np.ndarray], predicted: list[np.ndarray], cfg: GraspConfig) -> np.ndarray:
    """The pooled points (world) of the frames where the source rests at t_T that lie within
    ``crop_m`` of any of the ``predicted`` source clouds."""
    from scipy.spatial import cKDTree

    pts = np.concatenate(points_per_frame) if points_per_frame else np.zeros((0, 3))
    if len(pts) == 0:
        return pts
    keep = np.zeros(len(pts), bool)
    for P in predicted:
        keep |= cKDTree(_even(P, 2000)).query(pts, k=1)[0] < cfg.crop_m
    return _voxel_points(pts[keep], 0.003)


def _voxel_points(points: np.ndarray, size: float) -> np.ndarray:
    """One point per occupied voxel (the first)."""
    if len(points) == 0:
        return points
    key = np.floor(points / size).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return points[np.sort(first)]


def pre_grasp_cloud(T_world_obj: np.ndarray, seen: tuple[np.ndarray, ...], t_g: int) -> np.ndarray:
    """The source's observed points from the frames up to t_g, moved to its pose at t_g (it
    rests there, so this is the cleanest view of it, free of tracking drift while held)."""
    parts = [apply_T(T_world_obj[t_g] @ invert_T(T_world_obj[t]), seen[t]) for t in range(t_g + 1) if len(seen[t])]
    return _voxel_points(np.concatenate(parts), 0.003) if parts else np.zeros((0, 3))


def object_frame(points_world: np.ndarray) -> np.ndarray:
    """World axes at the centroid of a cloud (the frame we give an observed object)."""
    return make_T(None, np.asarray(points_world).mean(0))


def grasp_poses(t_g: int, palm: np.ndarray, src_cloud_tg: np.ndarray, src_reg_tg: np.ndarray, src_obs_tT: np.ndarray,
                tgt_cloud_tT: np.ndarray, prior: np.ndarray, starts: tuple[np.ndarray, ...],
                cfg: GraspConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Source frame at t_g, target frame at t_T, palm in the source frame, the registered source
    motion t_g -> t_T (``src_reg_tg`` onto ``src_obs_tT``, the hand's motion ``prior`` as the
    prior) and the source pose in the target frame at t_T."""
    T_ws = object_frame(src_cloud_tg)
    T_wt = object_frame(tgt_cloud_tT)
    T_sp = invert_T(T_ws) @ palm[t_g]
    motion, _ = register_motion(src_reg_tg, src_obs_tT, prior, starts, cfg)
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
