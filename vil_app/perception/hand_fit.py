"""Fitting the articulated hand + forearm model (``vil_app.objects.human_hand``) to observations.

The model is seen through its geometry: 15 phalanx capsules between the FK keypoints (radii from
``human_hand.segment_radii``), the palm (a slab: the model palm's footprint polygon in the wrist
frame, its half thickness) and the forearm (a cone along a direction with two free angles).
Parameters per frame (28): wrist rotation (rotation vector on top of the start), wrist position,
20 joint angles, 2 forearm angles.

The optimiser is Levenberg-Marquardt with forward-difference Jacobians; the residuals of all
perturbed parameter vectors (and of several starting candidates) are evaluated in one batched
torch call, which is what makes it fast on a CPU. Residuals:

- :meth:`HandFitter.fit_rgbd`: observed hand points -> model surface (robust, Cauchy),
  silhouette samples on the model's camera-facing side -> the hand mask (distance transform;
  skipped where the observed depth shows something in front, e.g. the grasped object), joint
  limits, a weak pull to a relaxed hand, and (tracking) a pull towards the previous frame;
- :meth:`HandFitter.fit_keypoints`: 21 given keypoints (an external estimator's output).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from vil_app.objects import human_hand as hh
from vil_app.rendering.camera import Intrinsics
from vil_app.threads import torch_threads

BONES: tuple[tuple[int, int], ...] = tuple((1 + 4 * f + k, 2 + 4 * f + k) for f in range(5) for k in range(3))
"""Keypoint index pairs of the 15 phalanges (thumb CMC->MCP->IP->tip, then each finger's
MCP->PIP->DIP->tip), in the order of ``human_hand.segment_radii``."""

N_PARAMS = 28


@dataclass(frozen=True)
class FitConfig:
    """Weights and iteration counts of the hand model fit."""

    iterations: int = 6
    """Levenberg-Marquardt iterations per frame when tracking (warm start)."""
    init_iterations: int = 10
    """Iterations of a fresh initialisation (all candidates in one batch)."""
    init_rolls: int = 6
    """Rolls about the arm axis tried when (re-)initialising (times two arm directions); each is
    first fitted as a rigid hand on ``init_points`` points, the best ``init_keep`` in full."""
    init_points: int = 100
    init_keep: int = 4
    max_points: int = 250
    """Observed hand points used per frame (evenly subsampled)."""
    data_scale_m: float = 0.006
    """Scale of the robust (Cauchy) loss on point-to-surface distances."""
    w_silhouette: float = 0.7
    silhouette_scale_m: float = 0.01
    occlusion_margin_m: float = 0.02
    """A model sample is occluded where the observed depth is this much in front of it."""
    w_limits: float = 30.0
    temporal_pos_m: float = 0.02
    """Tracking prior: wrist position change per frame that costs as much as one point residual
    unit (larger = weaker)."""
    temporal_rot_rad: float = 0.25
    temporal_joint_rad: float = 0.3
    joint_prior_rad: float = 1.5
    """Pull of each joint towards a relaxed open hand (std, radians)."""
    forearm_limit_rad: float = 2.6
    w_tip: float = 0.15
    """Weight of 'the observed hand reaches no farther along the arm than the model'."""
    forearm_weight: float = 0.3
    """Weight of points explained by the forearm (the hand matters; the arm is most points)."""
    thumb_down_limit: float = 0.75
    """The thumb-side axis may point down (world -z) by at most this cosine before it costs."""
    w_thumb_down: float = 3.0
    coarse_scale: float = 4.0
    """Tracking first aligns the rigid hand with the robust scales times this (wide basin)."""
    coarse_iterations: int = 3
    inlier_m: float = 0.01
    """Points closer than this to the fitted surface count as explained (confidence)."""
    threads: int = 1
    """Torch threads used while fitting (tiny tensors: one thread is fastest)."""


def _rodrigues(w: torch.Tensor) -> torch.Tensor:
    """Batched rotation vectors ``(B,3)`` -> matrices ``(B,3,3)``."""
    theta2 = (w * w).sum(-1)
    theta = torch.sqrt(theta2 + 1e-30)
    z = torch.zeros_like(w[:, 0])
    K = torch.stack(
        [torch.stack([z, -w[:, 2], w[:, 1]], -1), torch.stack([w[:, 2], z, -w[:, 0]], -1),
         torch.stack([-w[:, 1], w[:, 0], z], -1)], -2
    )
    small = theta2 < 1e-10
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta2 + 1e-30))
    eye = torch.eye(3, dtype=w.dtype).expand(len(w), 3, 3)
    return eye + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _palm_polygon(dims: hh.HandDimensions) -> tuple[np.ndarray, np.ndarray, float]:
    """The model palm's footprint in the (right-hand) wrist frame's x-y plane as half-planes
    ``A xy <= b`` (a convex polygon), and its half thickness."""
    from scipy.spatial import ConvexHull

    v = np.asarray(hh._template(dims).palm.vertices)  # the hand model's palm surface
    xy = v[:, :2]
    hull = ConvexHull(xy)
    A = hull.equations[:, :2]
    b = -hull.equations[:, 2]
    return A, b, float(np.abs(v[:, 2]).max())


def _palm_samples(A: np.ndarray, b: np.ndarray, dims: hh.HandDimensions) -> np.ndarray:
    """A grid of points inside the palm polygon (wrist frame, z = 0), silhouette samples."""
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 7), np.linspace(-0.01, 0.11, 7)), -1).reshape(-1, 2) * dims.scale
    inside = (g @ A.T - b <= -0.006 * dims.scale).all(1)
    g = g[inside]
    return np.concatenate([g, np.zeros((len(g), 1))], 1)


@dataclass
class HandState:
    """One frame's fitted hand (numpy)."""

    T_world_wrist: np.ndarray
    joints: np.ndarray
    forearm_angles: np.ndarray
    keypoints: np.ndarray
    loss: float = 0.0
    inlier_fraction: float = 0.0
    silhouette_fraction: float = 0.0

    def forearm_dir(self, side: hh.HandSide = "right") -> np.ndarray:
        return self.T_world_wrist[:3, :3] @ forearm_local_dir(self.forearm_angles, side)


