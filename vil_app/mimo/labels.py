"""Feature labels of query points relative to a watertight mesh (REFERENCE.md 3).

For each query x: occupancy, signed distance (positive outside), the closest-point direction
v_d, CDD = <v_d, v_p>, and the real spherical-harmonic coefficients of the space coverage
function (SCF) sampled by rays cast from x. The ray grid lives in a local frame fixed by the
point and the object (pole = v_d, azimuth reference = v_p projected onto the plane normal to
v_d), so ESCF coefficients are a property of (point, object), invariant when both rotate.
The SCF power spectrum per degree (NIFT) is computed from the same coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d
import trimesh
from scipy.special import sph_harm_y


def sh_index(l: int, m: int) -> int:
    """Flat index of real SH (l, m), ordered l = 0.., m = -l..l."""
    return l * l + l + m


def real_sh(dirs: np.ndarray, lmax: int) -> np.ndarray:
    """Real orthonormal spherical harmonics ``(N, (lmax+1)^2)`` at unit directions ``(N, 3)``."""
    d = np.asarray(dirs, dtype=np.float64)
    theta = np.arccos(np.clip(d[:, 2], -1.0, 1.0))  # polar
    phi = np.arctan2(d[:, 1], d[:, 0])  # azimuth
    out = np.zeros((d.shape[0], (lmax + 1) ** 2))
    for l in range(lmax + 1):
        for m in range(0, l + 1):
            y = sph_harm_y(l, m, theta, phi)
            if m == 0:
                out[:, sh_index(l, 0)] = y.real
            else:
                s = np.sqrt(2.0) * (-1.0) ** m
                out[:, sh_index(l, m)] = s * y.real
                out[:, sh_index(l, -m)] = s * y.imag
    return out


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit directions (equal-area Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@lru_cache(maxsize=8)
def ray_grid(n_rays: int, lmax: int) -> tuple[np.ndarray, np.ndarray]:
    """Fixed local ray directions ``(G, 3)`` and the quadrature-weighted SH basis ``(G, K)``
    such that ``coeffs = f @ W`` projects a function sampled on the grid onto real SH."""
    u = fibonacci_sphere(n_rays)
    Y = real_sh(u, lmax)
    return u, Y * (4.0 * np.pi / n_rays)


def local_frames(v_d: np.ndarray, v_p: np.ndarray, v_s: np.ndarray) -> np.ndarray:
    """Rotations ``(M, 3, 3)`` with columns (e1, e2, e3): e3 = v_d, e1 = v_p projected onto the
    plane normal to v_d; where v_p is (nearly) parallel to v_d, the object's secondary axis v_s
    (perpendicular to v_p, rotating with the object) projected instead."""
    e3 = v_d / np.linalg.norm(v_d, axis=1, keepdims=True)
    vp = np.broadcast_to(np.asarray(v_p, dtype=np.float64), e3.shape)
    e1 = vp - np.sum(vp * e3, axis=1, keepdims=True) * e3
    n1 = np.linalg.norm(e1, axis=1)
    bad = n1 < 1e-3
    if np.any(bad):
        vs = np.broadcast_to(np.asarray(v_s, dtype=np.float64), e3.shape)[bad]
        e1[bad] = vs - np.sum(vs * e3[bad], axis=1, keepdims=True) * e3[bad]
        n1 = np.linalg.norm(e1, axis=1)
    e1 = e1 / n1[:, None]
    e2 = np.cross(e3, e1)
    return np.stack([e1, e2, e3], axis=2)


@dataclass(frozen=True)
class Labels:
    """Per-query labels (all arrays have leading dimension M)."""

    occupancy: np.ndarray  # (M,) 1 inside, 0 outside
    sdf: np.ndarray  # (M,) metres, positive outside
    v_d: np.ndarray  # (M, 3) unit direction to the closest surface point
    cdd: np.ndarray  # (M,) <v_d, v_p>
    sh: np.ndarray  # (M, (lmax+1)^2) SH coefficients of the SCF in the local frame

    def escf(self, lmax: int) -> np.ndarray:
        """ESCF label: all coefficients of degrees 0..lmax."""
        return self.sh[:, : (lmax + 1) ** 2]

    def scf_power(self, n_degrees: int) -> np.ndarray:
        """SCF power spectrum: sum of squared coefficients for degrees 0..n_degrees-1."""
        return power_spectrum(self.sh, n_degrees)


def power_spectrum(sh: np.ndarray, n_degrees: int) -> np.ndarray:
    """Rotation-invariant energy per degree of SH coefficient rows ``(M, K)``."""
    return np.stack([np.sum(sh[:, l * l : (l + 1) ** 2] ** 2, axis=1) for l in range(n_degrees)], axis=1)


class MeshLabeler:
    """Ray-casting labeller for one watertight mesh (Open3D RaycastingScene, single thread)."""

    def __init__(self, mesh: trimesh.Trimesh, principal_axis: np.ndarray = np.array([0.0, 0.0, 1.0]),
                 n_rays: int = 256, lmax: int = 4, nthreads: int = 1,
                 secondary_axis: np.ndarray | None = None) -> None:
        """``secondary_axis``: an object axis perpendicular to ``principal_axis`` (default: the
        canonical x axis made perpendicular), used where v_d is parallel to v_p."""
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
        tm = o3d.t.geometry.TriangleMesh()
        tm.vertex.positions = o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))
        tm.triangle.indices = o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.int32))
        self.scene.add_triangles(tm)
        vp = np.asarray(principal_axis, dtype=np.float64)
        self.v_p = vp / np.linalg.norm(vp)
        vs = np.array([1.0, 0.0, 0.0]) if secondary_axis is None else np.asarray(secondary_axis, dtype=np.float64)
        vs = vs - np.dot(vs, self.v_p) * self.v_p
        if np.linalg.norm(vs) < 1e-6:
            vs = np.cross(self.v_p, np.array([0.0, 1.0, 0.0]))
        self.v_s = vs / np.linalg.norm(vs)
        self.n_rays = n_rays
        self.lmax = lmax
        self.nthreads = nthreads

    def _cast(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
        return ans["t_hit"].numpy().astype(np.float64)

    def labels(self, queries: np.ndarray, chunk: int = 2048) -> Labels:
        q = np.asarray(queries, dtype=np.float64)
        parts = [self._labels_chunk(q[i : i + chunk]) for i in range(0, len(q), chunk)]
        return Labels(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                        ("occupancy", "sdf", "v_d", "cdd", "sh")))

    def _labels_chunk(self, q: np.ndarray) -> Labels:
        qt = o3d.core.Tensor(q.astype(np.float32))
        closest = self.scene.compute_closest_points(qt, nthreads=self.nthreads)["points"].numpy().astype(np.float64)
        occ = self.scene.compute_occupancy(qt, nthreads=self.nthreads, nsamples=3).numpy().astype(np.float64)
        diff = closest - q
        dist = np.linalg.norm(diff, axis=1)
        v_d = diff / np.maximum(dist, 1e-12)[:, None]
        on_surface = dist < 1e-9
        if np.any(on_surface):
            v_d[on_surface] = self.v_p  # degenerate; direction is undefined on the surface
        sdf = np.where(occ > 0.5, -dist, dist)
        cdd = v_d @ self.v_p
        sh = self.scf_coefficients(q, v_d, dist)
        return Labels(occ, sdf, v_d, cdd, sh)

    def scf_coefficients(self, q: np.ndarray, v_d: np.ndarray, d_min: np.ndarray) -> np.ndarray:
        """SH coefficients of f(u) = (d_min + d_mean) / (t(u) + d_mean) (misses -> 0) with the
        ray grid expressed in each query's local frame."""
        u, W = ray_grid(self.n_rays, self.lmax)
        R = local_frames(v_d, self.v_p, self.v_s)  # (M, 3, 3)
        dirs = np.einsum("mij,gj->mgi", R, u)  # (M, G, 3)
        M, G = dirs.shape[:2]
        t = self._cast(np.repeat(q, G, axis=0), dirs.reshape(-1, 3)).reshape(M, G)
        return scf_from_hits(t, d_min) @ W


