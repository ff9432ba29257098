"""Bodies of revolution (bottles, cans, glasses, bowls): their axis, their profile, and a
registration that leaves their spin alone.

A partial view of a body of revolution fixes where its axis is and how far along it the object
sits, but not how far it has turned about it (its spin). ICP on such a view slides: the spin
wanders, and with it the fit. Registering the view to the body's *profile* (the radius along the
axis, a curve in the meridian half plane) instead measures only what the view determines: the
axis direction, its position and the offset along it. The spin is taken from wherever the
caller knows it best (in a demonstration: the hand holding the object).

Written here because no library we use fits surfaces of revolution to points: the axis is a
small Nelder-Mead search (SciPy) over slice-wise circle fits; the registration is SciPy's robust
least squares over the five non-spin pose parameters.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vil_app.geometry.se3 import make_T, perpendicular_basis, rotvec_to_matrix


@dataclass(frozen=True)
class RevolutionConfig:
    """When a cloud counts as a body of revolution, and how its view is registered."""

    slices: int = 8
    """Slices along a candidate axis, each fitted with a circle."""
    max_rms_m: float = 0.004
    """A body of revolution: the radial residual (and the slice centres' spread about their
    mean) below this RMS ... (generated bottles: 2.5-3.2 mm with depth noise; mugs, whose handle
    breaks the symmetry: 4.6-7.3 mm)."""
    min_inlier_share: float = 0.7
    """... and this share of its points within 3 mm of their slice's circle (bottles 0.74-0.83,
    mugs 0.47-0.66)."""
    profile_bins: int = 40
    upright_deg: float = 20.0
    """An axis this close to the table normal belongs to an upright body standing on the
    table: its profile is continued down to the table, below the workspace's height cut."""
    scales_m: tuple[float, ...] = (0.02, 0.005)
    """Scales of the robust (Cauchy) loss of the view-to-surface distances, coarse to fine."""
    tilt_starts_rad: tuple[float, ...] = (-0.35, 0.0, 0.35)
    """Starts of the registration: the given pose tilted by these angles about two axes
    perpendicular to the body's axis (all pairs)."""
    coarse_points: int = 150
    """View points of the coarse fits (every start and tilt) ..."""
    coarse_evaluations: int = 15
    """(Function evaluations per least-squares solve, each with a 5-column numerical Jacobian.)"""
    refine_best: int = 3
    """... of which the best this many are refined on the whole view."""
    refine_evaluations: int = 50
    inlier_m: float = 0.005
    """View points this close to the registered surface count as explained (fitness)."""


@dataclass(frozen=True, eq=False)
class RevolutionAxis:
    point: np.ndarray
    """A point on the axis (the slices' mean centre), world frame."""
    direction: np.ndarray
    """Unit axis direction."""
    rms_m: float
    inlier_share: float


def _slice_circles(P: np.ndarray, d: np.ndarray, n_slices: int, min_points: int = 15):
    """Circle fits (algebraic, Kasa) of the points' projections per slice along ``d``: radial
    residuals per slice, the centres (in the perpendicular basis), the slices' mean heights."""
    u, v = perpendicular_basis(d)
    h = P @ d
    xy = np.stack([P @ u, P @ v], 1)
    edges = np.quantile(h, np.linspace(0.0, 1.0, n_slices + 1))
    res, centres, heights = [], [], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (h >= a) & (h <= b)
        if m.sum() < min_points:
            continue
        q = xy[m]
        sol, *_ = np.linalg.lstsq(np.c_[2.0 * q, np.ones(len(q))], (q**2).sum(1), rcond=None)
        c = sol[:2]
        r = np.sqrt(max(sol[2] + c @ c, 1e-12))
        res.append(np.linalg.norm(q - c, axis=1) - r)
        centres.append(c)
        heights.append(h[m].mean())
    return res, np.asarray(centres), np.asarray(heights), (u, v)


def _axis_cost(P: np.ndarray, d: np.ndarray, n_slices: int) -> float:
    d = d / np.linalg.norm(d)
    res, centres, heights, _ = _slice_circles(P, d, n_slices)
    if len(res) < 4:
        return 1.0
    r = np.concatenate(res)
    off = centres - centres.mean(0)  # along the axis, the slices' centres coincide
    return float(np.sqrt(np.mean(r**2) + np.mean((off**2).sum(1))))


def fit_axis(points: np.ndarray, up: np.ndarray, cfg: RevolutionConfig = RevolutionConfig(),
             max_points: int = 800) -> RevolutionAxis:
    """The best axis of revolution of a (partial) cloud, searched from ``up`` and the cloud's
    principal directions."""
    from scipy.optimize import minimize

    P = np.asarray(points, np.float64)
    if len(P) > max_points:
        P = P[np.linspace(0, len(P) - 1, max_points).astype(int)]
    pca = np.linalg.svd(P - P.mean(0), full_matrices=False)[2]
    best: tuple[float, np.ndarray] | None = None
    for d0 in (np.asarray(up, np.float64), pca[0], pca[2]):
        simplex = np.vstack([np.zeros(3), 0.05 * np.eye(3)])  # +-3 deg steps (the default's are 0.01 deg)
        r = minimize(lambda w, d0=d0: _axis_cost(P, d0 + w, cfg.slices), np.zeros(3), method="Nelder-Mead",
                     options={"xatol": 1e-4, "fatol": 1e-7, "maxiter": 300, "initial_simplex": simplex})
        if best is None or r.fun < best[0]:
            best = (float(r.fun), (d0 + r.x) / np.linalg.norm(d0 + r.x))
    assert best is not None
    d = best[1]
    res, centres, heights, (u, v) = _slice_circles(P, d, cfg.slices)
    if len(res) == 0:
        return RevolutionAxis(P.mean(0), d, float("inf"), 0.0)
    r = np.concatenate(res)
    c = centres.mean(0)
    point = d * heights.mean() + u * c[0] + v * c[1]
    return RevolutionAxis(point, d, best[0], float((np.abs(r) < 0.003).mean()))


