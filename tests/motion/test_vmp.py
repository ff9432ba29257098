"""Via-point movement primitive: fit, reproduce, adapt, several demos, save/load."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vil_app.errors import VilError
from vil_app.motion.vmp import VMP, ViaPoint, VMPConfig, phases_for


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _reach_grasp_lift(n: int = 90, offset: np.ndarray | None = None) -> np.ndarray:
    """A hand-like motion: reach, pause (grasp), lift and transport, with a turning wrist."""
    t = np.linspace(0.0, 1.0, n)
    p0, pg, p1 = np.array([0.4, -0.3, 0.2]), np.array([0.6, 0.0, 0.05]), np.array([0.5, 0.2, 0.2])
    P = np.zeros((n, 3))
    for i, s in enumerate(t):
        if s < 0.4:
            P[i] = p0 + (pg - p0) * _min_jerk(s / 0.4)
        elif s < 0.5:
            P[i] = pg
        else:
            u = (s - 0.5) / 0.5
            P[i] = pg + (p1 - pg) * _min_jerk(u) + np.array([0, 0, 0.1]) * np.sin(np.pi * u)
    if offset is not None:
        P = P + offset[None, :] * t[:, None]
    rv = np.stack([np.zeros(n), 0.5 * _min_jerk(t), 1.2 * np.sin(np.pi * t)], axis=1)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rv).as_matrix()
    T[:, :3, 3] = P
    return T


def _rot_err_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_matrix(A[..., :3, :3]).inv() * Rotation.from_matrix(B[..., :3, :3])).magnitude())


def test_reproduces_demo() -> None:
    T = _reach_grasp_lift()
    vmp = VMP.fit([T])
    Y = vmp.rollout(len(T))
    rmse = np.sqrt(((Y[:, :3, 3] - T[:, :3, 3]) ** 2).sum(1).mean())
    assert rmse < 0.005
    assert _rot_err_deg(Y, T).max() < 2.0
    # start and goal are anchors: exact
    assert np.allclose(Y[0], T[0], atol=1e-9) and np.allclose(Y[-1], T[-1], atol=1e-9)


def test_wider_kernels_fit_worse() -> None:
    T = _reach_grasp_lift()
    e = []
    for sigma in (0.3, 0.05):
        Y = VMP.fit([T], cfg=VMPConfig(sigma=sigma)).rollout(len(T))
        e.append(np.sqrt(((Y[:, :3, 3] - T[:, :3, 3]) ** 2).sum(1).mean()))
    assert e[1] < e[0]


def test_adapt_start_goal_via_point_keeps_shape() -> None:
    T = _reach_grasp_lift()
    vmp = VMP.fit([T])
    start = T[0].copy()
    start[:3, 3] += [0.1, 0.0, 0.05]
    goal = T[-1].copy()
    goal[:3, :3] = Rotation.from_rotvec([0, 0, 0.5]).as_matrix() @ goal[:3, :3]
    goal[:3, 3] += [-0.05, 0.05, 0.0]
    via = T[40].copy()
    via[:3, 3] += [0.03, -0.02, 0.01]
    via[:3, :3] = Rotation.from_rotvec([0.2, 0, 0]).as_matrix() @ via[:3, :3]
    x40 = phases_for(90)[40]
    ad = vmp.adapt(start=start, goal=goal, via_points=[ViaPoint(x40, via)])
    Y = ad.rollout(90)
    for i, M in ((0, start), (89, goal), (40, via)):
        assert np.linalg.norm(Y[i, :3, 3] - M[:3, 3]) < 1e-3
        assert _rot_err_deg(Y[i], M) < 0.1
    # shape kept: the velocity profile stays close to the demo's (differences are linear offsets)
    v_demo = np.diff(T[:, :3, 3], axis=0)
    v_new = np.diff(Y[:, :3, 3], axis=0)
    corr = np.corrcoef(np.linalg.norm(v_demo, axis=1), np.linalg.norm(v_new, axis=1))[0, 1]
    assert corr > 0.9
    # the original primitive is unchanged (frozen, adapt returns a new one)
    assert np.allclose(vmp.rollout(90)[0], T[0], atol=1e-9)


def test_several_demos_mean_covariance_and_conditioning() -> None:
    rng = np.random.default_rng(3)
    demos = [_reach_grasp_lift(offset=rng.normal(0, 0.02, 3)) for _ in range(6)]
    vmp = VMP.fit(demos)
    assert vmp.n_demos == 6
    k3 = 3 * vmp.cfg.n_kernels
    assert vmp.cov_pos.shape == (k3, k3) and np.trace(vmp.cov_pos) > 0
    # a via-point inside the distribution: conditioned and reached
    x = 0.5
    inside = vmp.rollout(np.array([x]))[0].copy()
    inside[:3, 3] += [0.003, 0.0, 0.0]
    ad = vmp.adapt(via_points=[ViaPoint(x, inside)])
    assert not np.allclose(ad.w_pos, vmp.w_pos)
    assert np.trace(ad.cov_pos) < np.trace(vmp.cov_pos)
    assert np.linalg.norm(ad.rollout(np.array([x]))[0, :3, 3] - inside[:3, 3]) < 1e-3
    # far outside: weights unchanged, still reached via the elementary trajectory
    outside = inside.copy()
    outside[:3, 3] += [0.5, 0.5, 0.0]
    ad2 = vmp.adapt(via_points=[ViaPoint(x, outside)])
    assert np.allclose(ad2.w_pos, vmp.w_pos)
    assert np.linalg.norm(ad2.rollout(np.array([x]))[0, :3, 3] - outside[:3, 3]) < 1e-3
    # sampled primitives differ but stay close to the mean
    s = vmp.sample(np.random.default_rng(0)).rollout(90)
    assert 0 < np.abs(s[:, :3, 3] - vmp.rollout(90)[:, :3, 3]).max() < 0.2


def test_valid_mask_and_save_load(tmp_path) -> None:
    T = _reach_grasp_lift()
    valid = np.ones(len(T), bool)
    valid[:5] = False
    valid[50:55] = False
    vmp = VMP.fit([T], valid=[valid], durations=[6.0])
    assert np.allclose(vmp.start, T[5])
    vmp.save(tmp_path / "vmp.npz")
    back = VMP.load(tmp_path / "vmp.npz")
    assert back.duration == 6.0
    assert np.allclose(back.rollout(50), vmp.rollout(50))


def test_bad_input() -> None:
    with pytest.raises(VilError):
        VMP.fit([])
    with pytest.raises(VilError):
        VMP.fit([np.eye(4)[None]])
    with pytest.raises(VilError):
        VMP.fit([_reach_grasp_lift()]).adapt(via_points=[ViaPoint(1.5, np.eye(4))])
