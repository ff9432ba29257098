"""Scene geometry: back-projection round trip, table plane by RANSAC, workspace above it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.perception.scene import TableConfig, estimate_table, pointmap, pointmap_world, project, ransac_plane
from vil_app.rendering.camera import Intrinsics, look_at
from vil_app.rendering.noise import DepthNoise
from vil_app.rendering.raycast import Renderer, SceneObject


def _scene(table_z: float = 0.75, tilt: np.ndarray | None = None):
    K = Intrinsics.azure_kinect_nfov_binned().scaled(0.5)
    T_world_cam = look_at(np.array([0.0, -0.7, table_z + 0.8]), np.array([0.0, 0.0, table_z]))
    table = trimesh.creation.box((1.2, 0.9, 0.04))
    R = np.eye(3) if tilt is None else rotvec_to_matrix(tilt)
    objs = [
        SceneObject("table", table, make_T(R, [0, 0, table_z - 0.02]), (150, 120, 90), instance_id=1),
        SceneObject("box", trimesh.creation.box((0.08, 0.08, 0.12)), make_T(None, [0.05, 0.0, table_z + 0.06]),
                    (30, 90, 200), instance_id=2),
    ]
    frame = Renderer(nthreads=1).render(objs, K, T_world_cam, noise=DepthNoise(), rng=np.random.default_rng(0))
    return K, T_world_cam, frame


def test_pointmap_projects_back() -> None:
    K, T_world_cam, frame = _scene()
    pm = pointmap(frame.depth, K)
    assert np.isnan(pm[frame.depth == 0]).all()
    pw = pointmap_world(frame.depth, K, T_world_cam)
    v, u = np.nonzero(frame.depth > 0)
    uv, z = project(pw[v, u], K, T_world_cam)
    assert np.allclose(uv, np.stack([u, v], 1), atol=1e-6)
    assert np.allclose(z, frame.depth[v, u], atol=1e-5)


def test_table_plane_and_workspace() -> None:
    K, T_world_cam, frame = _scene(table_z=0.75)
    pw = pointmap_world(frame.depth, K, T_world_cam).reshape(-1, 3)
    table = estimate_table(pw)
    assert np.degrees(np.arccos(table.normal[2])) < 1.0
    assert abs(-table.offset - 0.75) < 0.005  # plane z = 0.75
    assert table.inlier_rms_m < 0.004
    seg = frame.seg.reshape(-1)
    valid = np.isfinite(pw).all(1)
    ws = table.in_workspace(pw)
    # the box is in the workspace, the table is not
    box = valid & (seg == 2)
    tab = valid & (seg == 1)
    assert ws[box].mean() > 0.85
    assert ws[tab].mean() < 0.01
    # far above the table or beside it: out
    assert not table.in_workspace(np.array([[0.0, 0.0, 2.0], [3.0, 0.0, 0.8]])).any()


def test_tilted_camera_table_and_no_table() -> None:
    K, T_world_cam, frame = _scene(tilt=np.array([0.1, 0.0, 0.0]))
    pw = pointmap_world(frame.depth, K, T_world_cam).reshape(-1, 3)
    table = estimate_table(pw)
    assert abs(np.degrees(np.arccos(table.normal[2])) - np.degrees(0.1)) < 1.0
    with pytest.raises(VilError, match="no table plane"):
        estimate_table(pw, TableConfig(max_tilt_deg=2.0))
    with pytest.raises(VilError, match="too few"):
        estimate_table(np.full((50, 3), np.nan))


def test_ransac_plane_is_reproducible_and_finds_the_plane() -> None:
    """The table plane comes from our seeded RANSAC: the same plane on every call with the same
    seed (Open3D's segment_plane returned another one now and then), and the true plane under
    40% outliers."""
    rng = np.random.default_rng(3)
    plane = np.c_[rng.uniform(-0.5, 0.5, (3000, 2)), 0.75 + rng.normal(0.0, 0.002, 3000)]
    clutter = rng.uniform([-0.5, -0.5, 0.75], [0.5, 0.5, 1.2], (2000, 3))
    pts = np.vstack([plane, clutter])
    runs = [ransac_plane(pts, 0.008, 300, np.random.default_rng(0)) for _ in range(5)]
    for n, d, inl in runs[1:]:
        assert np.array_equal(n, runs[0][0]) and d == runs[0][1] and np.array_equal(inl, runs[0][2])
    n, d, inl = runs[0]
    assert abs(abs(n[2]) - 1.0) < 1e-3 and abs(abs(d) - 0.75) < 0.005
    assert 0.95 < np.isin(np.arange(3000), inl).mean() and len(inl) < 3000 + 0.05 * 2000
    tables = [estimate_table(pts) for _ in range(3)]
    assert all(t.offset == tables[0].offset and np.array_equal(t.normal, tables[0].normal) for t in tables)
