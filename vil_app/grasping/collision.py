"""Open-hand vs. object collision tests, fast enough for thousands of candidate poses.

The hand's collision boxes (from hand.yaml) are filled with inscribed spheres (radius = the
box's smallest half extent, at most 1 cm: a thicker box gets several layers; centres on a grid
spaced 0.75 radius apart, so a box face is reproduced to about 0.15 radius and its edges are
rounded with the radius: 7.5 mm for the two palm layers, 9 mm for the fingers of the ARMAR-DE
hand); the object is a signed-distance grid precomputed once from the
exact mesh distance (Open3D) and read by trilinear interpolation. A sphere collides when the
object's signed distance at its centre is below its radius minus ``tolerance``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.ndimage import map_coordinates

from vil_app.geometry.se3 import invert_T
from vil_app.grasping.hand_model import HandBox, HandGeometry, box_contains
from vil_app.grasping.mesh_query import MeshQuery


@dataclass(frozen=True)
class CollisionConfig:
    sdf_spacing: float = 0.002  # signed-distance grid spacing (m)
    tolerance: float = 0.001  # allowed overlap of a hand sphere with the object (m)
    sphere_spacing: float = 0.75  # sphere centre spacing as a fraction of the sphere radius
    max_sphere_radius: float = 0.01  # thicker boxes get several layers of spheres (m)
    n_object_points: int = 4000  # object surface samples for the closing-region test


def box_spheres(box: HandBox, spacing_ratio: float, max_radius: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Inscribed spheres filling ``box``: centres (S, 3) in the hand frame, radii (S,).

    The box is cut into equal slabs along its thinnest axis so that no sphere is larger than
    ``max_radius`` (a thick palm gets two layers, rounding its edges less); in each slab the
    sphere centres lie on a grid spaced ``spacing_ratio`` radii apart."""
    h = box.half_extents
    a = int(np.argmin(h))
    n_slabs = max(1, int(np.ceil(h[a] / max_radius - 1e-9)))
    r = float(h[a]) / n_slabs
    step = max(r * spacing_ratio, 1e-4)
    axes = []
    for i in range(3):
        if i == a:
            axes.append(-h[a] + r * (2 * np.arange(n_slabs) + 1))
            continue
        span = h[i] - r
        n = max(1, int(np.ceil(2 * span / step)) + 1) if span > 1e-9 else 1
        axes.append(np.linspace(-span, span, n) if n > 1 else np.zeros(1))
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    centres = g @ box.T_hand_box[:3, :3].T + box.T_hand_box[:3, 3]
    return centres, np.full(centres.shape[0], r)


def _transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, M, 3): ``points`` (M, 3) under each of the transforms ``T`` (N, 4, 4) (BLAS matmul)."""
    return np.matmul(points, np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3]


def hand_spheres(hand: HandGeometry, cfg: CollisionConfig = CollisionConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The open hand's collision spheres: centres (S, 3) in the hand frame, radii (S,), box index (S,)."""
    cs, rs = zip(*(box_spheres(b, cfg.sphere_spacing, cfg.max_sphere_radius) for b in hand.collision_boxes))
    return np.concatenate(cs), np.concatenate(rs), np.concatenate([np.full(len(c), i) for i, c in enumerate(cs)])


def plane_clearance(T_hand: np.ndarray, centres: np.ndarray, radii: np.ndarray, normal: np.ndarray, offset: float,
                    pregrasp_distance: float = 0.0) -> np.ndarray:
    """(N,) least height of the hand's spheres above the plane ``normal . p + offset = 0`` (in the
    poses' frame), at each pose and at its pre-grasp pose ``pregrasp_distance`` back along -z."""
    T = np.asarray(T_hand, dtype=np.float64).reshape(-1, 4, 4)
    out = np.full(T.shape[0], np.inf)
    for d in {0.0, float(pregrasp_distance)}:
        Td = T.copy()
        Td[:, :3, 3] -= d * Td[:, :3, 2]
        h = _transform_points(Td, centres) @ normal + offset - radii[None, :]
        out = np.minimum(out, h.min(axis=1))
    return out


