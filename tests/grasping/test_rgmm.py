"""Riemannian GMM on R^3 x S^3: manifold maps, fit/sample round trip, q/-q, BIC, determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, matrix_to_quat_wxyz, rotation_angle_deg, rotvec_to_matrix
from vil_app.grasping import rgmm
from vil_app.grasping.rgmm import RGMM, fit


def _cluster(rng: np.random.Generator, n: int, centre: np.ndarray, rotvec: np.ndarray,
             pos_std: float, rot_std: float) -> np.ndarray:
    R0 = rotvec_to_matrix(rotvec)
    out = np.zeros((n, 4, 4))
    for i in range(n):
        dR = rotvec_to_matrix(rng.normal(0.0, rot_std, 3))
        out[i] = make_T(R0 @ dR, centre + rng.normal(0.0, pos_std, 3))
    return out


def _two_clusters(seed: int = 0, n: int = 60) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = _cluster(rng, n, np.array([0.05, 0.0, 0.08]), np.array([0.0, 0.0, 0.0]), 0.004, 0.05)
    b = _cluster(rng, n, np.array([-0.06, 0.0, 0.12]), np.array([0.0, 2.5, 0.0]), 0.004, 0.05)
    return np.concatenate([a, b])


def test_exp_log_inverse_and_hemisphere() -> None:
    rng = np.random.default_rng(1)
    mean = np.concatenate([[0.1, -0.2, 0.3], rgmm.canonical_quat(rng.normal(size=4))])
    u = rng.normal(0.0, 0.4, (50, 6))
    # Log is the inverse of Exp inside the injectivity radius pi/2 of RP^3 = S^3 / {q, -q}.
    n = np.linalg.norm(u[:, 3:], axis=1, keepdims=True)
    u[:, 3:] *= np.minimum(1.0, 1.5 / n)
    pos, quat = rgmm.exp_map(mean, u)
    back = rgmm.log_map(mean, pos, quat)
    np.testing.assert_allclose(back, u, atol=1e-10)
    np.testing.assert_allclose(rgmm.log_map(mean, pos, -quat), u, atol=1e-10)
    # Geodesic distance on S^3 is half the rotation angle.
    R = rgmm.quat_wxyz_to_matrix(quat)
    R0 = rgmm.quat_wxyz_to_matrix(mean[3:])
    ang = np.radians(rotation_angle_deg(R0[None], R))
    np.testing.assert_allclose(np.linalg.norm(back[:, 3:], axis=1), ang / 2.0, atol=1e-8)


def test_fit_sample_round_trip_on_s3(tmp_path: Path) -> None:
    poses = _two_clusters()
    model = fit(poses, k_range=(1, 4), seed=0)
    assert model.n_components == 2
    samples = model.sample(4000, np.random.default_rng(3))
    assert samples.shape == (4000, 4, 4)
    Rs = samples[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", Rs, Rs), np.broadcast_to(np.eye(3), Rs.shape), atol=1e-9)
    # Refitting the model's own samples recovers its weights, means and covariances.
    refit = fit(samples, k_range=(2, 2), seed=1)
    order = [int(np.argmin(np.linalg.norm(refit.means_pos - m, axis=1))) for m in model.means_pos]
    np.testing.assert_allclose(refit.weights[order], model.weights, atol=0.04)
    np.testing.assert_allclose(refit.means_pos[order], model.means_pos, atol=1.5e-3)
    for i, j in enumerate(order):
        ang = rotation_angle_deg(
            rgmm.quat_wxyz_to_matrix(refit.means_quat_wxyz[j]), rgmm.quat_wxyz_to_matrix(model.means_quat_wxyz[i])
        )
        assert ang < 2.0
        np.testing.assert_allclose(refit.covariances[j], model.covariances[i], atol=0.25 * np.abs(model.covariances[i]).max())
    # Samples are more likely than far-away poses.
    far = _cluster(np.random.default_rng(9), 20, np.array([0.5, 0.5, 0.5]), np.array([1.5, 0.0, 0.0]), 0.01, 0.1)
    assert model.log_prob(samples[:200]).mean() > model.log_prob(far).max() + 20.0
    # save / load
    path = tmp_path / "gmm.npz"
    model.save(path)
    loaded = RGMM.load(path)
    np.testing.assert_array_equal(loaded.means, model.means)
    np.testing.assert_array_equal(loaded.covariances, model.covariances)
    np.testing.assert_array_equal(loaded.weights, model.weights)
    assert loaded.bic == model.bic


def test_q_and_minus_q_same_log_prob_and_fit() -> None:
    poses = _two_clusters(seed=2, n=30)
    model = fit(poses, k_range=(1, 3), seed=0)
    pos, quat = rgmm.poses_to_pos_quat(poses)
    lp_plus = rgmm._logsumexp(
        rgmm._component_log_probs(pos, quat, model.weights, model.means, model.covariances), 1)
    lp_minus = rgmm._logsumexp(
        rgmm._component_log_probs(pos, -quat, model.weights, model.means, model.covariances), 1)
    np.testing.assert_allclose(lp_plus, lp_minus, rtol=0, atol=1e-10)
    np.testing.assert_allclose(model.log_prob(poses), lp_plus, atol=1e-10)
    # A cluster straddling w = 0 (rotations near 180 deg, both quaternion signs in the data)
    # is one component with a small rotation spread, not two.
    rng = np.random.default_rng(5)
    straddle = _cluster(rng, 80, np.zeros(3), np.array([np.pi, 0.0, 0.0]), 0.002, 0.08)
    q = matrix_to_quat_wxyz(straddle[:, :3, :3])
    assert (q[:, 0] > 0).any() and (q[:, 0] < 0).any()
    m = fit(straddle, k_range=(1, 3), seed=0)
    assert m.n_components == 1
    assert np.sqrt(np.trace(m.covariances[0][3:, 3:])) < 0.1


def test_bic_picks_two_components() -> None:
    model = fit(_two_clusters(seed=4), k_range=(1, 5), seed=0)
    assert model.n_components == 2
    assert min(model.bic, key=model.bic.get) == 2
    assert set(model.bic) == {1, 2, 3, 4, 5}
    np.testing.assert_allclose(np.sort(model.weights), [0.5, 0.5], atol=0.02)
    single = fit(_two_clusters(seed=4)[:60], k_range=(1, 4), seed=0)
    assert single.n_components == 1


def test_deterministic_bit_identical() -> None:
    poses = _two_clusters(seed=6, n=40)
    a = fit(poses, k_range=(1, 4), seed=11)
    b = fit(poses, k_range=(1, 4), seed=11)
    assert a.means.tobytes() == b.means.tobytes()
    assert a.covariances.tobytes() == b.covariances.tobytes()
    assert a.weights.tobytes() == b.weights.tobytes()
    sa = a.sample(10, np.random.default_rng(0))
    sb = b.sample(10, np.random.default_rng(0))
    assert sa.tobytes() == sb.tobytes()


def test_small_sets_and_truncation() -> None:
    rng = np.random.default_rng(7)
    few = _cluster(rng, 8, np.zeros(3), np.zeros(3), 0.01, 0.2)
    m = fit(few, k_range=(1, 4), seed=0)
    assert m.n_components == 1 and set(m.bic) == {1}
    # Variance floor: identical poses still give a proper Gaussian.
    same = np.repeat(few[:1], 5, axis=0)
    ms = fit(same, k_range=(1, 2), seed=0)
    assert np.all(np.linalg.eigvalsh(ms.covariances[0]) >= 1e-6 - 1e-12)
    # Truncated samples stay within the chi-square radius.
    S = m.sample(500, np.random.default_rng(1), truncate=0.5)
    pos, quat = rgmm.poses_to_pos_quat(S)
    u = rgmm.log_map(m.means[0], pos, quat)
    maha = np.einsum("ni,ij,nj->n", u, np.linalg.inv(m.covariances[0]), u)
    from scipy.stats import chi2

    assert maha.max() <= chi2.ppf(0.5, 6) + 1e-6
    full = m.sample(500, np.random.default_rng(1))
    pos_f, quat_f = rgmm.poses_to_pos_quat(full)
    uf = rgmm.log_map(m.means[0], pos_f, quat_f)
    assert np.einsum("ni,ij,nj->n", uf, np.linalg.inv(m.covariances[0]), uf).max() > chi2.ppf(0.5, 6)
    with pytest.raises(VilError):
        m.sample(3, np.random.default_rng(0), truncate=1.5)


def test_bad_input() -> None:
    with pytest.raises(VilError):
        fit(np.eye(4)[None], k_range=(1, 2))
    with pytest.raises(VilError):
        fit(np.zeros((5, 3, 3)))
    with pytest.raises(VilError):
        RGMM.load(Path("/nonexistent/gmm.npz"))


def test_diagonal_covariance_keeps_few_tight_clusters_apart() -> None:
    """Three clusters of four grasps (a few mm / deg apart inside, far apart between): a full
    covariance cannot be afforded per cluster (k = 1 only), the diagonal one finds all three and
    its samples stay near them."""
    rng = np.random.default_rng(0)
    centres = [make_T(Rotation.from_euler("xyz", a, degrees=True).as_matrix(), t) for a, t in
               (([0, 0, 0], [0.07, 0.0, 0.01]), ([180, 0, 90], [0.0, 0.06, 0.03]), ([180, 0, -45], [-0.04, -0.04, 0.03]))]
    poses = np.stack([c @ make_T(Rotation.from_rotvec(rng.normal(0, 0.03, 3)).as_matrix(), rng.normal(0, 0.002, 3))
                      for c in centres for _ in range(4)])
    floor = (0.002**2, np.radians(1.0) ** 2)  # learn's GmmConfig floor: 2 mm, 2 deg
    full = fit(poses, (1, 4), seed=0, min_points_per_component=3, covariance="full", min_variance=floor)
    diag = fit(poses, (1, 4), seed=0, min_points_per_component=3, covariance="diag", min_variance=floor)
    assert full.n_components < 3
    assert diag.n_components == 3
    samples = diag.sample(60, np.random.default_rng(1))
    d = np.min([np.linalg.norm(samples[:, :3, 3] - c[:3, 3], axis=1) for c in centres], axis=0)
    assert np.all(d < 0.02)
    with pytest.raises(VilError):
        fit(poses, (1, 2), covariance="spherical")