def is_revolution(axis: RevolutionAxis, cfg: RevolutionConfig = RevolutionConfig()) -> bool:
    return axis.rms_m < cfg.max_rms_m and axis.inlier_share >= cfg.min_inlier_share


class Profile:
    """The meridian curve of a body of revolution, (radius, height along the axis), from a
    cloud: the median radius per height bin, closed by discs at both ends."""

    def __init__(self, points: np.ndarray, axis: RevolutionAxis, cfg: RevolutionConfig = RevolutionConfig(),
                 floor_height: float | None = None) -> None:
        """``floor_height``: where along the axis the body stands on the table (the profile is
        continued to it with its lowest radius) or None."""
        from scipy.spatial import cKDTree

        self.point, self.d = axis.point, axis.direction
        h, rho = self._coords(np.asarray(points, np.float64))
        edges = np.linspace(h.min(), h.max(), cfg.profile_bins + 1)
        hs, rs = [], []
        for a, b in zip(edges[:-1], edges[1:]):
            m = (h >= a) & (h <= b)
            if m.sum() >= 5:
                hs.append(0.5 * (a + b))
                rs.append(float(np.median(rho[m])))
        if floor_height is not None and floor_height < hs[0]:
            hs.insert(0, floor_height)
            rs.insert(0, rs[0])
        elif floor_height is not None and floor_height > hs[-1]:
            hs.append(floor_height)
            rs.append(rs[-1])
        parts = [np.c_[np.linspace(0.0, rs[0], 10), np.full(10, hs[0])]]
        for i in range(len(hs) - 1):
            parts.append(np.c_[np.linspace(rs[i], rs[i + 1], 8), np.linspace(hs[i], hs[i + 1], 8)])
        parts.append(np.c_[np.linspace(rs[-1], 0.0, 10), np.full(10, hs[-1])])
        self.curve = np.concatenate(parts)
        self._tree = cKDTree(self.curve)

    def _coords(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = (Q - self.point) @ self.d
        rho = np.linalg.norm((Q - self.point) - h[:, None] * self.d, axis=1)
        return h, rho

    def distance(self, Q: np.ndarray) -> np.ndarray:
        """Distance of points (in the profile's frame) to the body's surface."""
        h, rho = self._coords(Q)
        return self._tree.query(np.c_[rho, h])[0]


def floor_height(axis: RevolutionAxis, table_normal: np.ndarray, table_height_of_point: float,
                 cfg: RevolutionConfig = RevolutionConfig()) -> float | None:
    """Where an upright body's axis meets the table (None for a body not standing upright)."""
    c = float(np.asarray(table_normal) @ axis.direction)
    if abs(c) < np.cos(np.radians(cfg.upright_deg)):
        return None
    return -table_height_of_point / c


def register_to_profile(profile: Profile, view: np.ndarray, starts: Sequence[np.ndarray],
                        cfg: RevolutionConfig = RevolutionConfig()) -> tuple[np.ndarray, float]:
    """The motion M (world) that puts the body (the profile's cloud) where ``view`` (world
    points) shows it: robust least squares over the axis tilt (two angles) and the translation;
    M's spin about the axis is that of the start it came from. Every start, tilted by
    ``cfg.tilt_starts_rad``, is fitted coarsely on a subsample of the view; the best
    ``cfg.refine_best`` are refined on all of it, coarse to fine. Returns M and its fitness (share
    of the view within ``cfg.inlier_m`` of the surface); a start itself where nothing beats it."""
    from scipy.optimize import least_squares

    view = np.asarray(view, np.float64)
    sub = view[np.linspace(0, len(view) - 1, min(len(view), cfg.coarse_points)).astype(int)]
    u, v = perpendicular_basis(profile.d)

    def pose(R0: np.ndarray, t0: np.ndarray, x: np.ndarray) -> np.ndarray:
        return make_T(R0 @ rotvec_to_matrix(u * x[0] + v * x[1]), t0 + x[2:])

    def dist(M: np.ndarray, P: np.ndarray) -> np.ndarray:
        return profile.distance((P - M[:3, 3]) @ M[:3, :3])

    def solve(R0: np.ndarray, t0: np.ndarray, x: np.ndarray, P: np.ndarray, scales: tuple[float, ...], nfev: int) -> np.ndarray:
        for scale in scales:
            x = least_squares(lambda y, scale=scale: dist(pose(R0, t0, y), P) / scale, x, loss="cauchy",
                              f_scale=1.0, max_nfev=nfev).x
        return x

    coarse = []
    for S in starts:
        for a in cfg.tilt_starts_rad:
            for b in cfg.tilt_starts_rad:
                R0 = S[:3, :3] @ rotvec_to_matrix(u * a + v * b)
                x = solve(R0, S[:3, 3], np.zeros(5), sub, cfg.scales_m[:1], cfg.coarse_evaluations)
                fit = float((dist(pose(R0, S[:3, 3], x), sub) < cfg.inlier_m).mean())
                coarse.append((fit, R0, S[:3, 3], x))
    coarse.sort(key=lambda c: -c[0])
    best = max(((S, float((dist(S, view) < cfg.inlier_m).mean())) for S in starts), key=lambda b: b[1])
    for _, R0, t0, x in coarse[: cfg.refine_best]:
        M = pose(R0, t0, solve(R0, t0, x, view, cfg.scales_m, cfg.refine_evaluations))
        fit = float((dist(M, view) < cfg.inlier_m).mean())
        if fit > best[1] + 1e-9:
            best = (M, fit)
    return best
