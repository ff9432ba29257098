"""Geometric queries on one watertight object mesh (Open3D RaycastingScene): all ray crossings,
signed distance, and a dense surface sample for containment tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh


@dataclass(frozen=True, eq=False)
class RayHits:
    """Crossings of rays with the surface, sorted by distance per ray: ray ``i``'s hits are
    ``t[splits[i]:splits[i+1]]`` with face ids ``face`` and outward face normals ``normal``."""

    splits: np.ndarray
    t: np.ndarray
    face: np.ndarray
    normal: np.ndarray


class MeshQuery:
    """Ray casting and distance queries on a mesh in its own frame (float32 inside Open3D)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        self.mesh = mesh
        self.face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=1)
        self._scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
        )

    def all_hits(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Every crossing of each ray (origin, unit direction) with the surface, nearest first."""
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        r = self._scene.list_intersections(o3d.core.Tensor(rays), nthreads=1)
        splits = r["ray_splits"].numpy().astype(np.int64)
        t = r["t_hit"].numpy().astype(np.float64)
        face = r["primitive_ids"].numpy().astype(np.int64)
        ray_ids = r["ray_ids"].numpy().astype(np.int64)
        order = np.lexsort((t, ray_ids))
        t, face = t[order], face[order]
        return RayHits(splits=splits, t=t, face=face, normal=self.face_normals[face])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of ``(..., 3)`` points (negative inside)."""
        pts = np.asarray(points, dtype=np.float32)
        shape = pts.shape[:-1]
        sd = self._scene.compute_signed_distance(o3d.core.Tensor(pts.reshape(-1, 3)), nthreads=1)
        return sd.numpy().astype(np.float64).reshape(shape)