def forearm_local_dir(angles: np.ndarray, side: hh.HandSide = "right") -> np.ndarray:
    """Unit wrist->elbow direction in the wrist frame: -y turned about x by ``angles[0]`` and
    then about z by ``angles[1]`` (x mirrored for a left hand)."""
    a, b = float(angles[0]), float(angles[1])
    d = np.array([np.sin(b) * np.cos(a), -np.cos(b) * np.cos(a), -np.sin(a)])
    if side == "left":
        d[0] = -d[0]
    return d


@dataclass(frozen=True, eq=False)
class _Obs:
    """Per-frame observation tensors for the RGB-D residuals."""

    P: torch.Tensor
    D: torch.Tensor
    Z: torch.Tensor
    mask: torch.Tensor
    Rcw: torch.Tensor
    tcw: torch.Tensor
    cam: torch.Tensor
    K: Intrinsics


class HandFitter:
    """Fits the hand model of a given side and size; holds precomputed geometry as tensors."""

    def __init__(self, side: hh.HandSide = "right", dims: hh.HandDimensions = hh.HandDimensions(), cfg: FitConfig = FitConfig()) -> None:
        self.side = side
        self.dims = dims
        self.cfg = cfg
        dt = torch.float32
        self.dt = dt
        self.radii = torch.as_tensor(hh.segment_radii(dims), dtype=dt)
        self.bone_a = torch.as_tensor([a for a, _ in BONES])
        self.bone_b = torch.as_tensor([b for _, b in BONES])
        A, b, half = _palm_polygon(dims)
        self.palm_A = torch.as_tensor(A, dtype=dt)
        self.palm_b = torch.as_tensor(b, dtype=dt)
        self.palm_half = half
        self.palm_sil = torch.as_tensor(_palm_samples(A, b, dims), dtype=dt)
        self.mirror = torch.as_tensor([-1.0 if side == "left" else 1.0, 1.0, 1.0], dtype=dt)
        self.fa_len = dims.forearm_length * dims.scale
        self.fa_r0, self.fa_r1 = (r * dims.scale for r in dims.forearm_radius)
        self.lower = torch.as_tensor(hh.JOINT_LOWER, dtype=dt)
        self.upper = torch.as_tensor(hh.JOINT_UPPER, dtype=dt)
        self.q_prior = torch.as_tensor(hh.preshape("open"), dtype=dt)
        self.steps = torch.as_tensor([1e-3] * 3 + [2e-4] * 3 + [2e-3] * 20 + [2e-3] * 2, dtype=dt)

    # ------------------------------------------------------------------ model geometry (batched)
    def _model(self, R0: torch.Tensor, th: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Parameters ``(B,28)`` with start rotations ``(B,3,3)`` -> R ``(B,3,3)``, t ``(B,3)``,
        keypoints ``(B,21,3)``, forearm directions ``(B,3)``."""
        R = R0 @ _rodrigues(th[:, :3])
        t = th[:, 3:6]
        T = torch.zeros(len(th), 4, 4, dtype=self.dt)
        T[:, :3, :3] = R
        T[:, :3, 3] = t
        T[:, 3, 3] = 1.0
        kp = hh.forward_kinematics_torch(T, th[:, 6:26], self.side, self.dims)
        a, b = th[:, 26], th[:, 27]
        d = torch.stack([torch.sin(b) * torch.cos(a), -torch.cos(b) * torch.cos(a), -torch.sin(a)], -1) * self.mirror
        fdir = (R @ d[:, :, None])[:, :, 0]
        return R, t, kp, fdir

    def sdf(self, P: torch.Tensor, R: torch.Tensor, t: torch.Tensor, kp: torch.Tensor, fdir: torch.Tensor,
            with_part: bool = False):
        """Signed distance ``(B,N)`` from points ``(N,3)`` (world) to B hand + forearm surfaces
        (and, with ``with_part``, whether the forearm is the nearest part)."""
        a = kp[:, self.bone_a]
        ab = kp[:, self.bone_b] - a
        ap = P[None, :, None, :] - a[:, None]
        s = ((ap * ab[:, None]).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)[:, None]).clamp(0.0, 1.0)
        d_seg = torch.linalg.norm(ap - s[..., None] * ab[:, None], dim=-1) - self.radii
        pl = torch.einsum("bnk,bkj->bnj", P[None] - t[:, None], R) * self.mirror
        e = (pl[..., :2] @ self.palm_A.T - self.palm_b).max(-1).values
        dz = pl[..., 2].abs() - self.palm_half
        out = torch.stack([e, dz], -1)
        d_palm = torch.linalg.norm(out.clamp_min(0.0), dim=-1) + out.max(-1).values.clamp_max(0.0)
        start = t + fdir * 0.004
        sp = P[None] - start[:, None]
        u = (sp * fdir[:, None]).sum(-1).clamp(0.0, self.fa_len)
        r = self.fa_r0 + (self.fa_r1 - self.fa_r0) * u / self.fa_len
        d_fa = torch.linalg.norm(sp - u[..., None] * fdir[:, None], dim=-1) - r
        d_hand = torch.minimum(d_seg.min(-1).values, d_palm)
        if with_part:
            return torch.minimum(d_hand, d_fa), d_fa < d_hand
        return torch.minimum(d_hand, d_fa)

    def _surface_samples(self, R: torch.Tensor, t: torch.Tensor, kp: torch.Tensor, fdir: torch.Tensor, cam: torch.Tensor) -> torch.Tensor:
        """Points ``(B,S,3)`` on the camera-facing side of each model: bone axes, palm plane and
        forearm axis moved towards the camera by their radius."""
        s = torch.linspace(0.2, 1.0, 3, dtype=self.dt)
        a = kp[:, self.bone_a]
        b = kp[:, self.bone_b]
        axis = (a[:, :, None] + s[None, None, :, None] * (b - a)[:, :, None]).reshape(len(kp), -1, 3)
        rad = self.radii[:, None].expand(-1, 3).reshape(-1)
        palm = torch.einsum("sk,bjk->bsj", self.palm_sil * self.mirror, R) + t[:, None]
        u = torch.linspace(0.03, self.fa_len * 0.9, 8, dtype=self.dt)
        fa = t[:, None] + u[None, :, None] * fdir[:, None]
        fr = self.fa_r0 + (self.fa_r1 - self.fa_r0) * u / self.fa_len
        pts = torch.cat([axis, palm, fa], 1)
        r = torch.cat([rad, torch.full((self.palm_sil.shape[0],), self.palm_half, dtype=self.dt), fr])
        v = cam - pts
        v = v / torch.linalg.norm(v, dim=-1, keepdim=True)
        return pts + r[None, :, None] * v

    # ------------------------------------------------------------------ residuals
    def _project(self, obs: _Obs, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        pc = pts @ obs.Rcw.T + obs.tcw
        z = pc[..., 2].clamp_min(0.05)
        u = obs.K.fx * pc[..., 0] / z + obs.K.cx
        v = obs.K.fy * pc[..., 1] / z + obs.K.cy
        return u, v, z

    def _visibility(self, obs: _Obs, R0: torch.Tensor, th: torch.Tensor) -> torch.Tensor:
        """Which silhouette samples of each model are inside the image and not occluded."""
        R, t, kp, fdir = self._model(R0, th)
        u, v, z = self._project(obs, self._surface_samples(R, t, kp, fdir, obs.cam))
        H, W = obs.mask.shape
        inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        ui = u.round().long().clamp(0, W - 1)
        vi = v.round().long().clamp(0, H - 1)
        occluded = obs.Z[vi, ui] < z - self.cfg.occlusion_margin_m
        return inside & ~occluded

    def _residuals_rgbd(self, obs: _Obs, R0: torch.Tensor, th: torch.Tensor, vis: torch.Tensor,
                        prior: torch.Tensor | None, scale: float = 1.0) -> torch.Tensor:
        cfg = self.cfg
        R, t, kp, fdir = self._model(R0, th)
        d, on_fa = self.sdf(obs.P, R, t, kp, fdir, with_part=True)
        d = d / (cfg.data_scale_m * scale)
        w = torch.where(on_fa, cfg.forearm_weight, 1.0)
        r_data = torch.sign(d) * torch.sqrt(w * torch.log1p(d * d)) / np.sqrt(obs.P.shape[0])
        u, v, z = self._project(obs, self._surface_samples(R, t, kp, fdir, obs.cam))
        H, W = obs.mask.shape
        dpx = _bilinear(obs.D, u.clamp(0, W - 1), v.clamp(0, H - 1))
        dm = dpx * z / obs.K.fx / (cfg.silhouette_scale_m * scale)
        nvis = vis.sum(-1, keepdim=True).clamp_min(1).to(self.dt)
        r_sil = vis.to(self.dt) * torch.sqrt(torch.log1p(dm * dm)) * np.sqrt(cfg.w_silhouette) / torch.sqrt(nvis)
        # forearm rotation range: a right hand's thumb side (+x; -x for a left hand) does not point
        # (nearly) straight down (beyond pronation); breaks the palm-front/back ambiguity
        xs = R[:, :, 0] * self.mirror[0]
        r_pro = torch.relu(-xs[:, 2:3] - cfg.thumb_down_limit) * cfg.w_thumb_down
        # the observed hand must not reach farther from the elbow than the model's hand does
        a = -fdir
        obs_tip = torch.quantile(obs.P @ a.T, 0.98, dim=0)
        bones = kp[:, self.bone_b]
        model_tip = ((bones * a[:, None]).sum(-1) + self.radii[None]).max(-1).values
        r_tip = (torch.relu(obs_tip - model_tip) / cfg.data_scale_m * cfg.w_tip)[:, None]
        return torch.cat([r_data, r_sil, r_pro, r_tip, self._residuals_prior(th, prior)], -1)

    def _residuals_prior(self, th: torch.Tensor, prior: torch.Tensor | None) -> torch.Tensor:
        cfg = self.cfg
        q = th[:, 6:26]
        lim = (torch.relu(self.lower - q) + torch.relu(q - self.upper)) * np.sqrt(cfg.w_limits) / 0.05
        fl = torch.relu(th[:, 26:28].abs() - cfg.forearm_limit_rad) * np.sqrt(cfg.w_limits) / 0.05
        jp = (q - self.q_prior) / cfg.joint_prior_rad * 0.05
        parts = [lim, fl, jp]
        if prior is not None:
            parts += [
                th[:, :3] / cfg.temporal_rot_rad * 0.1,
                (th[:, 3:6] - prior[:, 3:6]) / cfg.temporal_pos_m * 0.1,
                (q - prior[:, 6:26]) / cfg.temporal_joint_rad * 0.1,
            ]
        return torch.cat(parts, -1)

    # ------------------------------------------------------------------ Levenberg-Marquardt
    def _lm(self, R0: torch.Tensor, th: torch.Tensor, residuals, iterations: int,
            active: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched LM over C candidates: ``R0 (C,3,3)``, ``th (C,28)``; ``residuals(R, th)``
        evaluates rows of parameter vectors (grouped by candidate). Only the ``active``
        parameters move. Returns the refined parameters and final costs (C,)."""
        C, n_all = th.shape
        act = torch.arange(n_all) if active is None else torch.as_tensor(active)
        n = len(act)
        lam = torch.full((C,), 1e-3, dtype=self.dt)
        eye = torch.eye(n, dtype=self.dt)
        steps = self.steps[act]
        basis = torch.zeros(n + 1, n_all, dtype=self.dt)
        basis[torch.arange(1, n + 1), act] = steps
        th = th.clone()
        cost = None
        for _ in range(iterations):
            pert = th[:, None, :] + basis[None]
            Rr = R0[:, None].expand(C, n + 1, 3, 3).reshape(-1, 3, 3)
            r = residuals(Rr, pert.reshape(-1, n_all)).reshape(C, n + 1, -1)
            r0 = r[:, 0]
            J = (r[:, 1:] - r0[:, None]).transpose(1, 2) / steps
            cost = (r0 * r0).sum(-1)
            JtJ = J.transpose(1, 2) @ J
            g = J.transpose(1, 2) @ r0[..., None]
            diag = torch.diagonal(JtJ, dim1=1, dim2=2).clamp_min(1e-9)
            ok = torch.zeros(C, dtype=torch.bool)
            new_th = th.clone()
            for _trial in range(4):
                A = JtJ + lam[:, None, None] * (torch.diag_embed(diag) + 1e-9 * eye)
                delta = -torch.linalg.solve(A, g)[..., 0]
                cand = th.clone()
                cand[:, act] = th[:, act] + delta
                rc = residuals(R0, cand)
                cc = (rc * rc).sum(-1)
                better = (cc < cost) & ~ok
                new_th[better] = cand[better]
                ok = ok | better
                lam = torch.where(better, lam * 0.3, torch.where(ok, lam, lam * 10.0))
                if bool(ok.all()):
                    break
            th = new_th
            cost = torch.where(ok, (residuals(R0, th) ** 2).sum(-1), cost)
        if cost is None:
            cost = (residuals(R0, th) ** 2).sum(-1)
        return th, cost

    def observation(self, points: np.ndarray, mask: np.ndarray, depth: np.ndarray, K: Intrinsics,
                    T_world_cam: np.ndarray, dist_outside: np.ndarray, max_points: int | None = None) -> _Obs:
        """Tensors of one frame; ``points`` are evenly thinned to ``max_points``."""
        dt = self.dt
        Tcw = np.linalg.inv(T_world_cam)
        n = self.cfg.max_points if max_points is None else max_points
        if len(points) > n:
            points = points[np.linspace(0, len(points) - 1, n).astype(int)]
        return _Obs(
            P=torch.as_tensor(points, dtype=dt),
            D=torch.as_tensor(dist_outside, dtype=dt),
            Z=torch.as_tensor(np.where(np.isfinite(depth) & (depth > 0), depth, np.inf), dtype=dt),
            mask=torch.as_tensor(mask),
            Rcw=torch.as_tensor(Tcw[:3, :3], dtype=dt),
            tcw=torch.as_tensor(Tcw[:3, 3], dtype=dt),
            cam=torch.as_tensor(T_world_cam[:3, 3], dtype=dt),
            K=K,
        )

    def fit_rgbd(self, inits: list[HandState], obs: _Obs, iterations: int, temporal: bool,
                 rigid_only: bool = False, scale: float = 1.0) -> list[HandState]:
        """Refine each start in ``inits`` (batched) to the observation; with ``temporal`` the
        starts are also priors (tracking); ``rigid_only`` moves only the wrist pose and forearm."""
        with torch_threads(self.cfg.threads), torch.no_grad():
            R0 = torch.as_tensor(np.stack([s.T_world_wrist[:3, :3] for s in inits]), dtype=self.dt)
            th = torch.as_tensor(np.stack([_theta(s) for s in inits]), dtype=self.dt)
            priors = th.clone() if temporal else None
            C = len(inits)
            vis = self._visibility(obs, R0, th)

            def residuals(Rr: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
                reps = len(tt) // C
                pr = None if priors is None else priors.repeat_interleave(reps, 0)
                return self._residuals_rgbd(obs, Rr, tt, vis.repeat_interleave(reps, 0), pr, scale)

            active = np.r_[0:6, 26:28] if rigid_only else None
            th, cost = self._lm(R0, th, residuals, iterations, active)
            R, t, kp, fdir = self._model(R0, th)
            d = self.sdf(obs.P, R, t, kp, fdir)
            vis2 = self._visibility(obs, R0, th)
            u, v, _ = self._project(obs, self._surface_samples(R, t, kp, fdir, obs.cam))
            H, W = obs.mask.shape
            uu = u.round().long().clamp(0, W - 1)
            vv = v.round().long().clamp(0, H - 1)
            on = obs.D[vv, uu] < 1.5
            n_hand = 45 + self.palm_sil.shape[0]  # bone and palm samples; the forearm's come last
            vh = vis2[:, :n_hand]
            sil = (on[:, :n_hand] & vh).sum(-1).to(self.dt) / vh.sum(-1).clamp_min(1).to(self.dt)
            near = d[:, :].abs() < self.cfg.inlier_m
            inl = near.to(self.dt).mean(-1)
            out = []
            for i in range(C):
                T = np.eye(4)
                T[:3, :3] = R[i].numpy()
                T[:3, 3] = t[i].numpy()
                out.append(HandState(T, th[i, 6:26].numpy().copy(), th[i, 26:28].numpy().copy(), kp[i].numpy().copy(),
                                     loss=float(cost[i]), inlier_fraction=float(inl[i]), silhouette_fraction=float(sil[i])))
            return out

    def fit_keypoints(self, init: HandState, keypoints: np.ndarray, iterations: int = 12) -> HandState:
        """Fit wrist pose and joints to 21 given keypoints (world frame)."""
        with torch_threads(self.cfg.threads), torch.no_grad():
            target = torch.as_tensor(keypoints, dtype=self.dt)
            R0 = torch.as_tensor(init.T_world_wrist[:3, :3], dtype=self.dt)[None]
            th = torch.as_tensor(_theta(init), dtype=self.dt)[None]

            def residuals(Rr: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
                _, _, kp, _ = self._model(Rr, tt)
                r = ((kp - target) / 0.005).reshape(len(tt), -1)
                return torch.cat([r, self._residuals_prior(tt, None)], -1)

            th, _ = self._lm(R0, th, residuals, iterations)
            R, t, kp, _ = self._model(R0, th)
            T = np.eye(4)
            T[:3, :3] = R[0].numpy()
            T[:3, 3] = t[0].numpy()
            err = float(torch.linalg.norm(kp[0] - target, dim=1).mean())
            return HandState(T, th[0, 6:26].numpy().copy(), init.forearm_angles.copy(), kp[0].numpy().copy(),
                             loss=err, inlier_fraction=1.0, silhouette_fraction=1.0)

    def sdf_state(self, points: np.ndarray, state: HandState) -> np.ndarray:
        """Signed distance of world points to a fitted state's hand + forearm surface."""
        with torch_threads(self.cfg.threads), torch.no_grad():
            R = torch.as_tensor(state.T_world_wrist[:3, :3], dtype=self.dt)[None]
            t = torch.as_tensor(state.T_world_wrist[:3, 3], dtype=self.dt)[None]
            kp = torch.as_tensor(state.keypoints, dtype=self.dt)[None]
            fd = torch.as_tensor(state.forearm_dir(self.side), dtype=self.dt)[None]
            return self.sdf(torch.as_tensor(points, dtype=self.dt), R, t, kp, fd)[0].numpy()


def _theta(s: HandState) -> np.ndarray:
    th = np.zeros(N_PARAMS)
    th[3:6] = s.T_world_wrist[:3, 3]
    th[6:26] = s.joints
    th[26:28] = s.forearm_angles
    return th


def _bilinear(img: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    H, W = img.shape
    u0 = u.floor().clamp(0, W - 2)
    v0 = v.floor().clamp(0, H - 2)
    du = u - u0
    dv = v - v0
    u0i, v0i = u0.long(), v0.long()
    a = img[v0i, u0i]
    b = img[v0i, u0i + 1]
    c = img[v0i + 1, u0i]
    d = img[v0i + 1, u0i + 1]
    return (a * (1 - du) + b * du) * (1 - dv) + (c * (1 - du) + d * du) * dv


def forearm_angles_for(R_world_wrist: np.ndarray, d_world: np.ndarray, side: hh.HandSide = "right") -> np.ndarray:
    """The two forearm angles (see :func:`forearm_local_dir`) of a world wrist->elbow direction."""
    d = R_world_wrist.T @ (d_world / np.linalg.norm(d_world))
    if side == "left":
        d = d * np.array([-1.0, 1.0, 1.0])
    a = -np.arcsin(np.clip(d[2], -1.0, 1.0))
    b = np.arctan2(d[0], -d[1])
    return np.array([a, b])


def initial_states(points: np.ndarray, axis: np.ndarray, n_rolls: int, side: hh.HandSide,
                   dims: hh.HandDimensions, both_directions: bool = True,
                   wrist_offsets: tuple[float, ...] = (0.11, 0.15, 0.19)) -> list[HandState]:
    """Candidate hand states for a fresh start from the hand/arm points and their principal
    ``axis``: for each direction of the axis, the hand is the end part (points within 16 cm of
    the far end), its own principal axis gives the finger direction +y, the wrist sits 15 cm
    behind the tip, the forearm points from the wrist to the rest of the arm; rolls about +y."""
    out = []
    q = hh.preshape("open")
    P = np.asarray(points, np.float64)
    c = P.mean(0)
    for sgn in ((1.0, -1.0) if both_directions else (1.0,)):
        ax = sgn * axis / np.linalg.norm(axis)
        proj = (P - c) @ ax
        tip = c + ax * np.percentile(proj, 99)
        dist_tip = np.linalg.norm(P - tip, axis=1)
        H = P[dist_tip < 0.16 * dims.scale]
        y = ax
        if len(H) >= 10:
            ch = H.mean(0)
            _, _, vt = np.linalg.svd(H - ch, full_matrices=False)
            y = vt[0] if vt[0] @ ax > 0 else -vt[0]
        rest = P[dist_tip > 0.22 * dims.scale]
        ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x0 = np.cross(y, ref)
        x0 /= np.linalg.norm(x0)
        z0 = np.cross(x0, y)
        for k, off in ((k, off) for off in wrist_offsets for k in range(n_rolls)):
            wrist = tip - off * dims.scale * y
            fdir = (rest.mean(0) - wrist) if len(rest) >= 10 else -y
            fdir = fdir / max(np.linalg.norm(fdir), 1e-9)
            a = 2 * np.pi * k / n_rolls
            x = np.cos(a) * x0 + np.sin(a) * z0
            z = np.cross(x, y)
            T = np.eye(4)
            T[:3, :3] = np.stack([x, y, z], 1)
            T[:3, 3] = wrist
            fa = np.clip(forearm_angles_for(T[:3, :3], fdir, side), -1.5, 1.5)
            out.append(HandState(T, q.copy(), fa, hh.forward_kinematics(T, q, side, dims)))
    return out
