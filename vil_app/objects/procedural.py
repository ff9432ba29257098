"""Shared machinery of the procedural categories: parameter ranges, split seeding, meshing.

A category declares its shape parameters as :class:`ParamSpec` ranges. ``train`` and ``test``
draw every parameter uniformly from the same training range ``[lo, hi]``; they differ only by
their seeds (derived from a hash of category, split and index, so the two splits never share a
seed). ``ood`` draws each parameter with probability 1/2 (and at least one per instance) from
the bands just outside the training range, ``[ood_lo, lo)`` and ``(hi, ood_hi]``, the rest from
inside. ``canonical()`` is the instance at the middle of every range.

Shapes are built with manifold3d (2D profiles revolved or extruded, booleans), which
guarantees a closed, oriented 2-manifold result; every builder checks the result is one body.
"""

from __future__ import annotations

import abc

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import manifold3d as m3d
import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.objects.base import SPLITS, ObjectInstance

NONE_LABEL = "none"
NONE_DISTANCE = 0.02
"""Points farther than this (metres) from the surface get the part label ``"none"``."""


@dataclass(frozen=True)
class ParamSpec:
    """Training range ``[lo, hi]`` and the out-of-distribution bands around it.

    ``ood_lo == lo`` (or ``ood_hi == hi``) means there is no OOD band on that side (used where
    going further would make the shape invalid)."""

    lo: float
    hi: float
    ood_lo: float
    ood_hi: float
    doc: str = ""

    def __post_init__(self) -> None:
        if not (self.ood_lo <= self.lo < self.hi <= self.ood_hi):
            raise ValueError(f"bad ParamSpec ranges {self}")

    @property
    def mean(self) -> float:
        return 0.5 * (self.lo + self.hi)

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi

    def sample_in(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))

    def sample_out(self, rng: np.random.Generator) -> float:
        """A value from the OOD bands (strictly outside ``[lo, hi]``)."""
        w_lo, w_hi = self.lo - self.ood_lo, self.ood_hi - self.hi
        if w_lo + w_hi <= 0:
            raise ValueError("parameter has no OOD band")
        eps = 1e-3 * (self.hi - self.lo)
        if rng.uniform(0.0, w_lo + w_hi) < w_lo:
            return float(rng.uniform(self.ood_lo, self.lo - eps))
        return float(rng.uniform(self.hi + eps, self.ood_hi))

    @property
    def has_ood(self) -> bool:
        return self.ood_lo < self.lo or self.ood_hi > self.hi


