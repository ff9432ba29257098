"""Via-point movement primitive (VMP, Zhou, Gao & Asfour, IROS 2019) for hand poses.

The phase ``x`` runs from 1 (start) to 0 (goal). A trajectory is ``y(x) = h(x) + f(x)``:

- ``f(x) = psi(x)^T w`` is the *shape*, a sum of ``K`` Gaussian kernels
  ``psi_k(x) = exp(-(x - c_k)^2 / (2 sigma^2))`` with centres spread slightly past [0, 1];
- ``h(x)`` is the *elementary trajectory*: piecewise linear through anchors
  ``(x_i, y_i - f(x_i))``. A fitted primitive has two anchors, the start (x = 1) and the goal
  (x = 0), so ``h`` is the straight line of the paper. Adapting the start, the goal or adding a
  via-point adds/replaces an anchor; ``f`` is kept, so the shape of the motion is kept and every
  anchor is reached exactly.

Via-points inside the demonstrations' distribution (several demos, Mahalanobis distance below a
chi-square bound) first condition the weights ``w ~ N(mu, Sigma)`` on the via-point (Gaussian
conditioning), then become anchors as well (which corrects the tiny remaining residual).

Orientation: ``h_q`` is a piecewise slerp through the anchor rotations ``R_i f_q(x_i)^-1`` and
``f_q`` is learnt on the rotation difference ``h_q^-1 q`` as a rotation vector; ``q = h_q f_q``.
Poses enter and leave as 4x4 ``T_world_hand`` arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vil_app.errors import VilError
from vil_app.io import atomic_save_npz


@dataclass(frozen=True)
class VMPConfig:
    """Kernel layout and regularisation of the primitive."""

    n_kernels: int = 30
    """Number of Gaussian kernels K."""
    sigma: float = 0.05
    """Kernel width in phase units (REFERENCE.md gives 0.1; 0.05 reproduces the sharper
    reach-grasp-lift profile of hand motions better, see docs/benchmarks_perception.md)."""
    centre_margin: float = 0.05
    """Kernel centres are spread over [-margin, 1 + margin]."""
    ridge: float = 1e-6
    """Ridge weight of the least-squares fit (relative to the number of samples)."""
    cov_shrinkage: float = 1e-6
    """Added to the diagonal of the weight covariance over demos."""
    via_point_chi2: float = 7.81
    """Mahalanobis bound (chi-square, 3 dof, 95%) under which a via-point is 'inside' the demo
    distribution and the weights are conditioned on it."""
    condition_noise: float = 1e-8
    """Observation variance used when conditioning on a via-point (m^2 or rad^2)."""


@dataclass(frozen=True)
class ViaPoint:
    """A pose the adapted primitive must pass through at phase ``phase`` (1 = start, 0 = goal)."""

    phase: float
    T_world_hand: np.ndarray


def _kernels(x: np.ndarray, centres: np.ndarray, sigma: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64).reshape(-1, 1)
    return np.exp(-((x - centres[None, :]) ** 2) / (2.0 * sigma**2))


def _hat_weights(x: np.ndarray, anchor_x: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation weights ``(N, M)`` of phases ``x`` over anchors sorted by
    decreasing phase (first 1, last 0)."""
    x = np.clip(np.asarray(x, dtype=np.float64).reshape(-1), 0.0, 1.0)
    asc = anchor_x[::-1]
    m = len(asc)
    lam = np.zeros((len(x), m))
    idx = np.clip(np.searchsorted(asc, x, side="right") - 1, 0, m - 2)
    lo, hi = asc[idx], asc[idx + 1]
    t = np.where(hi > lo, (x - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0)
    rows = np.arange(len(x))
    lam[rows, idx] = 1.0 - t
    lam[rows, idx + 1] += t
    return lam[:, ::-1]


def _slerp_piecewise(x: np.ndarray, anchor_x: np.ndarray, anchor_R: Rotation) -> Rotation:
    """Piecewise slerp through anchor rotations (anchors sorted by decreasing phase)."""
    asc_x = anchor_x[::-1]
    asc_R = anchor_R[::-1]
    return Slerp(asc_x, asc_R)(np.clip(np.asarray(x, dtype=np.float64).reshape(-1), 0.0, 1.0))


def phases_for(n: int) -> np.ndarray:
    """``n`` phases evenly spaced in time, from 1 (first sample) to 0 (last)."""
    if n < 2:
        raise VilError(f"a movement primitive needs at least 2 samples, got {n}")
    return np.linspace(1.0, 0.0, n)


@dataclass(frozen=True)
class VMP:
    """A fitted (and possibly adapted) via-point movement primitive for 6-D hand poses."""

    centres: np.ndarray
    sigma: float
    w_pos: np.ndarray
    """(K, 3) mean shape weights for the position."""
    w_rot: np.ndarray
    """(K, 3) mean shape weights for the orientation (rotation vector of h_q^-1 q)."""
    cov_pos: np.ndarray
    """(3K, 3K) covariance of the flattened position weights over demos (K-major, xyz minor)."""
    cov_rot: np.ndarray
    """(3K, 3K) covariance of the flattened orientation weights over demos."""
    anchor_phases: np.ndarray
    """(M,) anchor phases, decreasing, first 1.0 (start) and last 0.0 (goal)."""
    anchor_poses: np.ndarray
    """(M, 4, 4) anchor poses T_world_hand."""
    duration: float
    """Duration of the (mean) demonstration in seconds."""
    n_demos: int = 1
    cfg: VMPConfig = field(default_factory=VMPConfig)

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        trajectories: Sequence[np.ndarray],
        durations: Sequence[float] | None = None,
        valid: Sequence[np.ndarray] | None = None,
        cfg: VMPConfig | None = None,
    ) -> "VMP":
        """Fit one primitive to one or more pose trajectories ``(N_i, 4, 4)`` sampled evenly in
        time. ``valid`` (optional boolean masks) excludes samples from the fit (e.g. frames where
        the hand was not seen); the first and last valid samples are the start and goal.
        Several demos give the mean weights and their covariance."""
        cfg = cfg or VMPConfig()
        if len(trajectories) == 0:
            raise VilError("fitting a movement primitive needs at least one trajectory")
        centres = np.linspace(-cfg.centre_margin, 1.0 + cfg.centre_margin, cfg.n_kernels)
        wps, wrs, starts, goals = [], [], [], []
        for i, traj in enumerate(trajectories):
            traj = np.asarray(traj, dtype=np.float64)
            if traj.ndim != 3 or traj.shape[1:] != (4, 4):
                raise VilError(f"trajectory {i} must have shape (N, 4, 4), got {traj.shape}")
            ok = np.ones(len(traj), bool) if valid is None else np.asarray(valid[i], bool)
            if ok.sum() < 2:
                raise VilError(f"trajectory {i} has fewer than 2 valid samples")
            x = phases_for(len(traj))
            idx = np.nonzero(ok)[0]
            start, goal = traj[idx[0]], traj[idx[-1]]
            wp, wr = _fit_one(x[idx], traj[idx], start, goal, centres, cfg)
            wps.append(wp)
            wrs.append(wr)
            starts.append(start)
            goals.append(goal)
        wps_a, wrs_a = np.stack(wps), np.stack(wrs)
        k3 = 3 * cfg.n_kernels
        if len(trajectories) > 1:
            cov_p = np.cov(wps_a.reshape(len(wps), -1), rowvar=False) + cfg.cov_shrinkage * np.eye(k3)
            cov_r = np.cov(wrs_a.reshape(len(wrs), -1), rowvar=False) + cfg.cov_shrinkage * np.eye(k3)
        else:
            cov_p = np.zeros((k3, k3))
            cov_r = np.zeros((k3, k3))
        durs = np.ones(len(trajectories)) if durations is None else np.asarray(durations, float)
        return cls(
            centres=centres,
            sigma=cfg.sigma,
            w_pos=wps_a.mean(0),
            w_rot=wrs_a.mean(0),
            cov_pos=cov_p,
            cov_rot=cov_r,
            anchor_phases=np.array([1.0, 0.0]),
            anchor_poses=np.stack([_mean_pose(np.stack(starts)), _mean_pose(np.stack(goals))]),
            duration=float(durs.mean()),
            n_demos=len(trajectories),
            cfg=cfg,
        )

    # ------------------------------------------------------------------ evaluation
    def psi(self, x: np.ndarray) -> np.ndarray:
        return _kernels(x, self.centres, self.sigma)

    def forcing(self, x: np.ndarray, w_pos: np.ndarray | None = None, w_rot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Shape terms ``f`` (positions ``(N,3)``, rotation vectors ``(N,3)``) at phases ``x``."""
        P = self.psi(x)
        return P @ (self.w_pos if w_pos is None else w_pos), P @ (self.w_rot if w_rot is None else w_rot)

    def rollout(self, x: np.ndarray | int = 100) -> np.ndarray:
        """Poses ``(N, 4, 4)`` at phases ``x`` (or at ``x`` evenly spaced samples, 1 -> 0)."""
        xs = phases_for(x) if isinstance(x, (int, np.integer)) else np.asarray(x, np.float64).reshape(-1)
        fp, fr = self.forcing(xs)
        fpa, fra = self.forcing(self.anchor_phases)
        lam = _hat_weights(xs, self.anchor_phases)
        h_pos = lam @ (self.anchor_poses[:, :3, 3] - fpa)
        R_anchor = Rotation.from_matrix(self.anchor_poses[:, :3, :3]) * Rotation.from_rotvec(fra).inv()
        h_rot = _slerp_piecewise(xs, self.anchor_phases, R_anchor)
        R = (h_rot * Rotation.from_rotvec(fr)).as_matrix()
        out = np.tile(np.eye(4), (len(xs), 1, 1))
        out[:, :3, :3] = R
        out[:, :3, 3] = h_pos + fp
        return out

    @property
    def start(self) -> np.ndarray:
        return self.anchor_poses[0].copy()

    @property
    def goal(self) -> np.ndarray:
        return self.anchor_poses[-1].copy()

    # ------------------------------------------------------------------ adaptation
    def adapt(
        self,
        start: np.ndarray | None = None,
        goal: np.ndarray | None = None,
        via_points: Sequence[ViaPoint] = (),
    ) -> "VMP":
        """A new primitive that starts at ``start``, ends at ``goal`` and passes through the
        via-points, with the learnt shape kept (see the module docstring)."""
        ax = list(self.anchor_phases)
        aT = list(self.anchor_poses)
        if start is not None:
            aT[0] = np.asarray(start, np.float64)
        if goal is not None:
            aT[-1] = np.asarray(goal, np.float64)
        vmp = replace(self, anchor_phases=np.asarray(ax), anchor_poses=np.stack(aT))
        for vp in sorted(via_points, key=lambda v: -v.phase):
            vmp = vmp._add_via_point(vp)
        return vmp

    def _add_via_point(self, vp: ViaPoint) -> "VMP":
        x = float(vp.phase)
        T = np.asarray(vp.T_world_hand, np.float64)
        if not 0.0 <= x <= 1.0:
            raise VilError(f"via-point phase must lie in [0, 1], got {x}")
        w_pos, w_rot, cov_pos, cov_rot = self.w_pos, self.w_rot, self.cov_pos, self.cov_rot
        if self.n_demos > 1:
            # position: y(x) is linear in w given the anchors (h depends on f at the anchors)
            lam = _hat_weights(np.array([x]), self.anchor_phases)[0]
            phi = self.psi(np.array([x]))[0] - lam @ self.psi(self.anchor_phases)
            base = lam @ self.anchor_poses[:, :3, 3]
            w_pos, cov_pos = _condition(w_pos, cov_pos, phi, T[:3, 3] - base, self.cfg)
            # orientation: condition the shape's rotation vector on the one the via-point needs
            R_h = Rotation.from_matrix(self.rollout(np.array([x]))[0, :3, :3]) * Rotation.from_rotvec(
                self.forcing(np.array([x]))[1][0]
            ).inv()
            target_rv = (R_h.inv() * Rotation.from_matrix(T[:3, :3])).as_rotvec()
            w_rot, cov_rot = _condition(w_rot, cov_rot, self.psi(np.array([x]))[0], target_rv, self.cfg)
        ax = list(self.anchor_phases)
        aT = list(self.anchor_poses)
        close = [i for i, a in enumerate(ax) if abs(a - x) < 1e-9]
        if close:
            aT[close[0]] = T
        else:
            i = int(np.searchsorted(-np.asarray(ax), -x))
            ax.insert(i, x)
            aT.insert(i, T)
        return replace(
            self, w_pos=w_pos, w_rot=w_rot, cov_pos=cov_pos, cov_rot=cov_rot,
            anchor_phases=np.asarray(ax), anchor_poses=np.stack(aT),
        )

    # ------------------------------------------------------------------ sampling / io
    def sample(self, rng: np.random.Generator) -> "VMP":
        """A primitive with shape weights drawn from the demos' distribution (anchors kept)."""
        k = len(self.centres)
        wp = rng.multivariate_normal(self.w_pos.reshape(-1), self.cov_pos, method="eigh").reshape(k, 3)
        wr = rng.multivariate_normal(self.w_rot.reshape(-1), self.cov_rot, method="eigh").reshape(k, 3)
        return replace(self, w_pos=wp, w_rot=wr)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        c = self.cfg
        return {
            f"{prefix}centres": self.centres,
            f"{prefix}sigma": np.array(self.sigma),
            f"{prefix}w_pos": self.w_pos,
            f"{prefix}w_rot": self.w_rot,
            f"{prefix}cov_pos": self.cov_pos,
            f"{prefix}cov_rot": self.cov_rot,
            f"{prefix}anchor_phases": self.anchor_phases,
            f"{prefix}anchor_poses": self.anchor_poses,
            f"{prefix}duration": np.array(self.duration),
            f"{prefix}n_demos": np.array(self.n_demos),
            f"{prefix}cfg": np.array(
                [c.n_kernels, c.sigma, c.centre_margin, c.ridge, c.cov_shrinkage, c.via_point_chi2, c.condition_noise]
            ),
        }

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray] | np.lib.npyio.NpzFile, prefix: str = "") -> "VMP":
        try:
            c = np.asarray(d[f"{prefix}cfg"], dtype=np.float64)
            cfg = VMPConfig(int(c[0]), float(c[1]), float(c[2]), float(c[3]), float(c[4]), float(c[5]), float(c[6]))
            return cls(
                centres=np.asarray(d[f"{prefix}centres"], np.float64),
                sigma=float(d[f"{prefix}sigma"]),
                w_pos=np.asarray(d[f"{prefix}w_pos"], np.float64),
                w_rot=np.asarray(d[f"{prefix}w_rot"], np.float64),
                cov_pos=np.asarray(d[f"{prefix}cov_pos"], np.float64),
                cov_rot=np.asarray(d[f"{prefix}cov_rot"], np.float64),
                anchor_phases=np.asarray(d[f"{prefix}anchor_phases"], np.float64),
                anchor_poses=np.asarray(d[f"{prefix}anchor_poses"], np.float64),
                duration=float(d[f"{prefix}duration"]),
                n_demos=int(d[f"{prefix}n_demos"]),
                cfg=cfg,
            )
        except KeyError as e:
            raise VilError(f"movement primitive data is missing the array {e}") from None

    def save(self, path: str | Path) -> None:
        atomic_save_npz(Path(path), **self.to_arrays())

    @classmethod
    def load(cls, path: str | Path) -> "VMP":
        p = Path(path)
        if not p.is_file():
            raise VilError(f"movement primitive file {p} does not exist")
        with np.load(p) as d:
            return cls.from_arrays(dict(d))


