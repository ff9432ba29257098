"""Pose transfer with MIMO pose descriptors (NDF / R-NDF optimisation, REFERENCE.md 5).

``transfer_pose``: given a reference pose ``T_ref`` (world frame of the reference cloud) and query
points ``X`` in the pose's own frame, find the pose on a target cloud whose descriptor
phi(T, X | P_target) matches phi(T_ref, X | P_ref) in L1. Many random starts (uniform rotations)
are optimised together in one batched forward pass with Adam; query noise decays over the
iterations; the start with the lowest final loss is kept.
``relational_transfer``: R-NDF style placement from the demo's last frame.
``register_starts``: geometric refinement of an object-frame transfer's starts (ICP of the
reference object's cloud onto the observation), the best kept by Chamfer distance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.mimo.field import Latent, MimoField


@dataclass(frozen=True)
class TransferResult:
    """Best pose ``T`` (4x4, world frame of the target cloud), its loss, and all starts' results."""

    T: np.ndarray
    loss: float
    all_T: np.ndarray  # (S, 4, 4)
    all_loss: np.ndarray  # (S,)
    iters: int
    seconds: float
    fit: float = float("nan")  # symmetric Chamfer distance (m) of the registered reference, if registered


def box_queries(half_extent: np.ndarray | float, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points uniform in an axis-aligned box (the pose frame), seeded."""
    rng = np.random.default_rng(seed)
    h = np.broadcast_to(np.asarray(half_extent, dtype=np.float64), (3,))
    return rng.uniform(-h, h, size=(n, 3))


def gaussian_queries(sigma: float, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points ~ N(0, sigma^2 I) (R-NDF's keypoint query set), seeded."""
    return np.random.default_rng(seed).normal(scale=sigma, size=(n, 3))


def _rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues, differentiable, (B, 3) -> (B, 3, 3)."""
    theta = w.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    k = w / theta
    K = torch.zeros(w.shape[0], 3, 3, dtype=w.dtype, device=w.device)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(1, 2)
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(K)
    return eye + s * K + (1 - c) * (K @ K)


def optimise_pose(field: MimoField, latent: Latent, target_desc: torch.Tensor, X: np.ndarray,
                  T_init: np.ndarray, iters: int = 60, lr: float = 0.02, noise: float = 0.0025,
                  noise_decay: float = 0.5, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Minimise mean |phi(T_s, X) - target_desc| from each start ``T_init[s]`` (``target_desc``
    (Q, D) shared by all starts, or (S, Q, D) one per start); returns final
    poses (S, 4, 4) and losses (S,). Translation is optimised in network units."""
    dev = field.device
    S = len(T_init)
    R0 = torch.as_tensor(T_init[:, :3, :3], dtype=torch.float32, device=dev)
    t0 = torch.as_tensor(T_init[:, :3, 3], dtype=torch.float32, device=dev)
    w = torch.zeros(S, 3, device=dev, requires_grad=True)
    dt = torch.zeros(S, 3, device=dev, requires_grad=True)
    opt = torch.optim.Adam([w, dt], lr=lr)
    Xt = torch.as_tensor(X, dtype=torch.float32, device=dev)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    loss_s = torch.zeros(S)
    for it in range(iters):
        R = _rotvec_to_matrix(w) @ R0
        T = torch.zeros(S, 4, 4, device=dev)
        T[:, :3, :3] = R
        T[:, :3, 3] = t0 + dt / field.scale
        T[:, 3, 3] = 1.0
        sig = noise * (noise_decay ** (it / max(iters - 1, 1) * 4.0)) if noise > 0 else 0.0
        Xn = Xt + (torch.randn(Xt.shape, generator=gen).to(dev) * sig if sig > 0 else 0.0)
        d = field.pose_descriptor_t(latent, T, Xn)
        loss_s = (d - (target_desc if target_desc.dim() == 3 else target_desc[None])).abs().sum(-1).mean(-1)
        opt.zero_grad()
        loss_s.sum().backward()
        opt.step()
    with torch.no_grad():
        R = _rotvec_to_matrix(w) @ R0
        T = torch.zeros(S, 4, 4)
        T[:, :3, :3] = R.cpu()
        T[:, :3, 3] = (t0 + dt / field.scale).cpu()
        T[:, 3, 3] = 1.0
        d = field.pose_descriptor_t(latent, T.to(dev), Xt)
        loss_s = (d - (target_desc if target_desc.dim() == 3 else target_desc[None])).abs().sum(-1).mean(-1)
    return T.double().numpy(), loss_s.cpu().double().numpy()


def initial_poses(T_ref: np.ndarray, X: np.ndarray, ref_centre: np.ndarray, target_centre: np.ndarray,
                  n_starts: int, rng: np.random.Generator, trans_noise: float = 0.01) -> np.ndarray:
    """Starts as if the target were the reference rotated about its centre by a uniform random
    rotation (first start: no rotation), plus a small random translation."""
    Rd = Rotation.random(n_starts, random_state=rng).as_matrix()
    Rd[0] = np.eye(3)
    out = np.zeros((n_starts, 4, 4))
    for s in range(n_starts):
        # T = D @ T_ref with D rotating about the reference centre and moving it to the target centre
        D = make_T(Rd[s], target_centre - Rd[s] @ ref_centre + rng.uniform(-trans_noise, trans_noise, 3))
        out[s] = D @ T_ref
    return out


def transfer_pose(field: MimoField, ref_points: np.ndarray, T_ref: np.ndarray, query_X: np.ndarray,
                  target_points: np.ndarray, n_starts: int = 10, iters: int = 60, seed: int = 0,
                  lr: float = 0.02, noise: float = 0.0025) -> TransferResult:
    """Transfer ``T_ref`` (pose on the reference cloud, world frame) to the target cloud.

    Both clouds should be complete (use ``complete_cloud`` on partial views first)."""
    t_start = time.perf_counter()
    ref_points = np.asarray(ref_points, dtype=np.float64)
    target_points = np.asarray(target_points, dtype=np.float64)
    lat_ref = field.encode(ref_points)
    lat_tgt = field.encode(target_points)
    with torch.no_grad():
        ref_desc = field.pose_descriptor_t(lat_ref, torch.as_tensor(T_ref[None], dtype=torch.float32),
                                           torch.as_tensor(query_X, dtype=torch.float32))[0]
    rng = np.random.default_rng(seed)
    T0 = initial_poses(np.asarray(T_ref, dtype=np.float64), query_X, lat_ref.centre, lat_tgt.centre, n_starts, rng)
    with torch.enable_grad():
        Ts, losses = optimise_pose(field, lat_tgt, ref_desc, query_X, T0, iters=iters, lr=lr,
                                   noise=noise, seed=seed)
    best = int(np.argmin(losses))
    return TransferResult(Ts[best], float(losses[best]), Ts, losses, iters, time.perf_counter() - t_start)


@dataclass(frozen=True)
class ViewEvidence:
    """What one view says about an object besides its completed cloud: the observed (partial)
    ``points``, the ``camera_centre`` they were seen from (free space along the rays), and the
    ``support_plane`` ``(nx, ny, nz, d)`` (``n . p + d = 0``, ``n`` up) of the table it rests on,
    if it rests on one."""

    points: np.ndarray
    camera_centre: np.ndarray | None = None
    support_plane: np.ndarray | None = None
    upright: bool = False
    """The object stands on the plane with its up axis along the normal, as the target of a
    pour or place must (its opening up): poses tilted more than ``RegistrationConfig.upright_deg``
    are not considered. (The container field, poorly trained, scored an upside-down frame best
    on the place_mug demo; the demonstrated relation then held the mug upside down.)"""


@dataclass(frozen=True)
class RegistrationConfig:
    """ICP refinement of object-frame transfers (``register_starts``)."""

    enabled: bool = True
    max_distance: float = 0.01  # m, ICP correspondence distance
    iters: int = 40
    azimuth_steps: int = 12
    """Turns about the up (z) axis tried from each of the ``azimuth_bases`` best registered starts."""
    azimuth_bases: int = 2
    flip: bool = True
    """Also sweep each base turned upside down: on the pour_mug demo all 8 descriptor starts can
    converge with the mug upside down, and free space must then choose between both."""
    free_space_weight: float = 0.05
    """m of Chamfer distance that a pose placing all of the reference in seen-through space costs."""
    free_space_margin: float = 0.005  # m: a point this much in front of the observed surface is a violation
    free_space_angle: float = 0.01  # rad: rays within this angle count as the same ray
    observed_weight: float = 10.0
    """Weight of the observed points' mean distance to the placed reference, added to the score
    (the completed cloud of a poorly reconstructed category can favour wrong poses). `vil-app
    bench frames`, 10 resting test instances each: container median 12.6 deg / 7 of 10 within
    20 deg with it, 25.5 deg / 5 of 10 without; mug 3.5 / 9 of 10 with, 3.1 / 8 of 10 without."""
    upright_sweep: bool = True
    """With a support plane, the sweep also starts from each base turned upright (or upside down)
    onto the plane's normal, whatever its tilt: on one-view bowls the best registered start lay
    24-75 deg tilted (beyond ``snap_deg``) in 2 of 3 execute trials looked at."""
    upright_deg: float = 30.0
    """With upright evidence: the largest tilt (deg) of a pose's up axis from the plane's normal."""
    score_at_rest: bool = True
    """With a support plane: each registered pose is scored as it will be returned, stood on the
    plane (``rest_on_plane``). ICP from a start turned upside down leaves the reference at the
    height of the start, half a body length off; scored there, the true pose of an upright
    bottle (pour_bottle execute trial 1, seed 0) lost to the upside-down one, 0.17 against
    0.08 once both rested on the table."""
    snap_deg: float = 20.0
    """With a support plane: a registered up axis (z) within this angle of its normal (or of the
    opposite) is turned onto it, and the placed reference is moved along the normal until its
    lowest point is on the plane. An object resting on a table in one of these categories' stable
    poses stands exactly upright (or upside down) on it; the registration's residual tilt
    (measured: 7-15 deg on the bundled place demos) and its height offset (ICP centres the
    canonical object on an instance of another size: 12-21 mm) would both carry into the
    demonstrated placement."""


def _explained(observed: np.ndarray, placed: np.ndarray) -> float:
    """Mean distance (m) from each observed point to the placed reference: how well the pose
    explains what the camera saw (one way: the reference's unseen side costs nothing)."""
    from scipy.spatial import cKDTree

    return float(cKDTree(placed).query(observed)[0].mean())


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return _explained(a, b) + _explained(b, a)


def free_space_violation(points: np.ndarray, observed: np.ndarray, camera_centre: np.ndarray,
                         margin: float = 0.005, angle: float = 0.01) -> float:
    """Fraction of ``points`` that lie in space the camera saw through: along their ray from the
    camera, every observed point within ``angle`` rad is more than ``margin`` farther away.
    (No library scores a pose hypothesis against one view's free space; a k-d tree over unit ray
    directions does it in a few milliseconds.)"""
    from scipy.spatial import cKDTree

    dq = np.asarray(points, dtype=np.float64) - camera_centre
    rq = np.linalg.norm(dq, axis=1)
    do = np.asarray(observed, dtype=np.float64) - camera_centre
    ro = np.linalg.norm(do, axis=1)
    tree = cKDTree(do / ro[:, None])
    nearest = np.full(len(dq), np.inf)
    # the nearest observed range among each ray's neighbours (sparse matrix of pairs)
    pairs = tree.sparse_distance_matrix(cKDTree(dq / rq[:, None]), angle, output_type="coo_matrix")
    np.minimum.at(nearest, pairs.col, ro[pairs.row])
    seen = np.isfinite(nearest)
    return float(np.mean(seen & (nearest > rq + margin)))


def register_starts(result: TransferResult, ref_points: np.ndarray, target_points: np.ndarray,
                    evidence: ViewEvidence | None = None,
                    cfg: RegistrationConfig = RegistrationConfig()) -> TransferResult:
    """Refine every start of an object-frame transfer (``ref_points`` in the reference object's
    own frame, placed by ``result.all_T``) by point-to-point ICP onto the target cloud joined by
    the really observed points, then sweep the best ``cfg.azimuth_bases`` of them about their
    own z axis (``cfg.azimuth_steps`` turns, each ICP-refined); keep the lowest score: symmetric
    Chamfer distance of the placed reference to that cloud, plus (with the evidence's camera)
    ``free_space_weight`` x the fraction of it in seen-through space. (A support-plane term, the
    lowest point of a resting object on the table, was measured and dropped: the canonical
    object's height differs from the instance's, so it moved correct poses as often as wrong ones.)

    Why: the descriptor loss alone leaves the azimuth of a mug 30-110 deg off on one-view
    reconstructions (handle not resolved) and can prefer an upside-down mug; ICP alone cannot
    turn a nearly axisymmetric body to its handle (it is stuck within a few degrees of its start),
    hence the sweep about the category's up axis (z in every canonical frame, DESIGN.md), upright
    and upside down."""
    import open3d as o3d

    t0 = time.perf_counter()
    ref = np.asarray(ref_points, dtype=np.float64)
    tgt = np.asarray(target_points, dtype=np.float64)
    obs = np.asarray(evidence.points, dtype=np.float64) if evidence is not None else np.zeros((0, 3))
    if len(obs):
        tgt = np.concatenate([tgt, obs])
    src_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref))
    tgt_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=cfg.iters)
    c = None if evidence is None or evidence.camera_centre is None else np.asarray(evidence.camera_centre, np.float64)
    plane = None if evidence is None or evidence.support_plane is None else np.asarray(evidence.support_plane, np.float64)
    up = None
    if plane is not None and evidence is not None and evidence.upright:
        up = plane[:3] / np.linalg.norm(plane[:3])

    def refine(starts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Ts = np.stack([np.asarray(o3d.pipelines.registration.registration_icp(
            src_pc, tgt_pc, cfg.max_distance, T0, est, crit).transformation) for T0 in starts])
        if plane is not None and cfg.score_at_rest:
            Ts = np.stack([rest_on_plane(T, ref, plane, cfg.snap_deg) for T in Ts])
        placed = [ref @ T[:3, :3].T + T[:3, 3] for T in Ts]
        fits = np.array([_chamfer(p, tgt) for p in placed])
        score = fits.copy()
        if cfg.observed_weight > 0 and len(obs):
            score += cfg.observed_weight * np.array([_explained(obs, p) for p in placed])
        if c is not None and len(obs):
            score += cfg.free_space_weight * np.array([
                free_space_violation(p, obs, c, cfg.free_space_margin, cfg.free_space_angle) for p in placed])
        if up is not None:
            score[Ts[:, :3, 2] @ up < np.cos(np.radians(cfg.upright_deg))] = np.inf
        return Ts, fits, score

    Ts, fits, score = refine(result.all_T)
    losses = np.asarray(result.all_loss, dtype=np.float64)
    if cfg.azimuth_steps > 1 and cfg.azimuth_bases > 0:
        centre = ref.mean(axis=0)
        turns = [make_T(Rotation.from_euler("z", a).as_matrix()) for a in
                 np.linspace(0.0, 2 * np.pi, cfg.azimuth_steps, endpoint=False)[1:]]
        if cfg.flip and up is None:  # the same sweep upside down (180 deg about x first)
            flip = make_T(Rotation.from_euler("x", np.pi).as_matrix())
            turns += [Rz @ flip for Rz in [np.eye(4)] + turns]
        # T @ C @ Rz @ inv(C): the placed reference turned about its own z axis through its centre
        C, Ci = make_T(t=centre), make_T(t=-centre)
        bases = np.argsort(score)[: cfg.azimuth_bases]
        base_T = [Ts[b] for b in bases]
        base_loss = list(losses[bases])
        if cfg.upright_sweep and plane is not None:
            n = plane[:3]
            flip_about_centre = C @ make_T(Rotation.from_euler("x", np.pi).as_matrix()) @ Ci
            for b in bases:
                T0 = Ts[b] @ flip_about_centre if up is not None and Ts[b][:3, 2] @ n < 0 else Ts[b]
                base_T.append(snap_up_axis(T0, centre, n, 180.0))
            base_loss += list(losses[bases])
        swept = np.stack([T0 @ C @ Rz @ Ci for T0 in base_T for Rz in turns + [np.eye(4)]])
        Ts2, fits2, score2 = refine(swept)
        Ts, fits, score = np.concatenate([Ts, Ts2]), np.concatenate([fits, fits2]), np.concatenate([score, score2])
        losses = np.concatenate([losses, np.repeat(base_loss, len(turns) + 1)])
    if not np.isfinite(score).any():  # nothing upright: the least tilted pose, stood upright below
        score = -Ts[:, :3, 2] @ up
    best = int(np.argmin(score))
    T_best = Ts[best]
    if plane is not None and not cfg.score_at_rest:  # with score_at_rest every pose rests already
        T_best = rest_on_plane(T_best, ref, plane, cfg.snap_deg)
    return TransferResult(T_best, float(losses[best]), Ts, losses, result.iters,
                          result.seconds + time.perf_counter() - t0, float(fits[best]))


def rest_on_plane(T: np.ndarray, ref_points: np.ndarray, plane: np.ndarray, max_deg: float) -> np.ndarray:
    """``snap_up_axis`` onto the plane's normal; if it snapped, then moved along the normal so that
    the placed ``ref_points`` touch the plane from above."""
    n = plane[:3] / np.linalg.norm(plane[:3])
    S = snap_up_axis(T, ref_points.mean(axis=0), n, max_deg)
    if abs(abs(S[:3, 2] @ n) - 1.0) > 1e-9:
        return S
    low = float(np.min((ref_points @ S[:3, :3].T + S[:3, 3]) @ n + plane[3] / np.linalg.norm(plane[:3])))
    S = S.copy()
    S[:3, 3] -= low * n
    return S


def snap_up_axis(T: np.ndarray, centre: np.ndarray, normal: np.ndarray, max_deg: float) -> np.ndarray:
    """``T`` turned about the placed ``centre`` (reference frame) by the smallest rotation that puts
    its z axis on ``normal`` (or on ``-normal``, whichever is nearer), if that is within ``max_deg``."""
    n = normal / np.linalg.norm(normal)
    z = T[:3, 2]
    target = n if z @ n >= 0 else -n
    ang = np.degrees(np.arccos(np.clip(z @ target, -1.0, 1.0)))
    if ang > max_deg or ang < 1e-9:
        return T
    axis = np.cross(z, target)
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(ang)).as_matrix()
    c = T[:3, :3] @ centre + T[:3, 3]
    return make_T(R, c - R @ c) @ T