def instance_seed(category: str, split: str, index: int) -> int:
    """The seed of instance ``index`` of ``split``: a hash, so splits never share seeds."""
    digest = hashlib.sha256(f"vil_app.objects/{category}/{split}/{int(index)}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def revolve_profile(profile_rz: np.ndarray, segments: int) -> m3d.Manifold:
    """Revolve a closed (r, z) polygon (r >= 0) around +z."""
    pts = np.asarray(profile_rz, dtype=np.float64)
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    if area < 0:
        pts = pts[::-1]
    cs = m3d.CrossSection([pts.tolist()], m3d.FillRule.Positive)
    return m3d.Manifold.revolve(cs, circular_segments=segments)


def trimesh_to_manifold(mesh: trimesh.Trimesh) -> m3d.Manifold:
    verts = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    man = m3d.Manifold(m3d.Mesh(vert_properties=verts, tri_verts=faces))
    if man.status() != m3d.Error.NoError:
        raise ValueError(f"mesh is not a manifold: {man.status()}")
    return man


def manifold_to_trimesh(man: m3d.Manifold) -> trimesh.Trimesh:
    out = man.to_mesh()
    verts = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(out.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(verts, faces, process=False)


def sweep_tube(path: np.ndarray, normals: np.ndarray, binormals: np.ndarray, r_n: np.ndarray | float,
               r_b: np.ndarray | float, ring: int = 12) -> trimesh.Trimesh:
    """A closed tube with elliptical cross-section (semi-axes ``r_n`` along ``normals``, ``r_b``
    along ``binormals``, scalars or one per path point) swept along ``path`` (K, 3), capped at
    both ends."""
    k = len(path)
    phi = np.linspace(0.0, 2.0 * np.pi, ring, endpoint=False)
    r_n = np.broadcast_to(np.asarray(r_n, dtype=np.float64), (k,))[:, None, None]
    r_b = np.broadcast_to(np.asarray(r_b, dtype=np.float64), (k,))[:, None, None]
    ring_pts = (path[:, None, :] + r_n * np.cos(phi)[None, :, None] * normals[:, None, :]
                + r_b * np.sin(phi)[None, :, None] * binormals[:, None, :])
    verts = np.concatenate([ring_pts.reshape(-1, 3), path[[0, -1]]], axis=0)
    idx = np.arange(k * ring).reshape(k, ring)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    side = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    c0, c1 = k * ring, k * ring + 1
    cap0 = np.stack([np.full(ring, c0), np.roll(idx[0], -1), idx[0]], -1)
    cap1 = np.stack([np.full(ring, c1), idx[-1], np.roll(idx[-1], -1)], -1)
    mesh = trimesh.Trimesh(verts, np.concatenate([side, cap0, cap1]), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def polyline_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (N, D) to a polyline (K, D)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.einsum("nkd,kd->nk", points[:, None, :] - a[None], ab) / np.maximum(np.sum(ab * ab, -1), 1e-18)
    t = np.clip(t, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=-1), axis=1)


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact unsigned distance from each point to the mesh surface (Open3D BVH)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    q = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    return scene.compute_distance(q).numpy().astype(np.float64)


class ProceduralCategory(abc.ABC):
    """Base of the procedural categories: seeded sampling, splits, parameter-driven building.

    A subclass sets ``name``, ``PARAMS``, ``PART_NAMES`` and implements ``build_shape`` (params ->
    mesh and keypoints in the canonical frame) and ``label_regions`` (params, points near the
    surface -> part names).
    """

    name: ClassVar[str]
    PARAMS: ClassVar[dict[str, ParamSpec]]
    PART_NAMES: ClassVar[tuple[str, ...]]
    KEYPOINT_NAMES: ClassVar[tuple[str, ...]]

    # -- sampling ---------------------------------------------------------------------------
    def sample_params(self, split: str, index: int) -> tuple[dict[str, float], int]:
        """Shape parameters and seed of instance ``index`` of ``split``."""
        if split not in SPLITS:
            raise VilError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
        if index < 0:
            raise VilError(f"instance index must be >= 0, got {index}")
        seed = instance_seed(self.name, split, index)
        rng = np.random.default_rng(seed)
        names = list(self.PARAMS)
        if split == "ood":
            oodable = [n for n in names if self.PARAMS[n].has_ood]
            out = {n for n in oodable if rng.random() < 0.5}
            if not out:
                out = {oodable[int(rng.integers(len(oodable)))]}
        else:
            out = set()
        params = {}
        for n in names:
            spec = self.PARAMS[n]
            params[n] = spec.sample_out(rng) if n in out else spec.sample_in(rng)
        return params, seed

    def sample(self, split: str, index: int) -> ObjectInstance:
        params, seed = self.sample_params(split, index)
        return self.from_params(params, name=f"{self.name}_{split}_{index:04d}", split=split, seed=seed)

    def canonical(self) -> ObjectInstance:
        return self.from_params({}, name=f"{self.name}_canonical", split="canonical", seed=0)

    def mean_params(self) -> dict[str, float]:
        return {n: s.mean for n, s in self.PARAMS.items()}

    def from_params(self, params: Mapping[str, float] | None = None, *, name: str | None = None,
                    split: str = "custom", seed: int = 0) -> ObjectInstance:
        """An instance with the given parameters (missing ones take the range mean).

        Values outside the OOD bands are accepted if the shape can still be built."""
        full = self.mean_params()
        for k, v in (params or {}).items():
            if k not in full:
                raise VilError(f"unknown {self.name} parameter {k!r}; known: {', '.join(full)}")
            full[k] = float(v)
        mesh, keypoints = self.build_shape(full)
        if mesh.body_count != 1 or not mesh.is_watertight:
            raise VilError(f"{self.name} parameters {full} give an invalid shape "
                           f"({mesh.body_count} bodies, watertight={mesh.is_watertight}); "
                           "choose values nearer the ranges in PARAMS")
        return ObjectInstance(
            category=self.name, name=name or f"{self.name}_custom", mesh=mesh,
            keypoints={k: np.asarray(v, dtype=np.float64) for k, v in keypoints.items()},
            principal_axis=np.array([0.0, 0.0, 1.0]), params=full, split=split, seed=int(seed),
            part_names=self.PART_NAMES,
        )

    # -- parts ------------------------------------------------------------------------------
    def part_labels(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        """Part name of each (N, 3) canonical-frame point; ``"none"`` beyond 2 cm of the surface."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        labels = np.full(len(pts), NONE_LABEL, dtype=object)
        if len(pts) == 0:
            return labels.astype(str)
        near = surface_distance(instance.mesh, pts) <= NONE_DISTANCE
        if np.any(near):
            if instance.params:
                labels[near] = self.label_regions(instance.params, pts[near])
            else:
                labels[near] = self.label_regions_geometric(instance, pts[near])
        return labels.astype(str)

    # -- each category implements these ----------------------------------------------------------
    @abc.abstractmethod
    def build_shape(self, p: dict[str, float]) -> tuple[trimesh.Trimesh, dict[str, np.ndarray]]:
        """The watertight mesh and the semantic keypoints for parameters ``p``."""

    @abc.abstractmethod
    def label_regions(self, p: Mapping[str, float], points: np.ndarray) -> np.ndarray:
        """Part names of surface points of the instance with parameters ``p``."""

    @abc.abstractmethod
    def label_regions_geometric(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        """Part labels for an instance without generator parameters (an imported mesh), from its
        geometry alone."""
