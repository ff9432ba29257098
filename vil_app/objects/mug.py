"""Mug: a hollow, open-top body of revolution with a handle.

Canonical frame: +z up (the mug's axis), origin at the centre of the base (z = 0 is the table
plane), metres. **The handle points towards +x** (its centre line lies in the y = 0 plane).

Shape: an outer wall from the base radius to the rim radius (taper) with an optional belly, a
rounded rim, a floor, and a handle swept along a half super-ellipse (exponent 2 = round "C",
larger = squarer "D") between two attachment heights, with an elliptical cross-section.

Keypoints: ``handle_centre`` (middle of the handle's outer surface), ``rim_near_handle`` and
``rim_opposite_handle`` (top of the rim at +x / -x), ``base_centre`` (origin), plus
``inner_bottom`` (centre of the inner floor).
Parts: ``handle``, ``rim`` (top 12 mm), ``base`` (bottom 10 mm, outside and inside), ``body``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import trimesh

from vil_app.objects.base import CATEGORIES, ObjectInstance
from vil_app.objects.procedural import (
    ParamSpec,
    ProceduralCategory,
    manifold_to_trimesh,
    polyline_distance,
    revolve_profile,
    sweep_tube,
    trimesh_to_manifold,
)

SEGMENTS = 48
RIM_BAND = 0.012
BASE_BAND = 0.010


def _sgnpow(v: np.ndarray, e: float) -> np.ndarray:
    return np.sign(v) * np.abs(v) ** e


def _arc(cx: float, cz: float, r: float, a0: float, a1: float, n: int) -> list[tuple[float, float]]:
    a = np.linspace(a0, a1, n)
    return [(cx + r * np.cos(t), cz + r * np.sin(t)) for t in a]


@CATEGORIES.register("mug")
class MugCategory(ProceduralCategory):
    """Procedural mugs with varied body, wall, handle size, shape and height."""

    name: ClassVar[str] = "mug"
    PART_NAMES: ClassVar[tuple[str, ...]] = ("handle", "rim", "body", "base")
    KEYPOINT_NAMES: ClassVar[tuple[str, ...]] = (
        "handle_centre", "rim_opposite_handle", "rim_near_handle", "base_centre", "inner_bottom")
    PARAMS: ClassVar[dict[str, ParamSpec]] = {
        "radius": ParamSpec(0.036, 0.048, 0.030, 0.055, "outer rim radius (m)"),
        "height": ParamSpec(0.080, 0.115, 0.068, 0.130, "height to the rim top (m)"),
        "taper": ParamSpec(-0.04, 0.18, -0.08, 0.25, "1 - base radius / rim radius"),
        "belly": ParamSpec(-0.03, 0.06, -0.05, 0.09, "wall bulge at mid height / rim radius"),
        "wall": ParamSpec(0.0035, 0.0065, 0.0025, 0.0080, "wall thickness (m)"),
        "floor": ParamSpec(0.006, 0.011, 0.004, 0.013, "floor thickness (m)"),
        "handle_top": ParamSpec(0.72, 0.84, 0.66, 0.88, "upper attachment height / height"),
        "handle_span": ParamSpec(0.45, 0.62, 0.36, 0.68, "attachment distance / height"),
        "handle_reach": ParamSpec(0.022, 0.032, 0.018, 0.038, "handle centre line reach beyond the wall (m)"),
        "handle_shape": ParamSpec(2.0, 3.2, 2.0, 4.0, "super-ellipse exponent (2 round C, >2 squarer D)"),
        "handle_skew": ParamSpec(-0.25, 0.25, -0.40, 0.40, "reach change from bottom to top (+ = top further out)"),
        "handle_thickness": ParamSpec(0.0042, 0.0065, 0.0035, 0.0075, "handle half thickness in its plane (m)"),
        "handle_width": ParamSpec(1.0, 1.8, 0.85, 2.2, "handle half width (along y) / half thickness"),
    }

    # -- geometry -------------------------------------------------------------------------------
    @staticmethod
    def outer_radius(p: Mapping[str, float], z: np.ndarray | float) -> np.ndarray:
        """Outer wall radius at height ``z`` (ignoring the base and rim roundings)."""
        rt, h = p["radius"], p["height"]
        rb = rt * (1.0 - p["taper"])
        u = np.clip(np.asarray(z, dtype=np.float64) / h, 0.0, 1.0)
        return rb + (rt - rb) * u + p["belly"] * rt * np.sin(np.pi * u)

    def handle_path(self, p: Mapping[str, float]) -> tuple[np.ndarray, int]:
        """Handle centre line (K, 3) in the y = 0 plane from the upper attachment (inside the
        wall) out and down to the lower one; and the index of its outermost point."""
        h, t, r_n = p["height"], p["wall"], p["handle_thickness"]
        z_top = min(p["handle_top"] * h, h - r_n - 0.004)
        z_bot = max(z_top - p["handle_span"] * h, p["floor"] + r_n + 0.002)
        zc, b = 0.5 * (z_top + z_bot), 0.5 * (z_top - z_bot)
        theta = np.linspace(0.5 * np.pi, -0.5 * np.pi, 29)
        e = 2.0 / p["handle_shape"]
        zs, xs = _sgnpow(np.sin(theta), e), _sgnpow(np.cos(theta), e)
        z = zc + b * zs
        x = self.outer_radius(p, z) + p["handle_reach"] * xs * (1.0 + p["handle_skew"] * zs)
        x_in_top = self.outer_radius(p, z_top) - 0.6 * t
        x_in_bot = self.outer_radius(p, z_bot) - 0.6 * t
        xs_all = np.concatenate([[x_in_top], x, [x_in_bot]])
        zs_all = np.concatenate([[z_top], z, [z_bot]])
        path = np.stack([xs_all, np.zeros_like(xs_all), zs_all], axis=1)
        return path, 1 + 14

    def build_shape(self, p: dict[str, float]) -> tuple[trimesh.Trimesh, dict[str, np.ndarray]]:
        h, t, tf = p["height"], p["wall"], p["floor"]
        rb_round, fillet = 0.003, min(0.004, 0.5 * tf)
        r0 = float(self.outer_radius(p, 0.0))
        prof: list[tuple[float, float]] = [(0.0, 0.0)]
        prof += _arc(r0 - rb_round, rb_round, rb_round, -0.5 * np.pi, 0.0, 4)
        zw = np.linspace(rb_round + 0.004, h - 0.5 * t, 9)
        prof += [(float(self.outer_radius(p, z)), float(z)) for z in zw]
        r_rim = float(self.outer_radius(p, h)) - 0.5 * t
        prof += _arc(r_rim, h - 0.5 * t, 0.5 * t, 0.0, np.pi, 7)[1:-1]
        zi = np.linspace(h - 0.5 * t, tf + fillet + 0.002, 9)
        prof += [(float(self.outer_radius(p, z)) - t, float(z)) for z in zi]
        ri0 = float(self.outer_radius(p, tf + fillet)) - t
        prof += _arc(ri0 - fillet, tf + fillet, fillet, 0.0, -0.5 * np.pi, 4)
        prof.append((0.0, tf))
        body = revolve_profile(np.array(prof), SEGMENTS)

        path, i_mid = self.handle_path(p)
        tang = np.gradient(path, axis=0)
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        normals = np.stack([-tang[:, 2], np.zeros(len(path)), tang[:, 0]], axis=1)
        binormals = np.tile([0.0, 1.0, 0.0], (len(path), 1))
        r_n = p["handle_thickness"]
        # Where the centre line bends tighter than the tube, the tube's inner side would fold over
        # itself: thin the handle there (only squarish or short-span handles far out of the
        # training ranges bend that tightly).
        bend = _bend_radii(path[:, [0, 2]])
        bend = np.minimum(bend, np.minimum(np.roll(bend, 1), np.roll(bend, -1)))
        r_plane = np.minimum(r_n, 0.85 * bend)
        tube = sweep_tube(path, normals, binormals, r_plane, r_n * p["handle_width"], ring=12)
        mesh = manifold_to_trimesh(body + trimesh_to_manifold(tube))

        kp = {
            "handle_centre": path[i_mid] + r_plane[i_mid] * normals[i_mid],
            "rim_near_handle": np.array([r_rim, 0.0, h]),
            "rim_opposite_handle": np.array([-r_rim, 0.0, h]),
            "base_centre": np.zeros(3),
            "inner_bottom": np.array([0.0, 0.0, tf]),
        }
        return mesh, kp

    # -- parts ------------------------------------------------------------------------------------
    def label_regions(self, p: Mapping[str, float], points: np.ndarray) -> np.ndarray:
        path, _ = self.handle_path(p)
        rho = np.linalg.norm(points[:, :2], axis=1)
        r_max = p["handle_thickness"] * max(1.0, p["handle_width"])
        near_handle = polyline_distance(points, path) < r_max + 0.008
        handle = near_handle & (points[:, 0] > 0) & (rho > self.outer_radius(p, points[:, 2]) + 0.0005)
        return _label(points, handle, p["height"])

    def label_regions_geometric(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        # Body radius per height band: the median radius of area-uniform surface samples (the
        # walls hold far more area than the handle); the handle sticks out beyond it.
        v = np.asarray(instance.mesh.sample(4000, seed=0))
        height = float(instance.mesh.bounds[1, 2])
        rho_v = np.linalg.norm(v[:, :2], axis=1)
        edges = np.linspace(0.0, height, 11)
        band_r = np.array([np.median(rho_v[(v[:, 2] >= a) & (v[:, 2] <= b)]) if np.any(
            (v[:, 2] >= a) & (v[:, 2] <= b)) else np.max(rho_v) for a, b in itertools.pairwise(edges)])
        band = np.clip(np.searchsorted(edges, points[:, 2]) - 1, 0, len(band_r) - 1)
        rho = np.linalg.norm(points[:, :2], axis=1)
        handle = (rho > 1.15 * band_r[band] + 0.004) & (points[:, 0] > 0)
        return _label(points, handle, height)


def _bend_radii(pts: np.ndarray) -> np.ndarray:
    """Circumradius at every vertex of a 2D polyline (infinite at the two ends)."""
    a, b, c = pts[:-2], pts[1:-1], pts[2:]
    cross = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    lengths = np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1) * np.linalg.norm(c - a, axis=1)
    inner = lengths / np.maximum(2.0 * cross, 1e-15)
    return np.concatenate([[np.inf], inner, [np.inf]])


def _label(points: np.ndarray, handle: np.ndarray, height: float) -> np.ndarray:
    labels = np.full(len(points), "body", dtype=object)
    labels[points[:, 2] < BASE_BAND] = "base"
    labels[points[:, 2] > height - RIM_BAND] = "rim"
    labels[handle] = "handle"
    return labels
