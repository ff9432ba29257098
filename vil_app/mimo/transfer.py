"""Pose transfer with MIMO pose descriptors (NDF / R-NDF optimisation, REFERENCE.md 5).

``transfer_pose``: given a reference pose ``T_ref`` (world frame of the reference cloud) and query
points ``X`` in the pose's own frame, find the pose on a target cloud whose descriptor
phi(T, X | P_target) matches phi(T_ref, X | P_ref) in L1. Many random starts (uniform rotations)
are optimised together in one batched forward pass with Adam; query noise decays over the
iterations; the start with the lowest final loss is kept.
``relational_transfer``: R-NDF style placement from the demo's last frame.
"""

from __future__ import annotations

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
    import time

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