class SdfGrid:
    """Signed distance of a mesh sampled on a padded regular grid (negative inside); points
    outside the grid read as ``pad`` (at least that far from the surface)."""

    def __init__(self, mesh: trimesh.Trimesh, spacing: float, pad: float, query: MeshQuery | None = None) -> None:
        q = query if query is not None else MeshQuery(mesh)
        lo = mesh.bounds[0] - pad
        hi = mesh.bounds[1] + pad
        self.shape = tuple(int(np.ceil((hi[i] - lo[i]) / spacing)) + 1 for i in range(3))
        self.origin = lo
        self.spacing = spacing
        self.pad = pad
        axes = [lo[i] + spacing * np.arange(self.shape[i]) for i in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        self.values = q.signed_distance(pts.reshape(-1, 3)).reshape(self.shape)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Interpolated signed distance of ``(..., 3)`` points."""
        shape = points.shape[:-1]
        idx = ((points.reshape(-1, 3) - self.origin) / self.spacing).T
        out = map_coordinates(self.values, idx, order=1, mode="constant", cval=self.pad)
        return out.reshape(shape)


class HandCollisionChecker:
    """The open hand (hand.yaml boxes, as spheres) against one object mesh in its frame."""

    def __init__(self, mesh: trimesh.Trimesh, hand: HandGeometry, cfg: CollisionConfig = CollisionConfig(),
                 seed: int = 0, query: MeshQuery | None = None) -> None:
        self.hand = hand
        self.cfg = cfg
        self.centres, self.radii, self.box_of_sphere = hand_spheres(hand, cfg)
        self.sdf = SdfGrid(mesh, cfg.sdf_spacing, pad=float(self.radii.max()) + 0.01, query=query)
        pts, _ = trimesh.sample.sample_surface_even(mesh, cfg.n_object_points, seed=seed)
        self.object_points = np.asarray(pts, dtype=np.float64)

    def penetration(self, T_obj_hand: np.ndarray) -> np.ndarray:
        """(N,) deepest penetration (m, >= 0) of any hand sphere into the object at each pose."""
        T = np.asarray(T_obj_hand, dtype=np.float64).reshape(-1, 4, 4)
        c = _transform_points(T, self.centres)
        depth = self.radii[None, :] - self.sdf(c)
        return np.maximum(depth.max(axis=1), 0.0)

    def penetration_per_box(self, T_obj_hand: np.ndarray) -> np.ndarray:
        """(N, B) deepest penetration per hand box (order of ``hand.collision_boxes``)."""
        T = np.asarray(T_obj_hand, dtype=np.float64).reshape(-1, 4, 4)
        c = _transform_points(T, self.centres)
        depth = self.radii[None, :] - self.sdf(c)
        out = np.zeros((T.shape[0], len(self.hand.collision_boxes)))
        for b in range(out.shape[1]):
            out[:, b] = np.maximum(depth[:, self.box_of_sphere == b].max(axis=1), 0.0)
        return out

    def collides(self, T_obj_hand: np.ndarray, allowance: np.ndarray | float = 0.0) -> np.ndarray:
        """(N,) bool: the open hand overlaps the object by more than the tolerance plus
        ``allowance`` (m, per pose or one for all)."""
        return self.penetration(T_obj_hand) > self.cfg.tolerance + np.asarray(allowance, dtype=np.float64)

    def approach_collides(self, T_obj_hand: np.ndarray, pregrasp_distance: float, steps: int = 0,
                          allowance: np.ndarray | float = 0.0) -> np.ndarray:
        """(N,) bool: collision (beyond ``allowance``, see :meth:`collides`) at the grasp pose or
        on the straight approach from the pre-grasp pose ``pregrasp_distance`` back along the
        hand's -z, checked at ``steps`` + 1 poses (at least one per smallest sphere radius
        travelled, so no wall thicker than half a radius slips between two checks)."""
        T = np.asarray(T_obj_hand, dtype=np.float64)
        allow = np.broadcast_to(np.asarray(allowance, dtype=np.float64), T.shape[:1])
        n = max(int(steps), int(np.ceil(pregrasp_distance / float(self.radii.min()))), 1)
        hit = np.zeros(T.shape[0], dtype=bool)
        for f in np.linspace(0.0, 1.0, n + 1):
            live = np.nonzero(~hit)[0]
            if live.size == 0:
                break
            Tf = T[live].copy()
            Tf[:, :3, 3] -= f * pregrasp_distance * Tf[:, :3, 2]
            hit[live] = self.collides(Tf, allow[live])
        return hit

    def closing_counts(self, T_obj_hand: np.ndarray, batch: int = 64) -> np.ndarray:
        """(N,) number of object surface points inside the hand's closing region."""
        T_all = np.asarray(T_obj_hand, dtype=np.float64)
        out = np.zeros(T_all.shape[0], dtype=np.int64)
        for s in range(0, T_all.shape[0], batch):
            T = T_all[s : s + batch]
            local = _transform_points(invert_T(T), self.object_points)
            out[s : s + batch] = box_contains(self.hand.closing_region, local).sum(axis=1)
        return out
