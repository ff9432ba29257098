"""Multi-resolution iso-surface extraction (MISE, Mescheder et al. 2019) + marching cubes.

Evaluate occupancy on a coarse lattice, then repeatedly double the resolution: values are
interpolated trilinearly everywhere and evaluated exactly only inside cells whose corners
straddle the threshold. The dense grid is padded with "outside" so marching cubes closes every
surface; the result is a watertight mesh in world coordinates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from vil_app.errors import VilError

if TYPE_CHECKING:
    from vil_app.mimo.field import MiseConfig


def _upsample(v: np.ndarray) -> np.ndarray:
    """(n+1)^3 lattice -> (2n+1)^3 by linear interpolation along each axis."""
    for ax in range(3):
        v = np.moveaxis(v, ax, 0)
        out = np.empty((2 * v.shape[0] - 1,) + v.shape[1:], v.dtype)
        out[0::2] = v
        out[1::2] = 0.5 * (v[:-1] + v[1:])
        v = np.moveaxis(out, 0, ax)
    return v


def _active_cells(v: np.ndarray, thr: float) -> np.ndarray:
    corners = [v[a : v.shape[0] - 1 + a, b : v.shape[1] - 1 + b, c : v.shape[2] - 1 + c]
               for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    mn = np.minimum.reduce(corners)
    mx = np.maximum.reduce(corners)
    return (mn < thr) & (mx >= thr)


def mise_grid(occ_fn: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, size: float,
              res0: int, steps: int, thr: float) -> np.ndarray:
    """Occupancy on the ``(res0 * 2^steps + 1)^3`` lattice of the cube [lo, lo + size]."""
    n = res0
    idx = np.stack(np.meshgrid(*(np.arange(n + 1),) * 3, indexing="ij"), -1).reshape(-1, 3)
    v = occ_fn(lo + idx * (size / n)).reshape((n + 1,) * 3).astype(np.float32)
    for _ in range(steps):
        active = _active_cells(v, thr)
        v = _upsample(v)
        n *= 2
        cells = np.argwhere(active)
        if len(cells) == 0:
            continue
        offs = np.stack(np.meshgrid(*(np.arange(3),) * 3, indexing="ij"), -1).reshape(-1, 3)
        pts = np.unique((2 * cells[:, None, :] + offs[None]).reshape(-1, 3), axis=0)
        v[pts[:, 0], pts[:, 1], pts[:, 2]] = occ_fn(lo + pts * (size / n))
    return v


def extract_mesh(occ_fn: Callable[[np.ndarray], np.ndarray], centre: np.ndarray, half_size: float,
                 cfg: "MiseConfig") -> trimesh.Trimesh:
    """Watertight mesh of {occ >= threshold} inside the cube centre +- half_size."""
    lo = np.asarray(centre, dtype=np.float64) - half_size
    size = 2.0 * half_size
    v = mise_grid(occ_fn, lo, size, cfg.resolution_0, cfg.upsampling_steps, cfg.threshold)
    if v.max() < cfg.threshold:
        raise VilError("MIMO reconstruction found no occupied space; is the cloud of the model's category?")
    n = v.shape[0] - 1
    vp = np.pad(v, 1, constant_values=0.0)
    verts, faces, _, _ = marching_cubes(vp, level=cfg.threshold)
    verts = (verts - 1.0) * (size / n) + lo
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        vols = np.array([abs(p.volume) for p in parts])
        mesh = trimesh.util.concatenate([p for p, vol in zip(parts, vols) if vol >= 0.05 * vols.max()])
    if mesh.volume < 0:
        mesh.invert()
    return mesh
