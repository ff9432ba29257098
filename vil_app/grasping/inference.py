"""Inference on a novel object seen from one view (paper: "Inference"): grasps sampled from the
skill's GMM in the canonical frame are transferred to the observed object with MIMO, scored by
the grasp evaluator and refined where the score is below xi; the placement target comes from
the R-NDF-style reference descriptors.

Transfer is done in two steps so that every grasp costs one batched optimisation instead of a
full multi-start search each: (1) the canonical object's frame is transferred to the observed
object (multi-start pose transfer with object-centred queries, each start then refined by ICP
onto the completed and the observed cloud, the best fit kept), which gives every GMM grasp an
initial pose; (2) optionally (``grasp_iters`` > 0) all grasps are refined together by matching
their own hand-query pose descriptors (one start each, one batched forward per iteration)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from vil_app.geometry.se3 import apply_T, invert_T, make_T
from vil_app.grasping.discriminate import descriptor_distances
from vil_app.mimo.field import Latent, MimoField
from vil_app.mimo.transfer import (
    RegistrationConfig,
    TransferResult,
    ViewEvidence,
    optimise_pose,
    register_starts,
    transfer_pose,
)


@dataclass(frozen=True)
class TransferConfig:
    object_queries: int = 150
    object_starts: int = 10
    object_iters: int = 50  # the ICP registration refines the starts (measured: 10 s -> 1.9 s per object)
    grasp_iters: int = 40
    """Per-grasp descriptor refinement after the object frame (0: the grasps ride on the frame)."""
    placement_iters: int = 100
    """Descriptor refinement of the placement keypoint frames (0: the demonstrated relation of
    the two object frames is used as it is)."""
    lr: float = 0.01
    noise: float = 0.0025
    seed: int = 0
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    keypoint_box_scaling: bool = True
    """Place the keypoints on the observed objects by their position in the objects' bounding
    boxes (registered frames), not at the canonical offset: a taller bottle's mouth is higher,
    a wider bowl's rim farther out (:func:`box_scaled_point`)."""


@dataclass(frozen=True)
class TransferredGrasps:
    """``T_world_hand`` (N, 4, 4) on the observed object, their descriptor losses, and the
    canonical object's transferred frame ``T_world_canon``."""

    T_world_hand: np.ndarray
    losses: np.ndarray
    T_world_canon: np.ndarray
    object_transfer: TransferResult


def transfer_object_frame(
    field: MimoField,
    canonical_cloud: np.ndarray,
    observed_cloud: np.ndarray,
    cfg: TransferConfig = TransferConfig(),
    evidence: ViewEvidence | None = None,
) -> TransferResult:
    """``T_world_canon``: the canonical object's frame placed on the observed (completed) cloud,
    by matching the descriptors of points of the canonical cloud, each start then registered
    (ICP) onto the completed cloud plus the view's evidence (partial points, camera, support
    plane) when enabled (``mimo.transfer.register_starts``)."""
    rng = np.random.default_rng(cfg.seed)
    X = canonical_cloud[rng.choice(len(canonical_cloud), min(cfg.object_queries, len(canonical_cloud)), replace=False)]
    res = transfer_pose(
        field, canonical_cloud, np.eye(4), X, observed_cloud,
        n_starts=cfg.object_starts, iters=cfg.object_iters, seed=cfg.seed, lr=2 * cfg.lr, noise=cfg.noise,
    )
    if not cfg.registration.enabled:
        return res
    reg = register_starts(res, canonical_cloud, observed_cloud, evidence, cfg.registration)
    ref = field.pose_descriptor(field.encode(canonical_cloud), np.eye(4)[None], X)[0]
    loss = descriptor_distances(field, field.encode(observed_cloud), ref, reg.T[None], X)[0]
    return dataclasses.replace(reg, loss=float(loss))


