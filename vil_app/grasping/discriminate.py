"""From task-agnostic candidates to task-relevant ones (paper: MIMO-based grasp framework (a)).

(i) **Discrimination**: every candidate ``T_c`` on the canonical object gets the L1 distance of
its pose descriptor phi(T_c, X | P_canonical) to the demo grasp's phi(T_demo, X | P_demo), with
the query points ``X`` fixed in the hand frame (the hand keypoints P^k of hand.yaml, optionally
plus points filling the hand's closing region); the ``top_k`` nearest are kept.
(ii) **Direct transfer**: the demo grasp is transferred to the canonical cloud by MIMO pose
optimisation (``mimo.transfer.transfer_pose``) and joined by ``n_perturb`` small seeded
perturbations of it; transferred poses that make the open hand penetrate the canonical object
are backed off along the approach axis (as in retargeting).
(iii) **Registered transfer** (optional): the demo grasp carried by the canonical frame
registered on the demo object (``grasping.inference.transfer_object_frame``), with as many
perturbations; it does not depend on the descriptors resolving the object's azimuth.
The fused set keeps where every grasp came from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.grasping.collision import HandCollisionChecker
from vil_app.grasping.hand_model import HandGeometry

QueryKind = Literal["keypoints", "keypoints+closing"]
PROVENANCE = ("discriminated", "transferred", "registered", "perturbed")


@dataclass(frozen=True)
class DiscriminateConfig:
    top_k: int = 30  # discriminated candidates kept
    n_perturb: int = 12  # perturbations of the transferred grasp
    perturb_translation: float = 0.006  # m, std of each axis
    perturb_rotation_deg: float = 6.0  # std of the rotation angle about a random axis
    query: QueryKind = "keypoints"  # measured better than keypoints+closing on the bundled mug demos
    n_closing_queries: int = 100  # extra query points uniform in the closing region
    n_starts: int = 10  # random starts of the transfer optimisation
    iters: int = 120
    batch: int = 64  # candidates per descriptor forward pass
    max_backoff: float = 0.04  # m, for transferred / perturbed grasps
    backoff_step: float = 0.001


@dataclass(frozen=True, eq=False)
class FusedGrasps:
    """``poses`` (N, 4, 4) ``T_obj_hand`` on the canonical object; ``distance`` (N,) L1 pose
    descriptor distance to the demo grasp (lower = more similar); ``provenance`` (N,) one of
    ``discriminated``/``transferred``/``registered``/``perturbed``; ``candidate_index`` (N,) index into the
    candidate set (-1 for transferred/perturbed). ``candidate_distance`` (M,) is the distance of
    every candidate (for colouring them by similarity); ``T_transferred`` the raw transfer
    result and ``transfer_loss`` its loss; ``query_points`` (Q, 3) the hand-frame queries."""

    poses: np.ndarray
    distance: np.ndarray
    provenance: np.ndarray
    candidate_index: np.ndarray
    candidate_distance: np.ndarray
    T_transferred: np.ndarray
    transfer_loss: float
    query_points: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def similarity(self) -> np.ndarray:
        """exp(-distance / median candidate distance): 1 = identical descriptor."""
        scale = float(np.median(self.candidate_distance)) or 1.0
        return np.exp(-self.distance / scale)


def hand_query_points(hand: HandGeometry, kind: QueryKind = "keypoints+closing", n_closing: int = 100,
                      seed: int = 0) -> np.ndarray:
    """The fixed query points X (hand frame): the keypoints P^k, plus ``n_closing`` seeded points
    uniform in the closing region for ``keypoints+closing``."""
    X = hand.keypoints.copy()
    if kind == "keypoints":
        return X
    if kind != "keypoints+closing":
        raise VilError(f"unknown query kind {kind!r}; use keypoints or keypoints+closing")
    b = hand.closing_region
    u = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_closing, 3)) * b.half_extents
    return np.concatenate([X, u @ b.T_hand_box[:3, :3].T + b.T_hand_box[:3, 3]])


def descriptor_distances(mimo, latent, ref_descriptor: np.ndarray, poses: np.ndarray,  # type: ignore[no-untyped-def]
                         X: np.ndarray, batch: int = 64) -> np.ndarray:
    """(N,) mean over queries of the L1 distance between phi(T_n, X | latent) and the reference
    (Q, D) descriptor, the same measure the transfer optimisation minimises."""
    ref = np.asarray(ref_descriptor, dtype=np.float64)
    out = np.empty(poses.shape[0])
    for s in range(0, poses.shape[0], batch):
        d = mimo.pose_descriptor(latent, poses[s : s + batch], X)
        out[s : s + batch] = np.abs(d - ref[None]).sum(-1).mean(-1)
    return out


def perturb(T: np.ndarray, n: int, rng: np.random.Generator, trans_std: float, rot_std_deg: float) -> np.ndarray:
    """``n`` copies of ``T`` moved by N(0, trans_std^2) per axis and rotated (in the hand frame,
    about the palm centre) by N(0, rot_std^2) about a random axis."""
    out = np.empty((n, 4, 4))
    for i in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = np.radians(rng.normal(0.0, rot_std_deg))
        out[i] = T @ make_T(rotvec_to_matrix(axis * ang), rng.normal(0.0, trans_std, 3))
    return out


def back_off(T: np.ndarray, checker: HandCollisionChecker, step: float, max_backoff: float,
             allowance: np.ndarray | float = 0.0) -> np.ndarray:
    """Each pose moved back along its -z by the smallest multiple of ``step`` (<= max) that frees
    the open hand (up to ``allowance``, see ``HandCollisionChecker.collides``); poses that stay
    in collision are returned at the largest back-off."""
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    allow = np.broadcast_to(np.asarray(allowance, dtype=np.float64), T.shape[:1])
    n = int(np.floor(max_backoff / step + 1e-9)) + 1
    out = T.copy()
    todo = np.arange(T.shape[0])
    for k in range(n):
        if todo.size == 0:
            break
        Tk = T[todo].copy()
        Tk[:, :3, 3] -= k * step * Tk[:, :3, 2]
        free = ~checker.collides(Tk, allow[todo])
        out[todo] = Tk
        todo = todo[~free]
    return out


def discriminate_and_transfer(
    mimo,  # type: ignore[no-untyped-def]
    demo_points: np.ndarray,
    T_demo_hand: np.ndarray,
    canonical_points: np.ndarray,
    candidates: np.ndarray,
    hand: HandGeometry,
    checker: HandCollisionChecker,
    cfg: DiscriminateConfig = DiscriminateConfig(),
    seed: int = 0,
    T_registered: np.ndarray | None = None,
) -> FusedGrasps:
    """Fuse (i) the ``top_k`` candidates most similar to the demo grasp and (ii) the demo grasp
    transferred to the canonical object plus perturbations.

    ``demo_points``: the demo source cloud (complete, e.g. MIMO-reconstructed) in some frame;
    ``T_demo_hand``: the (retargeted, robot) demo grasp in that frame; ``canonical_points``: a
    cloud of the canonical object in its own frame; ``candidates``: (M, 4, 4) ``T_obj_hand`` on
    it; ``checker``: the open-hand collision checker of the canonical mesh; ``T_registered``:
    the demo grasp already carried onto the canonical object by a registered object frame."""
    from vil_app.mimo.transfer import transfer_pose

    candidates = np.asarray(candidates, dtype=np.float64).reshape(-1, 4, 4)
    if candidates.shape[0] == 0:
        raise VilError("no grasp candidates to discriminate", stage="discriminate")
    rng = np.random.default_rng(seed)
    X = hand_query_points(hand, cfg.query, cfg.n_closing_queries, seed=int(rng.integers(2**31)))
    lat_demo = mimo.encode(np.asarray(demo_points, dtype=np.float64))
    lat_can = mimo.encode(np.asarray(canonical_points, dtype=np.float64))
    ref = mimo.pose_descriptor(lat_demo, np.asarray(T_demo_hand, dtype=np.float64)[None], X)[0]
    cand_dist = descriptor_distances(mimo, lat_can, ref, candidates, X, cfg.batch)
    top = np.argsort(cand_dist, kind="stable")[: cfg.top_k]

    with torch.enable_grad():
        tr = transfer_pose(mimo, demo_points, np.asarray(T_demo_hand, dtype=np.float64), X, canonical_points,
                           n_starts=cfg.n_starts, iters=cfg.iters, seed=int(rng.integers(2**31)))
    extra = [tr.T[None], perturb(tr.T, cfg.n_perturb, rng, cfg.perturb_translation, cfg.perturb_rotation_deg)]
    prov_extra = ["transferred"] + ["perturbed"] * cfg.n_perturb
    if T_registered is not None:
        T_r = np.asarray(T_registered, dtype=np.float64)
        extra += [T_r[None], perturb(T_r, cfg.n_perturb, rng, cfg.perturb_translation, cfg.perturb_rotation_deg)]
        prov_extra += ["registered"] + ["perturbed"] * cfg.n_perturb
    extra = back_off(np.concatenate(extra), checker, cfg.backoff_step, cfg.max_backoff)
    extra_dist = descriptor_distances(mimo, lat_can, ref, extra, X, cfg.batch)

    poses = np.concatenate([candidates[top], extra])
    prov = np.array(["discriminated"] * len(top) + prov_extra)
    idx = np.concatenate([top, -np.ones(len(extra), dtype=np.int64)])
    return FusedGrasps(
        poses=poses,
        distance=np.concatenate([cand_dist[top], extra_dist]),
        provenance=prov,
        candidate_index=idx,
        candidate_distance=cand_dist,
        T_transferred=tr.T,
        transfer_loss=float(tr.loss),
        query_points=X,
        counts={"candidates": int(candidates.shape[0]), "discriminated": len(top),
                "transferred": 1, "registered": int(T_registered is not None),
                "perturbed": int(cfg.n_perturb) * (2 if T_registered is not None else 1)},
    )


def most_demo_like(distance: np.ndarray, ratio: float | None, min_keep: int = 1) -> np.ndarray:
    """Indices (most similar first) of the grasps whose descriptor ``distance`` to the demo grasp
    is at most ``ratio`` times the smallest one, and at least the ``min_keep`` most similar;
    ``ratio`` None keeps all. The ratio is scale-free, so one value serves every category's field.

    Why: a task-agnostic candidate set has few grasps on the demonstrated part (4 of 200 on a
    mug's handle), and a fixed ``top_k`` then fills up with other parts; those that also pass the
    task's trials (rim or body grasps pour too) made 87 % of a pour_mug GMM's draws miss the
    handle the human held."""
    d = np.asarray(distance, dtype=np.float64)
    order = np.argsort(d, kind="stable")
    if ratio is None or len(d) == 0:
        return order
    keep = d[order] <= ratio * max(float(d[order[0]]), 0.0)
    keep[: max(1, min_keep)] = True
    return order[keep]
