"""Bowl: a hollow, open body of revolution with an optional foot ring.

Canonical frame: +z up, origin at the centre of the base on the table plane (z = 0), metres.

Profile: the outer wall runs from the flat bottom (radius ``base_ratio * radius``) to the rim
along a quarter super-ellipse: ``curvature`` 2 = round (elliptic), towards 1 = conical, above 2 =
boxier. A foot ring of ``foot_height`` lifts the bowl; below 2 mm there is no foot.

Keypoints: ``rim_px`` / ``rim_nx`` (top of the rim at +x / -x), ``base_centre`` (the underside
on the axis: the origin without a foot, ``foot_height`` above it with one), ``inner_bottom``
(centre of the inside floor).
Parts: ``rim`` (top 10 mm), ``base`` (flat bottom region, inside and out, and the foot), ``wall``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import manifold3d as m3d
import numpy as np
import trimesh

from vil_app.objects.base import CATEGORIES, ObjectInstance
from vil_app.objects.procedural import ParamSpec, ProceduralCategory, manifold_to_trimesh

SEGMENTS = 56
RIM_BAND = 0.010
MIN_FOOT = 0.002


def _ccw(pts: np.ndarray) -> np.ndarray:
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    return pts if area > 0 else pts[::-1]


@CATEGORIES.register("bowl")
class BowlCategory(ProceduralCategory):
    """Procedural bowls: radius, depth, profile curvature, wall, flat bottom and foot."""

    name: ClassVar[str] = "bowl"
    PART_NAMES: ClassVar[tuple[str, ...]] = ("rim", "wall", "base")
    KEYPOINT_NAMES: ClassVar[tuple[str, ...]] = ("rim_px", "rim_nx", "base_centre", "inner_bottom")
    PARAMS: ClassVar[dict[str, ParamSpec]] = {
        "radius": ParamSpec(0.060, 0.090, 0.050, 0.105, "outer rim radius (m)"),
        "depth": ParamSpec(0.045, 0.075, 0.035, 0.090, "height of the rim top above the table (m)"),
        "base_ratio": ParamSpec(0.30, 0.55, 0.22, 0.62, "flat bottom radius / rim radius"),
        "curvature": ParamSpec(1.30, 2.40, 1.10, 2.80, "profile super-ellipse exponent (1 cone, 2 round)"),
        "wall": ParamSpec(0.0030, 0.0060, 0.0022, 0.0075, "wall thickness (m)"),
        "floor": ParamSpec(0.004, 0.008, 0.003, 0.010, "bottom thickness (m)"),
        "foot_height": ParamSpec(0.000, 0.007, 0.000, 0.010, "foot ring height (m); < 2 mm: no foot"),
        "foot_ratio": ParamSpec(0.65, 0.95, 0.55, 1.00, "foot ring outer radius / flat bottom radius"),
        "foot_width": ParamSpec(0.003, 0.006, 0.0025, 0.0075, "foot ring width (m)"),
    }

    @staticmethod
    def _foot(p: Mapping[str, float]) -> float:
        return p["foot_height"] if p["foot_height"] >= MIN_FOOT else 0.0

    def build_shape(self, p: dict[str, float]) -> tuple[trimesh.Trimesh, dict[str, np.ndarray]]:
        r, d, t, tf = p["radius"], p["depth"], p["wall"], p["floor"]
        rb = p["base_ratio"] * r
        zf = self._foot(p)
        e = 2.0 / p["curvature"]
        phi = np.linspace(0.0, 0.5 * np.pi, 16)
        sp, cp = np.sin(phi) ** e, np.cos(phi) ** e
        z_top = d - 0.5 * t
        outer = np.stack([rb + (r - rb) * sp, zf + (z_top - zf) * (1.0 - cp)], 1)
        inner = np.stack([rb - t + (r - rb) * sp, zf + tf + (z_top - zf - tf) * (1.0 - cp)], 1)
        a = np.linspace(0.0, np.pi, 7)[1:-1]
        rim = np.stack([r - 0.5 * t + 0.5 * t * np.cos(a), z_top + 0.5 * t * np.sin(a)], 1)
        prof = np.concatenate([[[0.0, zf]], outer, rim, inner[::-1], [[0.0, zf + tf]]])
        cs = m3d.CrossSection([_ccw(prof).tolist()], m3d.FillRule.Positive)
        if zf > 0:
            rf = p["foot_ratio"] * rb
            w = min(p["foot_width"], 0.8 * rf)
            ring = np.array([[rf - w, 0.0], [rf, 0.0], [rf, zf + 0.5 * tf], [rf - w, zf + 0.5 * tf]])
            cs = cs + m3d.CrossSection([ring.tolist()], m3d.FillRule.Positive)
        mesh = manifold_to_trimesh(m3d.Manifold.revolve(cs, circular_segments=SEGMENTS))
        kp = {
            "rim_px": np.array([r - 0.5 * t, 0.0, d]),
            "rim_nx": np.array([-(r - 0.5 * t), 0.0, d]),
            "base_centre": np.array([0.0, 0.0, zf]),
            "inner_bottom": np.array([0.0, 0.0, zf + tf]),
        }
        return mesh, kp

    def label_regions(self, p: Mapping[str, float], points: np.ndarray) -> np.ndarray:
        rho = np.linalg.norm(points[:, :2], axis=1)
        rb = p["base_ratio"] * p["radius"]
        base = (points[:, 2] < self._foot(p) + p["floor"] + 0.006) & (rho < rb + 0.004)
        return _label(points, base, p["depth"])

    def label_regions_geometric(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        height = float(instance.mesh.bounds[1, 2])
        r_max = float(np.max(np.linalg.norm(instance.mesh.vertices[:, :2], axis=1)))
        rho = np.linalg.norm(points[:, :2], axis=1)
        base = (points[:, 2] < 0.15 * height) & (rho < 0.6 * r_max)
        return _label(points, base, height)


def _label(points: np.ndarray, base: np.ndarray, height: float) -> np.ndarray:
    labels = np.full(len(points), "wall", dtype=object)
    labels[base] = "base"
    labels[points[:, 2] > height - RIM_BAND] = "rim"
    return labels
