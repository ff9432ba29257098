"""Container: an open box or basket that things are placed in.

Canonical frame: +z up, origin at the centre of the base on the table plane, metres; the long
side of the footprint along x.

Shape: a rounded-rectangle footprint (``length`` x ``width_ratio * length`` at the rim, corner
radius ``corner`` x half the width), walls flaring outward by ``flare`` (the base is that much
shorter and narrower than the rim), ``wall`` and ``floor`` thickness. ``openness`` > 0 makes it a
basket: vertical slots through every wall covering that fraction of its straight length.

Sizes: at least 10 cm wide inside at the base in the training ranges, so that a mug or a bottle
fits in (6 cm at the narrowest OOD instance).

Keypoints: ``rim_px``, ``rim_nx``, ``rim_py``, ``rim_ny`` (rim top, middle of each edge),
``rim_corner_pp``, ``rim_corner_pn``, ``rim_corner_np``, ``rim_corner_nn`` (rim top at the corner
diagonals; p/n = +/- for x then y), ``floor_centre`` (top of the inside floor), ``base_centre``.
Parts: ``rim`` (top 12 mm), ``floor`` (the bottom, inside and out), ``wall``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import manifold3d as m3d
import numpy as np
import trimesh

from vil_app.objects.base import CATEGORIES, ObjectInstance
from vil_app.objects.procedural import ParamSpec, ProceduralCategory, manifold_to_trimesh

RIM_BAND = 0.012
SLOT_PITCH = 0.022
CORNER_SEGMENTS = 6


def rounded_rect(length: float, width: float, radius: float, n: int = CORNER_SEGMENTS) -> np.ndarray:
    """Counter-clockwise outline (4n, 2) of a rounded rectangle centred at the origin."""
    radius = min(radius, 0.5 * min(length, width) - 1e-5)
    cx, cy = 0.5 * length - radius, 0.5 * width - radius
    pts = []
    for k, (sx, sy) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)]):
        a = np.linspace(0.5 * np.pi * k, 0.5 * np.pi * (k + 1), n)
        pts.append(np.stack([sx * cx + radius * np.cos(a), sy * cy + radius * np.sin(a)], 1))
    return np.concatenate(pts)


def _prism(outline: np.ndarray, z0: float, height: float, scale_top: tuple[float, float]) -> m3d.Manifold:
    cs = m3d.CrossSection([outline.tolist()], m3d.FillRule.Positive)
    return m3d.Manifold.extrude(cs, height, scale_top=scale_top).translate((0.0, 0.0, z0))


@CATEGORIES.register("container")
class ContainerCategory(ProceduralCategory):
    """Procedural open boxes and baskets: footprint, height, walls, corners, flare, slots."""

    name: ClassVar[str] = "container"
    PART_NAMES: ClassVar[tuple[str, ...]] = ("rim", "wall", "floor")
    KEYPOINT_NAMES: ClassVar[tuple[str, ...]] = (
        "rim_px", "rim_nx", "rim_py", "rim_ny", "rim_corner_pp", "rim_corner_pn", "rim_corner_np",
        "rim_corner_nn", "floor_centre", "base_centre")
    PARAMS: ClassVar[dict[str, ParamSpec]] = {
        "length": ParamSpec(0.200, 0.320, 0.180, 0.360, "outer length at the rim, along x (m)"),
        "width_ratio": ParamSpec(0.65, 1.00, 0.58, 1.00, "rim width (y) / length"),
        "height": ParamSpec(0.060, 0.120, 0.045, 0.145, "height to the rim top (m)"),
        "wall": ParamSpec(0.0030, 0.0060, 0.0022, 0.0075, "wall thickness (m)"),
        "floor": ParamSpec(0.003, 0.006, 0.0025, 0.0075, "floor thickness (m)"),
        "corner": ParamSpec(0.08, 0.50, 0.04, 0.65, "corner radius / half the rim width"),
        "flare": ParamSpec(0.000, 0.020, 0.000, 0.030, "rim size - base size, both ways (m)"),
        "openness": ParamSpec(-0.60, 0.60, -0.60, 0.75, "> 0: basket, slotted fraction of each wall"),
    }

    @staticmethod
    def dims(p: Mapping[str, float], z: float) -> tuple[float, float]:
        """Outer length and width at height ``z``."""
        length, h = p["length"], p["height"]
        width = p["width_ratio"] * length
        shrink = p["flare"] * (1.0 - z / h)
        return length - shrink, width - shrink

    def build_shape(self, p: dict[str, float]) -> tuple[trimesh.Trimesh, dict[str, np.ndarray]]:
        h, t, tf = p["height"], p["wall"], p["floor"]
        length, width = self.dims(p, h)
        lb, wb = self.dims(p, 0.0)
        rc_b = p["corner"] * 0.5 * wb
        outer = _prism(rounded_rect(lb, wb, rc_b), 0.0, h, (length / lb, width / wb))
        z1 = h + 0.01
        li0, wi0 = (d - 2 * t for d in self.dims(p, tf))
        li1, wi1 = (d - 2 * t for d in self.dims(p, z1))
        inner = _prism(rounded_rect(li0, wi0, max(rc_b - t, 0.0015)), tf, z1 - tf, (li1 / li0, wi1 / wi0))
        solid = outer - inner
        if p["openness"] > 0:
            solid = solid - self._slots(p)
        mesh = manifold_to_trimesh(solid)

        sx, sy = length / lb, width / wb
        c = np.array([sx * (0.5 * lb - rc_b), sy * (0.5 * wb - rc_b)])
        o = c + np.array([sx * rc_b, sy * rc_b]) / np.sqrt(2.0)
        n = np.array([1.0 / (sx * rc_b), 1.0 / (sy * rc_b)])
        corner = o - 0.5 * t * n / np.linalg.norm(n)
        kp = {
            "rim_px": np.array([0.5 * length - 0.5 * t, 0.0, h]),
            "rim_nx": np.array([-0.5 * length + 0.5 * t, 0.0, h]),
            "rim_py": np.array([0.0, 0.5 * width - 0.5 * t, h]),
            "rim_ny": np.array([0.0, -0.5 * width + 0.5 * t, h]),
            "floor_centre": np.array([0.0, 0.0, tf]),
            "base_centre": np.zeros(3),
        }
        for name, (fx, fy) in {"pp": (1, 1), "pn": (1, -1), "np": (-1, 1), "nn": (-1, -1)}.items():
            kp[f"rim_corner_{name}"] = np.array([fx * corner[0], fy * corner[1], h])
        return mesh, kp

    def _slots(self, p: Mapping[str, float]) -> m3d.Manifold:
        """Vertical slot cutters through the straight part of every wall."""
        h, t, tf = p["height"], p["wall"], p["floor"]
        z0, z1 = tf + 0.012, h - 0.014
        lb, wb = self.dims(p, 0.0)
        lt, _ = self.dims(p, h)
        rc = p["corner"] * 0.5 * wb
        ws = SLOT_PITCH * p["openness"]
        depth = 2.0 * (t + 0.5 * (lt - lb) + 0.004)
        zm = 0.5 * (z0 + z1)
        lm, wm = self.dims(p, zm)
        cutters = []
        for along, across_half, straight in ((0, 0.5 * wm - 0.5 * t, lb - 2 * rc), (1, 0.5 * lm - 0.5 * t, wb - 2 * rc)):
            n = int((straight - 0.01) // SLOT_PITCH)
            if n < 1 or z1 - z0 < 0.01:
                continue
            centres = (np.arange(n) - 0.5 * (n - 1)) * SLOT_PITCH
            for s in centres:
                for side in (-1.0, 1.0):
                    size = (ws, depth, z1 - z0) if along == 0 else (depth, ws, z1 - z0)
                    pos = (s, side * across_half, zm) if along == 0 else (side * across_half, s, zm)
                    cutters.append(m3d.Manifold.cube(size, center=True).translate(pos))
        if not cutters:
            return m3d.Manifold()
        return m3d.Manifold.batch_boolean(cutters, m3d.OpType.Add)

    def label_regions(self, p: Mapping[str, float], points: np.ndarray) -> np.ndarray:
        return _label(points[:, 2], p["floor"] + 0.006, p["height"])

    def label_regions_geometric(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        height = float(instance.mesh.bounds[1, 2])
        return _label(points[:, 2], max(0.008, 0.08 * height), height)


def _label(z: np.ndarray, floor_top: float, height: float) -> np.ndarray:
    labels = np.full(len(z), "wall", dtype=object)
    labels[z < floor_top] = "floor"
    labels[z > height - RIM_BAND] = "rim"
    return labels
