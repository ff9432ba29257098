"""Task-agnostic antipodal grasp candidates for the robot hand on an object mesh.

Eppner et al. 2019 ("A billion ways to grasp") style, with the hand read from ``hand.yaml``:

1. sample surface points ``p1`` (area-uniform) with outward normals ``n1``;
2. closing direction ``d`` = ``-n1`` tilted by an angle ~ U(0, 30 deg) about a random axis;
3. cast the ray ``p1 + s d`` through the mesh; every point where it *leaves* the object is a
   candidate opposite contact ``p2`` (so a mug wall gives a rim pinch and the far side of the
   body gives a body grasp); keep it if the width ``|p2 - p1|`` fits the hand's aperture and the
   ray lies inside the friction cone of ``p2``'s normal;
4. align the hand's closing axis with ``d`` (thumb side chosen at random), roll the approach
   axis about it ~ U(0, 360 deg), put the grasp centre at the contacts' midpoint; the grasp
   centre for the width comes from hand.yaml (a fingertip grasp) and is moved towards the palm
   by a random depth ~ U(0, 1) of the way (1 = a power grasp against the palm);
5. discard a grasp if the open hand's collision boxes hit the object at the grasp pose or along
   the straight approach from the pre-grasp pose, or if the closing region holds no object;
6. from all survivors pick a spread-out subset: width bins (a factor 1.5 apart) share the
   candidates equally, and inside a bin farthest-point sampling over grasp centre and approach
   direction picks them, so small parts (a mug handle, a bottle neck) are represented and not
   drowned by the large body (``select_diverse``).

Scores are the antipodal quality ``(cos a1 + cos a2) / 2`` of the two contact angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import perpendicular_basis
from vil_app.grasping.collision import CollisionConfig, HandCollisionChecker, plane_clearance
from vil_app.grasping.hand_model import HandGeometry
from vil_app.grasping.mesh_query import MeshQuery


@dataclass(frozen=True)
class AntipodalConfig:
    """Sampler settings (defaults give a few hundred candidates on a mug in a few seconds)."""

    n_candidates: int = 300  # grasps returned after the diversity selection
    n_surface_points: int = 1000  # surface points per sampling round
    rolls_per_pair: int = 4  # approach rolls tried per contact pair
    max_rounds: int = 12  # rounds of sampling until enough valid grasps exist
    pool_factor: int = 4  # sample until n_candidates * pool_factor valid grasps (or rounds end)
    max_normal_angle_deg: float = 30.0  # closing ray vs. inward normal at the first contact
    friction_cone_deg: float = 30.0  # closing ray vs. outward normal at the second contact
    width_margin: float = 0.004  # the width must be below aperture - margin
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    pregrasp_distance: float = 0.08  # the approach starts this far back along -z (m), as the sim trial
    approach_steps: int = 0  # poses checked along the approach (0: one per sphere radius travelled)
    min_closing_points: int = 3  # object surface points needed inside the closing region
    min_depth: float = 0.008  # grasp centre this far in front of the palm at the deepest (m)
    max_approach_z: float = 1.0  # largest object-frame z of the approach axis (< 1 drops grasps from below)
    support_clearance: float | None = None
    """With a value: the object stands on its z = 0 plane, and the open hand must stay this far (m)
    above it at the grasp and the pre-grasp pose."""
    orientation_weight: float = 0.05  # metres per unit of approach-direction change in the FPS
    width_bin_ratio: float = 1.5  # width bins (a factor apart) that share the candidates equally


@dataclass(frozen=True, eq=False)
class GraspCandidates:
    """``poses`` (N, 4, 4) ``T_obj_hand``; ``scores`` (N,) antipodal quality in [0, 1];
    ``contacts`` (N, 2, 3) the two contact points (thumb side first); ``widths`` (N,);
    ``n_valid`` how many grasps survived all checks before the diversity selection; ``n_tried``
    how many were tried; ``thumb_preshape`` the thumb preshape they were checked with (run the
    grasp trials with the same ``preshape_thumb``)."""

    poses: np.ndarray
    scores: np.ndarray
    contacts: np.ndarray
    widths: np.ndarray
    n_valid: int
    n_tried: int
    thumb_preshape: float = 0.0

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def centres(self) -> np.ndarray:
        """Contact midpoints (N, 3) = the grasp centres in the object frame."""
        return self.contacts.mean(axis=1)


def _tilted(v: np.ndarray, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    """Rotate each unit row of ``v`` by an angle ~ U(0, max_angle) towards a random direction."""
    e1, e2 = perpendicular_basis(v)
    ang = rng.uniform(0.0, max_angle, v.shape[0])
    phi = rng.uniform(0.0, 2.0 * np.pi, v.shape[0])
    side = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    out = np.cos(ang)[:, None] * v + np.sin(ang)[:, None] * side
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def hand_rotations(closing: np.ndarray, approach: np.ndarray, hand: HandGeometry) -> np.ndarray:
    """Rotations ``R_obj_hand`` (N, 3, 3) mapping the hand's closing axis to ``closing`` and its
    approach axis (+z) to ``approach`` (rows, unit, mutually orthogonal)."""
    a_h = hand.closing_axis
    z_h = np.array([0.0, 0.0, 1.0])
    H = np.stack([a_h, z_h, np.cross(a_h, z_h)], axis=1)  # hand basis, columns
    O = np.stack([closing, approach, np.cross(closing, approach)], axis=2)  # (N, 3, 3)
    return O @ H.T


def grasp_centres(hand: HandGeometry, width: np.ndarray, depth: np.ndarray, min_depth: float) -> np.ndarray:
    """(N, 3) grasp centres in the hand frame: the fingertip grasp centre of hand.yaml for each
    width, moved along -z towards the palm by ``depth`` in [0, 1] (0: where hand.yaml puts
    it, 1: ``min_depth`` in front of the palm surface, a power grasp)."""
    c = hand.grasp_centre(width)
    c[:, 2] = (1.0 - depth) * c[:, 2] + depth * np.minimum(min_depth, c[:, 2])
    return c


def grasp_poses(
    contacts_a: np.ndarray,
    contacts_b: np.ndarray,
    approach: np.ndarray,
    hand: HandGeometry,
    depth: np.ndarray | None = None,
    min_depth: float = 0.008,
) -> np.ndarray:
    """``T_obj_hand`` (N, 4, 4) closing from ``contacts_a`` (thumb side) towards ``contacts_b``
    along the hand's closing axis, approaching along ``approach``, with the hand's grasp centre
    for this width and depth (``grasp_centres``) at the contacts' midpoint."""
    diff = contacts_b - contacts_a
    width = np.linalg.norm(diff, axis=1)
    d = diff / width[:, None]
    R = hand_rotations(d, approach, hand)
    mid = 0.5 * (contacts_a + contacts_b)
    depth = np.zeros(width.shape[0]) if depth is None else depth
    T = np.zeros((d.shape[0], 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = mid - np.einsum("nij,nj->ni", R, grasp_centres(hand, width, depth, min_depth))
    T[:, 3, 3] = 1.0
    return T


def _farthest_point_order(features: np.ndarray, first: int, n: int) -> np.ndarray:
    """Indices of ``n`` rows chosen by farthest-point sampling starting at ``first``."""
    n = min(n, features.shape[0])
    chosen = [first]
    d = np.linalg.norm(features - features[first], axis=1)
    for _ in range(1, n):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(features - features[i], axis=1))
    return np.array(chosen, dtype=np.int64)


def _water_fill(counts: np.ndarray, n: int) -> np.ndarray:
    """Share ``n`` slots equally among bins, no bin getting more than it holds."""
    quota = np.zeros_like(counts)
    left = min(int(n), int(counts.sum()))
    while left > 0:
        open_bins = np.nonzero(quota < counts)[0]
        share = max(left // open_bins.size, 1)
        for b in open_bins:
            give = min(share, int(counts[b] - quota[b]), left)
            quota[b] += give
            left -= give
            if left == 0:
                break
    return quota


def select_diverse(
    features: np.ndarray, widths: np.ndarray, scores: np.ndarray, n: int, width_bin_ratio: float
) -> np.ndarray:
    """Indices of at most ``n`` grasps: the pool is split into geometric width bins (edges a
    factor ``width_bin_ratio`` apart) which share the slots equally (a thin handle, a neck and
    a wide body each get their share however small their surface area), and inside a bin the
    grasps are picked by farthest-point sampling over ``features`` from the best-scored one."""
    lw = np.log(widths) / np.log(width_bin_ratio)
    bins = np.floor(lw - lw.min()).astype(np.int64)
    labels = np.unique(bins)
    counts = np.array([int(np.sum(bins == b)) for b in labels])
    quota = _water_fill(counts, n)
    out = []
    for b, q in zip(labels, quota):
        if q == 0:
            continue
        idx = np.nonzero(bins == b)[0]
        first = int(np.argmax(scores[idx]))
        out.append(idx[_farthest_point_order(features[idx], first, int(q))])
    # Interleave the bins so that any prefix of the list is spread out as well.
    rank = np.concatenate([np.arange(len(o)) / len(o) for o in out])
    merged = np.concatenate(out)
    return merged[np.argsort(rank, kind="stable")]


def _contact_pairs(
    query: MeshQuery, mesh: trimesh.Trimesh, hand: HandGeometry, cfg: AntipodalConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One round: (p1 (M,3), p2 (M,3), score (M,)) antipodal contact pairs that fit the hand."""
    pts, faces = trimesh.sample.sample_surface(mesh, cfg.n_surface_points, seed=int(rng.integers(2**31)))
    n1 = query.face_normals[faces]
    d = _tilted(-n1, np.radians(cfg.max_normal_angle_deg), rng)
    eps = 1e-5
    hits = query.all_hits(pts + eps * d, d)
    max_w = hand.aperture - cfg.width_margin
    cos_fc = np.cos(np.radians(cfg.friction_cone_deg))
    cos1 = np.sum(d * -n1, axis=1)
    p1s, p2s, sc = [], [], []
    for i in range(pts.shape[0]):
        a, b = hits.splits[i], hits.splits[i + 1]
        for j in range(a, b):
            w = hits.t[j] + eps
            if w > max_w:
                break
            c2 = float(np.dot(d[i], hits.normal[j]))
            if c2 <= 0.0 or w < hand.min_width:
                continue  # entering the object again, or too thin to hold
            if c2 >= cos_fc:
                p1s.append(pts[i])
                p2s.append(pts[i] + w * d[i])
                sc.append(0.5 * (cos1[i] + c2))
    if not p1s:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    return np.asarray(p1s), np.asarray(p2s), np.asarray(sc)


def sample_antipodal_grasps(
    mesh: trimesh.Trimesh, hand: HandGeometry, cfg: AntipodalConfig = AntipodalConfig(), seed: int = 0
) -> GraspCandidates:
    """Collision-free antipodal grasps ``T_obj_hand`` of ``hand`` on ``mesh`` (object frame),
    a spread-out subset of at most ``cfg.n_candidates``. Same mesh, hand, config, seed -> same
    candidates."""
    if not mesh.is_watertight:
        raise VilError("the antipodal sampler needs a watertight mesh; repair it first (load_object_mesh)")
    rng = np.random.default_rng(seed)
    query = MeshQuery(mesh)
    checker = HandCollisionChecker(mesh, hand, cfg.collision, seed=int(rng.integers(2**31)), query=query)
    target = cfg.n_candidates * cfg.pool_factor
    poses_l, scores_l, contacts_l = [], [], []
    n_valid = 0
    n_tried = 0
    for _ in range(cfg.max_rounds):
        p1, p2, score = _contact_pairs(query, mesh, hand, cfg, rng)
        if p1.shape[0] == 0:
            continue
        # Rolls about the closing axis and which contact the thumb side takes.
        reps = cfg.rolls_per_pair
        p1 = np.repeat(p1, reps, axis=0)
        p2 = np.repeat(p2, reps, axis=0)
        score = np.repeat(score, reps)
        swap = rng.random(p1.shape[0]) < 0.5
        a = np.where(swap[:, None], p2, p1)
        b = np.where(swap[:, None], p1, p2)
        d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
        e1, e2 = perpendicular_basis(d)
        psi = rng.uniform(0.0, 2.0 * np.pi, d.shape[0])
        approach = np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2
        depth = rng.uniform(0.0, 1.0, d.shape[0])
        keep = approach[:, 2] <= cfg.max_approach_z
        a, b, approach, score, depth = a[keep], b[keep], approach[keep], score[keep], depth[keep]
        T = grasp_poses(a, b, approach, hand, depth, cfg.min_depth)
        n_tried += T.shape[0]
        idx = np.nonzero(~checker.approach_collides(T, cfg.pregrasp_distance, cfg.approach_steps))[0]
        idx = idx[checker.closing_counts(T[idx]) >= cfg.min_closing_points]
        if cfg.support_clearance is not None:
            h = plane_clearance(T[idx], checker.centres, checker.radii, np.array([0.0, 0.0, 1.0]), 0.0,
                                cfg.pregrasp_distance)
            idx = idx[h > cfg.support_clearance]
        poses_l.append(T[idx])
        scores_l.append(score[idx])
        contacts_l.append(np.stack([a[idx], b[idx]], axis=1))
        n_valid += idx.size
        if n_valid >= target:
            break
    if n_valid == 0:
        raise VilError(
            "no collision-free antipodal grasp found on this object for the hand; is the object "
            "larger than the hand's aperture everywhere? (try more max_rounds)"
        )
    poses = np.concatenate(poses_l)
    scores = np.concatenate(scores_l)
    contacts = np.concatenate(contacts_l)
    centres = contacts.mean(axis=1)
    feats = np.concatenate([centres, cfg.orientation_weight * poses[:, :3, 2]], axis=1)
    widths = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    order = select_diverse(feats, widths, scores, cfg.n_candidates, cfg.width_bin_ratio)
    return GraspCandidates(
        poses=poses[order],
        scores=scores[order],
        contacts=contacts[order],
        widths=np.linalg.norm(contacts[order, 1] - contacts[order, 0], axis=1),
        n_valid=int(n_valid),
        n_tried=int(n_tried),
        thumb_preshape=hand.thumb_preshape,
    )