def refine_by_descriptors(
    field: MimoField,
    ref_latent: Latent,
    T_ref: np.ndarray,
    X: np.ndarray,
    target_latent: Latent,
    T_init: np.ndarray,
    iters: int,
    lr: float,
    noise: float,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Each ``T_ref[i]`` (pose on the reference latent) is matched on the target latent starting
    from ``T_init[i]``; returns the poses and their final L1 descriptor losses."""
    with torch.no_grad():
        ref = field.pose_descriptor_t(ref_latent, torch.as_tensor(T_ref, dtype=torch.float32),
                                      torch.as_tensor(X, dtype=torch.float32))
    with torch.enable_grad():
        return optimise_pose(field, target_latent, ref, X, T_init, iters=iters, lr=lr, noise=noise, seed=seed)


def transfer_grasps(
    field: MimoField,
    canonical_cloud: np.ndarray,
    T_canon_hand: np.ndarray,
    hand_queries: np.ndarray,
    observed_cloud: np.ndarray,
    cfg: TransferConfig = TransferConfig(),
    evidence: ViewEvidence | None = None,
) -> TransferredGrasps:
    """GMM grasps (canonical frame) -> poses on the observed object (``observed_cloud``: the
    completed cloud; ``evidence``: the view it was completed from)."""
    obj = transfer_object_frame(field, canonical_cloud, observed_cloud, cfg, evidence)
    T_init = obj.T[None] @ T_canon_hand
    lat_c = field.encode(canonical_cloud)
    lat_o = field.encode(observed_cloud)
    if cfg.grasp_iters <= 0:
        ref = field.pose_descriptor(lat_c, T_canon_hand, hand_queries)
        losses = np.abs(field.pose_descriptor(lat_o, T_init, hand_queries) - ref).sum(-1).mean(-1)
        return TransferredGrasps(T_init, losses, obj.T, obj)
    T, losses = refine_by_descriptors(
        field, lat_c, T_canon_hand, hand_queries, lat_o, T_init, cfg.grasp_iters, cfg.lr, cfg.noise, cfg.seed
    )
    return TransferredGrasps(T, losses, obj.T, obj)


@dataclass(frozen=True)
class PlacementPlan:
    """``T_move``: the world motion that brings the grasped source from where it stands now to
    its goal relative to the target; the keypoint frames found on both objects."""

    T_move: np.ndarray
    T_world_kp_target: np.ndarray
    T_world_kp_source: np.ndarray
    losses: tuple[float, float]


def plan_placement(
    source_field: MimoField,
    target_field: MimoField,
    placement,  # vil_app.pipeline.skill.PlacementReference (kept untyped: pipeline sits above grasping)
    source_cloud: np.ndarray,
    target_cloud: np.ndarray,
    T_world_canon_source: np.ndarray,
    T_world_canon_target: np.ndarray,
    cfg: TransferConfig = TransferConfig(),
) -> PlacementPlan:
    """R-NDF relational transfer with the skill's reference descriptors: the keypoint frame is
    found on the observed target and on the observed source (each by descriptor matching,
    started from the canonical frames' transfer; with ``placement_iters`` = 0 the started frames
    are kept, i.e. the demonstrated relation of the two object frames);
    ``T_move = T_kp_target @ inv(T_kp_source)``."""
    X = np.asarray(placement.query_points, dtype=np.float64)
    out = []
    for fld, cloud, desc, T_canon, canon_cloud, T_kp in (
        (target_field, target_cloud, placement.target_descriptors, T_world_canon_target, placement.target_cloud,
         placement.T_target_keypoint),
        (source_field, source_cloud, placement.source_descriptors, T_world_canon_source, placement.source_cloud,
         placement.T_source_keypoint),
    ):
        T_init = T_canon @ T_kp
        if cfg.keypoint_box_scaling:
            local = apply_T(invert_T(T_canon), np.asarray(cloud, dtype=np.float64))
            T_init = T_canon @ make_T(T_kp[:3, :3], box_scaled_point(T_kp[:3, 3], np.asarray(canon_cloud), local))
        lat = fld.encode(cloud)
        if cfg.placement_iters <= 0:
            out.append((T_init, float(descriptor_distances(fld, lat, desc, T_init[None], X)[0])))
            continue
        d = torch.as_tensor(np.asarray(desc), dtype=torch.float32)
        with torch.enable_grad():
            T, loss = optimise_pose(fld, lat, d, X, T_init[None], iters=cfg.placement_iters, lr=cfg.lr,
                                    noise=cfg.noise, seed=cfg.seed)
        out.append((T[0], float(loss[0])))
    (T_kt, lt), (T_ks, ls) = out
    return PlacementPlan(T_kt @ invert_T(T_ks), T_kt, T_ks, (lt, ls))


def box_scaled_point(p: np.ndarray, reference: np.ndarray, observed: np.ndarray,
                     percentiles: tuple[float, float] = (2.0, 98.0), scale_limits: tuple[float, float] = (0.5, 2.0)
                     ) -> np.ndarray:
    """The point of ``observed`` (M, 3) at the place ``p`` has in ``reference`` (N, 3), both in
    one object frame: per axis, the same fraction of the robust bounding box (``percentiles``),
    with the per-axis scale kept within ``scale_limits``. A category-level correspondence for
    instances that differ mostly in size and proportions."""
    lo_r, hi_r = np.percentile(reference, percentiles, axis=0)
    lo_o, hi_o = np.percentile(observed, percentiles, axis=0)
    scale = np.clip((hi_o - lo_o) / np.maximum(hi_r - lo_r, 1e-6), *scale_limits)
    centre_r, centre_o = 0.5 * (lo_r + hi_r), 0.5 * (lo_o + hi_o)
    return centre_o + (np.asarray(p, dtype=np.float64) - centre_r) * scale


def symmetric_yaws(points: np.ndarray, T_world_frame: np.ndarray, yaws_deg: Sequence[float],
                   tolerance: float = 1.5, seed: int = 0) -> list[float]:
    """The yaws (deg) about the frame's z axis under which the object's surface ``points`` (world)
    map onto themselves: rotating a bowl about its axis leaves a placement relation to it as
    valid as the one found, so an unreachable goal may be turned. Judged by the mean
    nearest-neighbour distance of one half of the points, rotated, to the other half, against
    that distance unrotated (the sampling spacing) times ``tolerance``."""
    from scipy.spatial import cKDTree

    from vil_app.geometry.se3 import rotvec_to_matrix

    pts = np.asarray(points, dtype=np.float64)
    idx = np.random.default_rng(seed).permutation(len(pts))
    a, b = pts[idx[::2]], pts[idx[1::2]]
    tree = cKDTree(b)
    base = float(tree.query(a)[0].mean())
    c, axis = T_world_frame[:3, 3], T_world_frame[:3, 2]
    out = []
    for yaw in yaws_deg:
        R = rotvec_to_matrix(np.radians(yaw) * axis)
        if float(tree.query((a - c) @ R.T + c)[0].mean()) <= tolerance * base:
            out.append(float(yaw))
    return out


def turn_about_axis(T_world_frame: np.ndarray, yaw_deg: float) -> np.ndarray:
    """The world transform turning by ``yaw_deg`` about the frame's z axis through its origin."""
    from vil_app.geometry.se3 import rotvec_to_matrix

    c, axis = T_world_frame[:3, 3], T_world_frame[:3, 2]
    T = make_T(rotvec_to_matrix(np.radians(yaw_deg) * axis))
    T[:3, 3] = c - T[:3, :3] @ c
    return T
