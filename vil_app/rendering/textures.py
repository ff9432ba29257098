"""Procedural surface textures for the ray-cast renderer.

A texture maps hit points in its object's frame ``(N, 3)`` (metres) to linear RGB colours
``(N, 3)`` in ``[0, 1]``. Textures are deterministic (no random state at render time).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Texture(Protocol):
    def colors(self, points_obj: np.ndarray) -> np.ndarray:
        """Colours in ``[0, 1]`` of ``(N, 3)`` points given in the object frame."""
        ...


def _rgb01(c: tuple[int, int, int] | np.ndarray) -> np.ndarray:
    return np.asarray(c, dtype=np.float32) / 255.0


@dataclass(frozen=True)
class CheckerTexture:
    """A checkerboard in the object's x-y plane (side ``square_m``), constant along z."""

    square_m: float = 0.05
    color_a: tuple[int, int, int] = (200, 200, 200)
    color_b: tuple[int, int, int] = (90, 90, 90)

    def colors(self, points_obj: np.ndarray) -> np.ndarray:
        ij = np.floor(points_obj[:, :2] / self.square_m).astype(np.int64)
        odd = ((ij[:, 0] + ij[:, 1]) & 1).astype(bool)
        return np.where(odd[:, None], _rgb01(self.color_b), _rgb01(self.color_a))


@dataclass(frozen=True)
class WoodTexture:
    """Wood grain for a table top, in the object's x-y plane: plank seams along x, rings around
    an axis parallel to x bent by a few fixed sinusoids, a fine grain. The pattern is baked once
    into a periodic raster (``tile_m`` square centred on the origin, at ``resolution_m``), so a
    lookup costs one gather."""

    light: tuple[int, int, int] = (196, 152, 104)
    dark: tuple[int, int, int] = (140, 96, 58)
    ring_spacing_m: float = 0.025
    plank_width_m: float = 0.15
    seam_width_m: float = 0.0025
    phase: float = 0.0
    tile_m: float = 2.0
    resolution_m: float = 0.002

    def analytic(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The wood colour in ``[0, 1]`` at plane coordinates ``x``, ``y`` (same shape) -> (..., 3)."""
        x = np.asarray(x, dtype=np.float32)
        y = np.asarray(y, dtype=np.float32)
        plank = np.floor(y / self.plank_width_m)
        # Each plank gets its own ring centre so neighbouring planks do not line up.
        offset = np.sin(plank * 12.9898 + self.phase) * 0.6
        wobble = 0.010 * np.sin(x * 9.0 + plank * 1.7) + 0.004 * np.sin(x * 31.0 + 0.5 * plank)
        r = np.abs(y - (plank + 0.5) * self.plank_width_m + offset * self.plank_width_m + wobble)
        rings = (0.5 + 0.5 * np.sin(2.0 * np.pi * r / self.ring_spacing_m)) ** 3
        fine = 0.5 + 0.5 * np.sin(x * 70.0 + 40.0 * wobble + 3.0 * np.sin(y * 23.0))
        t = np.clip(0.8 * rings + 0.2 * fine, 0.0, 1.0)[..., None]
        col = (1.0 - t) * _rgb01(self.light) + t * _rgb01(self.dark)
        seam = (y - plank * self.plank_width_m < self.seam_width_m)[..., None]
        return np.where(seam, col * 0.55, col).astype(np.float32)

    def colors(self, points_obj: np.ndarray) -> np.ndarray:
        raster = _baked_wood(self)
        n = raster.shape[0]
        # The raster covers [-tile/2, tile/2)^2 (the wrap seam lies outside a table centred on
        # the origin); the shift by whole tiles makes truncation equal floor (within +-100 tiles).
        inv = np.float32(1.0 / self.resolution_m)
        shift = np.float32(100 * n + n // 2)
        ix = (points_obj[:, 0] * inv + shift).astype(np.int32)
        iy = (points_obj[:, 1] * inv + shift).astype(np.int32)
        ix %= n
        iy %= n
        iy *= n
        iy += ix
        return raster.reshape(-1, 3).take(iy, axis=0)


@functools.lru_cache(maxsize=8)
def _baked_wood(tex: WoodTexture) -> np.ndarray:
    n = round(tex.tile_m / tex.resolution_m)
    c = (np.arange(n, dtype=np.float32) + 0.5 - n // 2) * np.float32(tex.resolution_m)
    x, y = np.meshgrid(c, c, indexing="xy")
    return np.ascontiguousarray(tex.analytic(x, y))


@dataclass(frozen=True)
class StripeTexture:
    """Stripes along the object's z axis (e.g. a label band on a bottle): ``color_b`` between
    ``z_min`` and ``z_max``, ``color_a`` elsewhere."""

    z_min: float
    z_max: float
    color_a: tuple[int, int, int] = (40, 110, 60)
    color_b: tuple[int, int, int] = (230, 230, 220)

    def colors(self, points_obj: np.ndarray) -> np.ndarray:
        z = points_obj[:, 2]
        band = ((z >= self.z_min) & (z <= self.z_max))[:, None]
        return np.where(band, _rgb01(self.color_b), _rgb01(self.color_a))