def _fit_one(
    x: np.ndarray, traj: np.ndarray, start: np.ndarray, goal: np.ndarray, centres: np.ndarray, cfg: VMPConfig
) -> tuple[np.ndarray, np.ndarray]:
    P = _kernels(x, centres, cfg.sigma)
    A = P.T @ P + cfg.ridge * len(x) * np.eye(len(centres))
    h_pos = goal[:3, 3][None, :] + (start[:3, 3] - goal[:3, 3])[None, :] * x[:, None]
    w_pos = np.linalg.solve(A, P.T @ (traj[:, :3, 3] - h_pos))
    h_rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([goal[:3, :3], start[:3, :3]])))(x)
    rv = (h_rot.inv() * Rotation.from_matrix(traj[:, :3, :3])).as_rotvec()
    w_rot = np.linalg.solve(A, P.T @ rv)
    return w_pos, w_rot


def _condition(
    mu: np.ndarray, cov: np.ndarray, phi: np.ndarray, target: np.ndarray, cfg: VMPConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Condition weights ``(K, 3)`` ~ N(mu, cov) on ``phi^T w_d = target_d`` for d = x, y, z,
    if the target lies inside the predicted distribution; otherwise return them unchanged."""
    k = len(phi)
    H = np.zeros((3, 3 * k))
    for d in range(3):
        H[d, d::3] = phi
    m = mu.reshape(-1)
    S = H @ cov @ H.T
    r = target - H @ m
    try:
        d2 = float(r @ np.linalg.solve(S, r))
    except np.linalg.LinAlgError:
        return mu, cov
    if not np.isfinite(d2) or d2 > cfg.via_point_chi2:
        return mu, cov
    G = cov @ H.T @ np.linalg.inv(S + cfg.condition_noise * np.eye(3))
    m2 = m + G @ r
    cov2 = cov - G @ H @ cov
    return m2.reshape(k, 3), 0.5 * (cov2 + cov2.T)


def _mean_pose(Ts: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = Ts[:, :3, 3].mean(0)
    out[:3, :3] = Rotation.from_matrix(Ts[:, :3, :3]).mean().as_matrix()
    return out
