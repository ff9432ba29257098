"""Bottle: a closed (capped) body of revolution: body, shoulder, neck, cap.

Canonical frame: +z up, origin at the centre of the base on the table plane, metres.

Profile: a body of radius ``body_radius`` (``body_taper`` narrows its top) up to
``body_height``; a shoulder of height ``shoulder_height`` along a quarter super-ellipse
(``shoulder_shape`` 1 = round, < 1 squarer, 2 = conical); a neck of ``neck_radius`` and
``neck_length``; a cap ``cap_extra`` wider than the neck and ``cap_height`` tall.

Keypoints: ``neck_top`` (neck surface at +x just under the cap), ``neck_centre`` (neck surface at
+x, mid neck), ``cap_top`` (top of the cap on the axis), ``shoulder`` (shoulder surface at +x,
halfway), ``body_side`` (body surface at +x, mid body height), ``base_centre`` (origin).
Parts by height: ``cap``, ``neck``, ``shoulder``, ``body``, ``base`` (bottom 12 mm).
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
    revolve_profile,
)

SEGMENTS = 40
BASE_BAND = 0.012


@CATEGORIES.register("bottle")
class BottleCategory(ProceduralCategory):
    """Procedural bottles: body radius/height, shoulder, neck radius and length, cap."""

    name: ClassVar[str] = "bottle"
    PART_NAMES: ClassVar[tuple[str, ...]] = ("cap", "neck", "shoulder", "body", "base")
    KEYPOINT_NAMES: ClassVar[tuple[str, ...]] = (
        "neck_top", "neck_centre", "cap_top", "shoulder", "body_side", "base_centre")
    PARAMS: ClassVar[dict[str, ParamSpec]] = {
        "body_radius": ParamSpec(0.028, 0.042, 0.022, 0.048, "body radius at the base (m)"),
        "body_height": ParamSpec(0.100, 0.170, 0.080, 0.200, "height of the body's top (m)"),
        "body_taper": ParamSpec(-0.04, 0.08, -0.08, 0.14, "1 - body top radius / base radius"),
        "shoulder_height": ParamSpec(0.020, 0.050, 0.012, 0.060, "shoulder height (m)"),
        "shoulder_shape": ParamSpec(0.60, 1.80, 0.45, 2.00, "shoulder super-ellipse exponent"),
        "neck_radius": ParamSpec(0.010, 0.015, 0.008, 0.018, "neck radius (m)"),
        "neck_length": ParamSpec(0.020, 0.060, 0.012, 0.075, "visible neck length (m)"),
        "cap_height": ParamSpec(0.012, 0.022, 0.008, 0.026, "cap height (m)"),
        "cap_extra": ParamSpec(0.0015, 0.0040, 0.0005, 0.0050, "cap radius - neck radius (m)"),
        "base_round": ParamSpec(0.002, 0.006, 0.0015, 0.008, "bottom edge rounding radius (m)"),
    }

    @staticmethod
    def levels(p: Mapping[str, float]) -> dict[str, float]:
        """Heights of the body top, shoulder top (neck start), cap bottom and cap top."""
        hb = p["body_height"]
        hs = hb + p["shoulder_height"]
        hc0 = hs + p["neck_length"]
        return {"body_top": hb, "neck_start": hs, "cap_bottom": hc0, "cap_top": hc0 + p["cap_height"]}

    def _shoulder(self, p: Mapping[str, float], phi: np.ndarray) -> np.ndarray:
        lv = self.levels(p)
        r_top = p["body_radius"] * (1.0 - p["body_taper"])
        e = p["shoulder_shape"]
        r = p["neck_radius"] + (r_top - p["neck_radius"]) * np.cos(phi) ** e
        z = lv["body_top"] + p["shoulder_height"] * np.sin(phi) ** e
        return np.stack([r, z], 1)

    def build_shape(self, p: dict[str, float]) -> tuple[trimesh.Trimesh, dict[str, np.ndarray]]:
        lv = self.levels(p)
        rb, rn = p["body_radius"], p["neck_radius"]
        rbr = min(p["base_round"], 0.4 * rb)
        r_top = rb * (1.0 - p["body_taper"])
        rc = rn + p["cap_extra"]
        prof: list[list[float]] = [[0.0, 0.0]]
        a = np.linspace(-0.5 * np.pi, 0.0, 5)
        prof += np.stack([rb - rbr + rbr * np.cos(a), rbr + rbr * np.sin(a)], 1).tolist()
        zb = np.linspace(rbr + 0.005, lv["body_top"], 6)
        prof += np.stack([rb + (r_top - rb) * zb / lv["body_top"], zb], 1).tolist()[:-1]
        prof += self._shoulder(p, np.linspace(0.0, 0.5 * np.pi, 12)).tolist()
        prof += [[rn, lv["cap_bottom"]], [rc, lv["cap_bottom"]], [rc, lv["cap_top"] - 0.0012],
                 [rc - 0.0012, lv["cap_top"]], [0.0, lv["cap_top"]]]
        mesh = manifold_to_trimesh(revolve_profile(np.array(prof), SEGMENTS))
        sh = self._shoulder(p, np.array([0.25 * np.pi]))[0]
        zmid = 0.5 * lv["body_top"]
        kp = {
            "neck_top": np.array([rn, 0.0, lv["cap_bottom"] - 0.001]),
            "neck_centre": np.array([rn, 0.0, 0.5 * (lv["neck_start"] + lv["cap_bottom"])]),
            "cap_top": np.array([0.0, 0.0, lv["cap_top"]]),
            "shoulder": np.array([sh[0], 0.0, sh[1]]),
            "body_side": np.array([rb + (r_top - rb) * zmid / lv["body_top"], 0.0, zmid]),
            "base_centre": np.zeros(3),
        }
        return mesh, kp

    def label_regions(self, p: Mapping[str, float], points: np.ndarray) -> np.ndarray:
        lv = self.levels(p)
        return _label(points[:, 2], lv["body_top"], lv["neck_start"], lv["cap_bottom"])

    def label_regions_geometric(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        # Median vertex radius per height band: the body is where it is near the largest, the
        # neck where it is small again above it, the cap the top 8 %.
        v = np.asarray(instance.mesh.vertices)
        height = float(instance.mesh.bounds[1, 2])
        rho = np.linalg.norm(v[:, :2], axis=1)
        edges = np.linspace(0.0, height, 21)
        radii = []
        for lo, hi in itertools.pairwise(edges):
            sel = (v[:, 2] >= lo) & (v[:, 2] <= hi)
            radii.append(np.max(rho[sel]) if np.any(sel) else 0.0)
        radii = np.array(radii)
        r_max = radii.max()
        body_bands = np.nonzero((radii > 0.85 * r_max) & (edges[1:] < 0.9 * height))[0]
        body_top = edges[body_bands.max() + 1] if len(body_bands) else 0.5 * height
        above = np.nonzero((radii < 0.55 * r_max) & (edges[:-1] >= body_top))[0]
        neck_start = edges[above.min()] if len(above) else 0.8 * height
        return _label(points[:, 2], body_top, neck_start, 0.92 * height)


def _label(z: np.ndarray, body_top: float, neck_start: float, cap_bottom: float) -> np.ndarray:
    labels = np.full(len(z), "body", dtype=object)
    labels[z < BASE_BAND] = "base"
    labels[z >= body_top] = "shoulder"
    labels[z >= neck_start] = "neck"
    labels[z >= cap_bottom - 0.0005] = "cap"
    return labels
