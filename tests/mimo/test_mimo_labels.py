"""Labels against known answers: sphere, box, constant spherical function, SH rotation, and the
invariance of every label when mesh, queries and principal axis rotate together."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from vil_app.mimo.labels import MeshLabeler, power_spectrum, ray_grid, real_sh, sample_queries, scf_from_hits


def test_sphere_centre_and_outside() -> None:
    r = 0.05
    lab = MeshLabeler(trimesh.creation.icosphere(subdivisions=5, radius=r), n_rays=512, lmax=4)
    out = lab.labels(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.09]]))
    assert out.occupancy.tolist() == [1.0, 0.0, 0.0]
    np.testing.assert_allclose(out.sdf, [-r, 0.05, 0.04], atol=5e-4)
    # from the centre every ray hits at r: f == 1 everywhere -> only c00 = 2 sqrt(pi)
    np.testing.assert_allclose(out.sh[0, 0], 2.0 * np.sqrt(np.pi), rtol=2e-3)
    assert np.abs(out.sh[0, 1:]).max() < 2e-2
    # CDD: v_d points back to the sphere; v_p = +z
    np.testing.assert_allclose(out.cdd[1:], [0.0, -1.0], atol=1e-3)
    np.testing.assert_allclose(out.v_d[1], [-1.0, 0.0, 0.0], atol=1e-3)


def test_box_sdf_occupancy_cdd() -> None:
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.06))
    lab = MeshLabeler(box, n_rays=64, lmax=2)
    q = np.array([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0], [0.0, 0.0, 0.05], [0.09, 0.0, 0.0]])
    out = lab.labels(q)
    assert out.occupancy.tolist() == [1.0, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(out.sdf, [-0.03, 0.05, 0.02, -0.01], atol=1e-5)
    np.testing.assert_allclose(out.cdd[1:3], [0.0, -1.0], atol=1e-6)


def test_constant_function_projects_to_c00_only() -> None:
    _, W = ray_grid(400, 4)
    c = np.ones((1, 400)) @ W
    np.testing.assert_allclose(c[0, 0], 2.0 * np.sqrt(np.pi), rtol=1e-6)
    assert np.abs(c[0, 1:]).max() < 5e-3
    # SCF of equal hit distances is the constant 1
    np.testing.assert_allclose(scf_from_hits(np.full((2, 7), 0.3), np.array([0.3, 0.3])), 1.0)


def test_sh_orthonormal_and_rotation_keeps_power_spectrum() -> None:
    u, W = ray_grid(1500, 3)
    Y = real_sh(u, 3)
    np.testing.assert_allclose(W.T @ Y, np.eye(16), atol=2e-2)
    rng = np.random.default_rng(0)
    coeffs = rng.normal(size=16)
    R = Rotation.random(random_state=1).as_matrix()
    f = real_sh(u, 3) @ coeffs
    g = real_sh(u @ R, 3) @ coeffs  # g(u) = f(R^T u)
    cf, cg = f[None] @ W, g[None] @ W
    np.testing.assert_allclose(cf[0], coeffs, atol=3e-2)
    np.testing.assert_allclose(power_spectrum(cg, 4), power_spectrum(cf, 4), rtol=3e-2)
    # rotation about the pole by a: (c_{l,m}, c_{l,-m}) turn by m*a; l = 1, m = 1 has unit weight
    a = 0.7
    Rz = Rotation.from_rotvec([0, 0, a]).as_matrix()
    h = real_sh(u @ Rz, 1)[:, 3]  # Y_{1,1}(Rz^T u)
    ch = (h[None] @ ray_grid(1500, 1)[1])[0]
    np.testing.assert_allclose([ch[3], ch[1]], [np.cos(a), np.sin(a)], atol=2e-2)


def test_labels_invariant_under_joint_rotation() -> None:
    mesh = trimesh.creation.box(extents=(0.12, 0.07, 0.04))
    rng = np.random.default_rng(3)
    q = sample_queries(mesh, 150, 50, rng)
    vp = np.array([0.0, 0.0, 1.0])
    a = MeshLabeler(mesh, vp, n_rays=128, lmax=3).labels(q)
    R = Rotation.random(random_state=5).as_matrix()
    mesh_r = mesh.copy().apply_transform(np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))
    b = MeshLabeler(mesh_r, R @ vp, n_rays=128, lmax=3, secondary_axis=R[:, 0]).labels(q @ R.T)
    np.testing.assert_array_equal(a.occupancy, b.occupancy)
    np.testing.assert_allclose(a.sdf, b.sdf, atol=1e-5)
    np.testing.assert_allclose(a.cdd, b.cdd, atol=1e-4)
    # ESCF: identical except where a ray grazes an edge; compare robustly
    err = np.abs(a.sh - b.sh).mean(axis=1)
    assert np.median(err) < 1e-4 and np.mean(err < 1e-2) > 0.95