def scf_from_hits(t: np.ndarray, d_min: np.ndarray) -> np.ndarray:
    """SCF values from hit distances ``(M, G)`` (inf = miss); d_mean = mean finite hit distance."""
    hit = np.isfinite(t)
    n_hit = np.maximum(hit.sum(axis=1), 1)
    d_mean = np.where(hit, t, 0.0).sum(axis=1) / n_hit
    d_mean = np.maximum(d_mean, 1e-6)[:, None]
    f = (d_min[:, None] + d_mean) / (np.where(hit, t, 0.0) + d_mean)
    return np.where(hit, f, 0.0)


def sample_queries(mesh: trimesh.Trimesh, n_surface: int, n_box: int, rng: np.random.Generator,
                   sigmas: tuple[float, float] = (0.003, 0.015), box_pad: float = 0.1) -> np.ndarray:
    """Queries near the surface (Gaussian offsets of surface samples, two scales) and uniform in
    the mesh bounding box padded by ``box_pad`` of its largest extent."""
    pts, _ = trimesh.sample.sample_surface(mesh, n_surface, seed=int(rng.integers(2**31)))
    sig = np.where(rng.random(n_surface) < 0.5, sigmas[0], sigmas[1])[:, None]
    near = pts + rng.normal(size=pts.shape) * sig
    lo, hi = mesh.bounds
    pad = box_pad * float(np.max(hi - lo))
    box = rng.uniform(lo - pad, hi + pad, size=(n_box, 3))
    return np.concatenate([near, box]).astype(np.float64)
