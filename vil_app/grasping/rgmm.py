"""Riemannian Gaussian mixture model on R^3 x S^3 (grasp poses), fitted by EM.

A pose is ``(p, q)``: position ``p`` in metres and unit quaternion ``q`` (wxyz). The tangent space
at a mean ``mu = (mu_p, mu_q)`` is 6-D: ``Log_mu(p, q) = (p - mu_p, log(conj(mu_q) * q))`` where the
quaternion logarithm of a unit quaternion ``(w, v)`` is ``arccos(w) v / |v|`` -- the exact
Riemannian logarithm of the unit sphere S^3 expressed in the body-fixed basis at ``mu_q``, so
its norm is the sphere's geodesic distance (half the rotation angle between the two poses).
``Exp_mu(u) = (mu_p + u_p, mu_q * (cos|u_q|, sin|u_q| u_q/|u_q|))``.

``q`` and ``-q`` are the same rotation: before every logarithm ``q`` is flipped into the
hemisphere of the base point (``<mu_q, q> >= 0``), so both signs give the same tangent vector,
the same log-likelihood and the same fit.

Each component is ``N(Log_mu_k(x); 0, Sigma_k)`` with a full 6x6 covariance. The M-step means are
weighted Karcher means (``mu <- Exp_mu(sum_n r_n Log_mu(x_n) / sum_n r_n)`` until the step is below
1e-8, at most 50 iterations); covariances come from the tangent vectors at the new mean, shrunk
towards their diagonal by ``shrinkage`` (1e-3) plus a small variance floor. Initialisation is
k-means++ seeding in the tangent metric followed by a few hard-assignment (Lloyd) steps; the
number of components is chosen by BIC over a range. Same data and seed -> bit-identical model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vil_app.errors import VilError
from vil_app.geometry.se3 import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from vil_app.io import atomic_save_npz

TANGENT_DIM = 6
KARCHER_TOL = 1e-8
KARCHER_MAX_ITER = 50
_LOG_2PI = float(np.log(2.0 * np.pi))


# ---------------------------------------------------------------------------------------------
# Quaternion / manifold helpers (wxyz, batched)
# ---------------------------------------------------------------------------------------------
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of ``(..., 4)`` wxyz quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Logarithm of unit quaternions ``(..., 4)`` -> ``(..., 3)``; ``q`` is taken with ``w >= 0``
    so that ``q`` and ``-q`` map to the same vector (norm in [0, pi/2])."""
    q = np.where(q[..., :1] < 0.0, -q, q)
    w = np.clip(q[..., 0], -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    theta = np.arctan2(s, w)
    # theta / sin(theta) -> 1 as s -> 0; use the series there to stay exact near the identity.
    small = s < 1e-12
    scale = np.where(small, 1.0, theta / np.where(small, 1.0, s))
    return v * scale[..., None]


def quat_exp(u: np.ndarray) -> np.ndarray:
    """Exponential ``(..., 3)`` -> unit quaternion ``(..., 4)`` (wxyz)."""
    n = np.linalg.norm(u, axis=-1)
    small = n < 1e-12
    sinc = np.where(small, 1.0, np.sin(n) / np.where(small, 1.0, n))
    q = np.concatenate([np.cos(n)[..., None], u * sinc[..., None]], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """The representative of ``{q, -q}`` with ``w >= 0`` (ties broken on the first non-zero
    component), normalised."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    flip = q[..., 0] < 0.0
    zero_w = q[..., 0] == 0.0
    for i in (1, 2, 3):
        flip = flip | (zero_w & (q[..., i] < 0.0))
        zero_w = zero_w & (q[..., i] == 0.0)
    return np.where(flip[..., None], -q, q)


def log_map(mean: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Tangent vectors ``(N, 6)`` of poses ``(pos (N,3), quat (N,4))`` at ``mean`` (7,)."""
    rel = quat_mul(quat_conj(mean[3:])[None, :], quat)
    return np.concatenate([pos - mean[None, :3], quat_log(rel)], axis=-1)


def exp_map(mean: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(pos (N,3), quat (N,4))`` of tangent vectors ``u (N, 6)`` at ``mean`` (7,)."""
    pos = mean[None, :3] + u[:, :3]
    quat = quat_mul(mean[None, 3:], quat_exp(u[:, 3:]))
    return pos, quat


def poses_to_pos_quat(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 4, 4)`` transforms -> positions ``(N, 3)`` and canonical quaternions ``(N, 4)``."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise VilError(f"poses must be an (N, 4, 4) array of transforms, got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise VilError("poses contain NaN or infinite values")
    return poses[:, :3, 3].copy(), canonical_quat(matrix_to_quat_wxyz(poses[:, :3, :3]))


def pos_quat_to_poses(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    out = np.zeros((pos.shape[0], 4, 4))
    out[:, :3, :3] = quat_wxyz_to_matrix(quat)
    out[:, :3, 3] = pos
    out[:, 3, 3] = 1.0
    return out


def karcher_mean(
    pos: np.ndarray, quat: np.ndarray, weights: np.ndarray, init: np.ndarray
) -> np.ndarray:
    """Weighted Karcher mean (7,) on R^3 x S^3 by fixed-point iteration from ``init``."""
    w = weights / weights.sum()
    mean = init.copy()
    for _ in range(KARCHER_MAX_ITER):
        step = w @ log_map(mean, pos, quat)
        p, q = exp_map(mean, step[None, :])
        mean = np.concatenate([p[0], canonical_quat(q[0])])
        if float(np.linalg.norm(step)) < KARCHER_TOL:
            break
    return mean


def _gauss_logpdf(u: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(u; 0, cov) for tangent vectors ``u (N, 6)``."""
    L = np.linalg.cholesky(cov)
    z = np.linalg.solve(L, u.T)
    maha = np.sum(z * z, axis=0)
    logdet = 2.0 * np.sum(np.log(np.diag(L)))
    return -0.5 * (TANGENT_DIM * _LOG_2PI + logdet + maha)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.squeeze(m, axis=axis) + np.log(np.sum(np.exp(a - m), axis=axis))


# ---------------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RGMM:
    """A fitted mixture. ``means`` rows are ``[x, y, z, qw, qx, qy, qz]`` (canonical sign,
    ``qw >= 0``); ``covariances`` are 6x6 in the tangent basis ``[dp (m), log-quaternion (rad)]``.
    ``bic`` maps each tried number of components to its BIC (lower is better)."""

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    log_likelihood: float = float("nan")
    n_samples: int = 0
    bic: dict[int, float] = field(default_factory=dict)

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    @property
    def means_pos(self) -> np.ndarray:
        return self.means[:, :3]

    @property
    def means_quat_wxyz(self) -> np.ndarray:
        return self.means[:, 3:]

    def mean_poses(self) -> np.ndarray:
        """Component means as ``(K, 4, 4)`` transforms."""
        return pos_quat_to_poses(self.means[:, :3], self.means[:, 3:])

    def component_log_probs(self, poses: np.ndarray) -> np.ndarray:
        """``(N, K)``: log w_k + log N(Log_mu_k(x_n); 0, Sigma_k)."""
        pos, quat = poses_to_pos_quat(poses)
        return _component_log_probs(pos, quat, self.weights, self.means, self.covariances)

    def log_prob(self, poses: np.ndarray) -> np.ndarray:
        """Log density of each ``(N, 4, 4)`` pose (tangent-space Gaussians, per component)."""
        return _logsumexp(self.component_log_probs(poses), axis=1)

    def sample(self, n: int, rng: np.random.Generator, truncate: float | None = None) -> np.ndarray:
        """``n`` poses ``(n, 4, 4)``: component by weight, tangent vector ~ N(0, Sigma_k), Exp.
        With ``truncate`` in (0, 1) the tangent draws are restricted to the central ``truncate``
        probability mass of each Gaussian (Mahalanobis radius from the chi-square quantile,
        rejection sampling), which keeps samples in the core of the successful grasps."""
        from scipy.stats import chi2

        if truncate is not None and not 0.0 < truncate < 1.0:
            raise VilError(f"truncate must be in (0, 1), got {truncate}")
        r2 = float(chi2.ppf(truncate, TANGENT_DIM)) if truncate is not None else np.inf
        comp = rng.choice(self.n_components, size=n, p=self.weights)
        out = np.zeros((n, 4, 4))
        for k in range(self.n_components):
            idx = np.nonzero(comp == k)[0]
            if idx.size == 0:
                continue
            L = np.linalg.cholesky(self.covariances[k])
            u = np.zeros((0, TANGENT_DIM))
            while u.shape[0] < idx.size:
                z = rng.standard_normal((max(2 * (idx.size - u.shape[0]), 8), TANGENT_DIM))
                z = z[np.sum(z * z, axis=1) <= r2]
                u = np.concatenate([u, z @ L.T])
            pos, quat = exp_map(self.means[k], u[: idx.size])
            out[idx] = pos_quat_to_poses(pos, quat)
        return out

    def save(self, path: str | Path) -> None:
        """Write the parameters to an ``.npz`` file, atomically."""
        ks = np.array(sorted(self.bic), dtype=np.int64)
        atomic_save_npz(
            Path(path),
            weights=self.weights,
            means=self.means,
            covariances=self.covariances,
            log_likelihood=np.float64(self.log_likelihood),
            n_samples=np.int64(self.n_samples),
            bic_k=ks,
            bic_value=np.array([self.bic[int(k)] for k in ks], dtype=np.float64),
        )

    @staticmethod
    def load(path: str | Path) -> RGMM:
        path = Path(path)
        if not path.is_file():
            raise VilError(f"GMM file {path} does not exist; learn a skill first (vil-app learn)")
        try:
            with np.load(path) as d:
                model = RGMM(
                    weights=np.array(d["weights"], dtype=np.float64),
                    means=np.array(d["means"], dtype=np.float64),
                    covariances=np.array(d["covariances"], dtype=np.float64),
                    log_likelihood=float(d["log_likelihood"]),
                    n_samples=int(d["n_samples"]),
                    bic={int(k): float(v) for k, v in zip(d["bic_k"], d["bic_value"])},
                )
        except (KeyError, ValueError, OSError) as e:
            raise VilError(f"GMM file {path} is not a valid RGMM npz ({e}); re-run vil-app learn") from None
        k = model.weights.shape[0]
        if model.means.shape != (k, 7) or model.covariances.shape != (k, 6, 6):
            raise VilError(f"GMM file {path} has inconsistent shapes; re-run vil-app learn")
        return model


def _component_log_probs(
    pos: np.ndarray, quat: np.ndarray, weights: np.ndarray, means: np.ndarray, covs: np.ndarray
) -> np.ndarray:
    out = np.empty((pos.shape[0], weights.shape[0]))
    with np.errstate(divide="ignore"):
        logw = np.log(weights)
    for k in range(weights.shape[0]):
        out[:, k] = logw[k] + _gauss_logpdf(log_map(means[k], pos, quat), covs[k])
    return out


def _covariance(u: np.ndarray, r: np.ndarray, shrinkage: float, min_variance: np.ndarray) -> np.ndarray:
    """Weighted tangent covariance, shrunk towards its diagonal, plus a per-axis variance floor
    (position block, rotation block)."""
    w = r / r.sum()
    cov = (u * w[:, None]).T @ u
    cov = 0.5 * (cov + cov.T)
    cov = (1.0 - shrinkage) * cov + shrinkage * np.diag(np.diag(cov))
    return cov + np.diag(min_variance)


def _scaled_sq_dist(mean: np.ndarray, pos: np.ndarray, quat: np.ndarray, scale: np.ndarray) -> np.ndarray:
    u = log_map(mean, pos, quat) / scale
    return np.sum(u * u, axis=1)


def _init_means(
    pos: np.ndarray, quat: np.ndarray, k: int, rng: np.random.Generator, lloyd_iters: int
) -> tuple[np.ndarray, np.ndarray]:
    """k-means++ seeding in the block-normalised tangent metric, then Lloyd steps with Karcher
    means. Returns means (k, 7) and hard labels (N,)."""
    n = pos.shape[0]
    data = np.concatenate([pos, quat], axis=1)
    # Normalise the position and rotation blocks by their spread so neither dominates.
    ref = karcher_mean(pos, quat, np.ones(n), data[0])
    u = log_map(ref, pos, quat)
    sp = max(float(np.sqrt(np.mean(np.sum(u[:, :3] ** 2, axis=1)))), 1e-6)
    sr = max(float(np.sqrt(np.mean(np.sum(u[:, 3:] ** 2, axis=1)))), 1e-6)
    scale = np.array([sp, sp, sp, sr, sr, sr])

    centres = [data[int(rng.integers(n))]]
    d2 = _scaled_sq_dist(centres[0], pos, quat, scale)
    for _ in range(1, k):
        total = float(d2.sum())
        if total <= 0.0:
            idx = int(rng.integers(n))
        else:
            idx = int(rng.choice(n, p=d2 / total))
        centres.append(data[idx])
        d2 = np.minimum(d2, _scaled_sq_dist(centres[-1], pos, quat, scale))
    means = np.stack(centres)
    labels = np.full(n, -1, dtype=np.int64)
    for _ in range(lloyd_iters):
        dist = np.stack([_scaled_sq_dist(m, pos, quat, scale) for m in means], axis=1)
        new = np.argmin(dist, axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            members = labels == j
            if members.any():
                means[j] = karcher_mean(pos[members], quat[members], np.ones(int(members.sum())), means[j])
    return means, labels


def _n_params(k: int, diagonal: bool = False) -> int:
    n_cov = TANGENT_DIM if diagonal else TANGENT_DIM * (TANGENT_DIM + 1) // 2
    return (k - 1) + k * (TANGENT_DIM + n_cov)


def fit_k(
    pos: np.ndarray,
    quat: np.ndarray,
    k: int,
    rng: np.random.Generator,
    max_iter: int = 100,
    tol: float = 1e-8,
    shrinkage: float = 1e-3,
    min_variance: tuple[float, float] = (1e-6, 1e-5),
    lloyd_iters: int = 10,
) -> RGMM:
    """EM for a fixed number of components ``k`` on positions (N,3) and quaternions (N,4).
    ``min_variance``: the variance floor of the position (m^2) and rotation-tangent (rad^2)
    axes, about 1 mm and 0.36 deg of rotation (0.0032 rad on S^3 is half of it)."""
    n = pos.shape[0]
    min_var = np.array([min_variance[0]] * 3 + [min_variance[1]] * 3, dtype=np.float64)
    means, labels = _init_means(pos, quat, k, rng, lloyd_iters)
    covs = np.empty((k, TANGENT_DIM, TANGENT_DIM))
    weights = np.empty(k)
    for j in range(k):
        members = labels == j
        r = members.astype(np.float64) if members.any() else np.ones(n)
        covs[j] = _covariance(log_map(means[j], pos, quat), r + 1e-12, shrinkage, min_var)
        weights[j] = max(float(members.sum()), 1.0)
    weights /= weights.sum()

    prev = -np.inf
    ll = -np.inf
    for _ in range(max_iter):
        lp = _component_log_probs(pos, quat, weights, means, covs)
        norm = _logsumexp(lp, axis=1)
        ll = float(norm.sum())
        resp = np.exp(lp - norm[:, None])
        nk = resp.sum(axis=0)
        for j in range(k):
            if nk[j] < 1e-10:
                continue  # an empty component keeps its parameters (its weight goes to ~0)
            means[j] = karcher_mean(pos, quat, resp[:, j], means[j])
            covs[j] = _covariance(log_map(means[j], pos, quat), resp[:, j], shrinkage, min_var)
        weights = nk / nk.sum()
        if abs(ll - prev) <= tol * max(1.0, abs(ll)):
            break
        prev = ll
    # Final likelihood under the final parameters.
    ll = float(_logsumexp(_component_log_probs(pos, quat, weights, means, covs), axis=1).sum())
    return RGMM(weights=weights, means=means, covariances=covs, log_likelihood=ll, n_samples=n)


def bic_score(model: RGMM, diagonal: bool = False) -> float:
    """Bayesian information criterion: -2 log L + (#free parameters) log N."""
    return -2.0 * model.log_likelihood + _n_params(model.n_components, diagonal) * float(np.log(model.n_samples))


def fit(
    poses: np.ndarray,
    k_range: tuple[int, int] | range | list[int] = (1, 6),
    seed: int = 0,
    n_init: int = 3,
    max_iter: int = 100,
    shrinkage: float = 1e-3,
    min_variance: tuple[float, float] = (1e-6, 1e-5),
    min_points_per_component: int = TANGENT_DIM + 1,
    covariance: str = "full",
) -> RGMM:
    """Fit RGMMs with every number of components in ``k_range`` (a ``(lo, hi)`` inclusive pair
    or an iterable of ints), ``n_init`` seeded restarts each, and return the one with the lowest
    BIC (its ``bic`` field lists all). Only ``k`` with at least ``min_points_per_component``
    poses per component are tried (fewer cannot support a full 6x6 covariance, and their
    near-singular fits would win BIC); ``k = 1`` always is. ``covariance``: ``full`` 6x6, or
    ``diag`` (6 variances per component: BIC then charges 13 instead of 28 parameters per
    component, so a few tight clusters of grasps are not merged into one broad Gaussian).
    Components are ordered by decreasing weight."""
    if covariance not in ("full", "diag"):
        raise VilError(f"covariance must be full or diag, got {covariance!r}")
    diagonal = covariance == "diag"
    if diagonal:
        shrinkage = 1.0
    pos, quat = poses_to_pos_quat(poses)
    n = pos.shape[0]
    if n < 2:
        raise VilError(f"a grasp GMM needs at least 2 poses, got {n}")
    ks = list(range(k_range[0], k_range[1] + 1)) if isinstance(k_range, tuple) else list(k_range)
    ks = [k for k in ks if k == 1 or (k >= 1 and k * min_points_per_component <= n)]
    if not ks:
        raise VilError(f"no valid number of components in {k_range} for {n} poses")
    root = np.random.SeedSequence(seed)
    best: RGMM | None = None
    best_bic = np.inf
    bics: dict[int, float] = {}
    for k, child in zip(ks, root.spawn(len(ks))):
        best_k: RGMM | None = None
        for restart in child.spawn(n_init):
            m = fit_k(
                pos, quat, k, np.random.default_rng(restart),
                max_iter=max_iter, shrinkage=shrinkage, min_variance=min_variance,
            )
            if best_k is None or m.log_likelihood > best_k.log_likelihood:
                best_k = m
        assert best_k is not None
        b = bic_score(best_k, diagonal)
        bics[k] = b
        if b < best_bic:
            best, best_bic = best_k, b
    assert best is not None
    order = np.argsort(-best.weights, kind="stable")
    return RGMM(
        weights=best.weights[order].copy(),
        means=best.means[order].copy(),
        covariances=best.covariances[order].copy(),
        log_likelihood=best.log_likelihood,
        n_samples=n,
        bic=bics,
    )
