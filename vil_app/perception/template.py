"""An upright object completed by its category's canonical shape, fitted to one view.

For a target that stands on the table (the receiver of a pour or place), when the category's
MIMO field cannot complete the view: the shipped container field reconstructs unseen containers
at IoU 0.03 (``docs/benchmarks_mimo.md``) and, on the merged view of a whole container, found no
occupied space at all. The canonical shape is turned about the table normal (a sweep of yaws),
scaled along its own axes to the seen footprint and height, and set on the table; the placement
the seen points lie closest to is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vil_app.geometry.se3 import make_T


@dataclass(frozen=True)
class TemplateFit:
    """``T_world_frame``: the canonical frame placed on the table (rigid; +z the table normal;
    its origin where the scaled canonical origin lands); ``points``: the scaled canonical shape
    in the world; ``scale`` along the canonical axes; ``residual``: mean distance (m) of the
    seen points to ``points``."""

    T_world_frame: np.ndarray
    points: np.ndarray
    scale: np.ndarray
    residual: float
    A_world_canon: np.ndarray
    """(4, 4) affine map of canonical coordinates onto the fitted shape (scale included)."""


def _rot2(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def fit_upright_template(canonical_points: np.ndarray, seen_points: np.ndarray, table_normal: np.ndarray,
                         table_offset: float, percentiles: tuple[float, float] = (1.0, 99.0),
                         scale_limits: tuple[float, float] = (0.5, 2.0), yaw_step_deg: float = 5.0,
                         aspect_weight_m: float = 0.002) -> TemplateFit:
    """Fit the canonical shape (``canonical_points`` in its own frame, +z up) to the
    ``seen_points`` (world) of an object standing on the plane ``normal . p + offset = 0``: per
    yaw of a sweep (``yaw_step_deg``), the seen points turned into the canonical axes give the
    per-axis scale and the centre; the yaw whose placement the seen points lie closest to wins.
    (The footprint's principal axes alone were 90 deg off on a container seen from one side.)

    With a free scale per axis, a box turned by a quarter and stretched the other way fits the
    seen points almost as well (0.08 mm apart on a test container): the score adds
    ``aspect_weight_m`` per unit of ``|log(s_x / s_y)|``, so of two such fits the one whose
    footprint keeps the canonical shape's proportions wins."""
    n = np.asarray(table_normal, dtype=np.float64)
    norm = float(np.linalg.norm(n))
    n, offset = n / norm, float(table_offset) / norm
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ n) * n  # world x projected onto the plane
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    basis = np.stack([e1, e2])  # (2, 3) plane axes
    p0 = -offset * n  # the plane's point nearest the origin
    seen = np.asarray(seen_points, dtype=np.float64)
    s_xy = (seen - p0) @ basis.T
    s_top = float(np.percentile((seen - p0) @ n, percentiles[1]))
    canon = np.asarray(canonical_points, dtype=np.float64)
    c_lo, c_hi = np.percentile(canon, percentiles, axis=0)
    c_base, c_top = float(canon[:, 2].min()), float(c_hi[2])
    c_centre = 0.5 * (c_lo[:2] + c_hi[:2])
    s_z = float(np.clip(s_top / max(c_top - c_base, 1e-6), *scale_limits))
    best: TemplateFit | None = None
    best_score = float("inf")
    for theta in np.radians(np.arange(0.0, 360.0, yaw_step_deg)):
        R2 = _rot2(theta)
        u = s_xy @ R2  # seen footprint in the canonical axes (R2.T applied to each row)
        lo, hi = np.percentile(u, percentiles, axis=0)
        s = np.clip((hi - lo) / np.maximum(c_hi[:2] - c_lo[:2], 1e-6), *scale_limits)
        centre = 0.5 * (lo + hi)  # canonical-axes coordinates of the seen footprint's centre

        def place(q: np.ndarray, s: np.ndarray = s, centre: np.ndarray = centre, R2: np.ndarray = R2) -> np.ndarray:
            uv = (q[:, :2] - c_centre) * s + centre  # canonical axes, scaled, on the seen footprint
            return p0 + (uv @ R2.T) @ basis + ((q[:, 2:] - c_base) * s_z) * n

        pts = place(canon)
        residual = float(cKDTree(pts).query(seen)[0].mean())
        score = residual + aspect_weight_m * abs(float(np.log(s[0] / s[1])))
        if best is None or score < best_score:
            best_score = score
            R = np.column_stack([R2[0, 0] * e1 + R2[1, 0] * e2, R2[0, 1] * e1 + R2[1, 1] * e2, n])
            corners = place(np.vstack([np.zeros(3), np.eye(3)]))
            A = make_T((corners[1:] - corners[0]).T, corners[0])
            best = TemplateFit(make_T(R, corners[0]), pts, np.array([s[0], s[1], s_z]), residual, A)
    assert best is not None
    return best