@dataclass(frozen=True)
class RelationalResult:
    """``T_move``: world transform to apply to the test source object so that it stands in the
    demonstrated relation to the test target; ``keypoint`` (demo, world); the two transfers."""

    T_move: np.ndarray
    keypoint: np.ndarray
    target_transfer: TransferResult
    source_transfer: TransferResult


def closest_region_keypoint(source_points: np.ndarray, target_points: np.ndarray, k: int = 10) -> np.ndarray:
    """Centre of the region where two clouds are closest: mean of the midpoints of the ``k``
    closest source-target point pairs."""
    from scipy.spatial import cKDTree

    d, j = cKDTree(target_points).query(source_points)
    order = np.argsort(d)[:k]
    return 0.5 * (source_points[order] + target_points[j[order]]).mean(axis=0)


def relational_transfer(source_field: MimoField, target_field: MimoField,
                        demo_source_points: np.ndarray, demo_target_points: np.ndarray,
                        test_source_points: np.ndarray, test_target_points: np.ndarray,
                        n_queries: int = 100, sigma: float = 0.025, n_starts: int = 10,
                        iters: int = 60, seed: int = 0) -> RelationalResult:
    """R-NDF relational transfer: a keypoint frame at the demo's closest region is transferred to
    the test target, then to the test source; ``T_move = T_kp_target @ inv(T_kp_source)``."""
    if len(demo_source_points) < 16 or len(demo_target_points) < 16:
        raise VilError("relational transfer needs source and target clouds of at least 16 points")
    kp = closest_region_keypoint(np.asarray(demo_source_points), np.asarray(demo_target_points))
    X = gaussian_queries(sigma, n_queries, seed)
    T_kp = make_T(np.eye(3), kp)
    on_target = transfer_pose(target_field, demo_target_points, T_kp, X, test_target_points,
                              n_starts=n_starts, iters=iters, seed=seed)
    on_source = transfer_pose(source_field, demo_source_points, T_kp, X, test_source_points,
                              n_starts=n_starts, iters=iters, seed=seed + 1)
    T_move = on_target.T @ invert_T(on_source.T)
    return RelationalResult(T_move, kp, on_target, on_source)
