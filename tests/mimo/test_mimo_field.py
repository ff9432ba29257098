"""Shipped MIMO weights: reconstruction of a simple shape, the transfer optimiser recovering a
known rotation, the missing-weights error, and the ``mimo show`` recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, rotation_angle_deg
from vil_app.mimo import box_queries, load_mimo, transfer_pose
from vil_app.mimo.semantics import semantic_grasp
from vil_app.objects import get_category


@pytest.fixture(scope="module")
def mug_field():
    return load_mimo("mug", "mimo4")


def test_missing_weights_message() -> None:
    with pytest.raises(VilError, match="train with: vil-app train-mimo --category mug --variant nope"):
        load_mimo("mug", "nope")


@pytest.mark.slow
def test_reconstruct_canonical_mug(mug_field) -> None:
    from vil_app.bench.mimo import iou_chamfer

    mug = get_category("mug").canonical()
    T = make_T(Rotation.random(random_state=4).as_matrix(), [0.3, -0.2, 0.5])
    pts = trimesh.sample.sample_surface(mug.mesh, 1500, seed=0)[0] @ T[:3, :3].T + T[:3, 3]
    mesh = mug_field.reconstruct(pts)
    assert mesh.is_watertight
    gt = mug.mesh.copy().apply_transform(T)
    iou, chamfer_mm = iou_chamfer(gt, mesh, np.random.default_rng(0))
    assert iou > 0.3, iou
    assert chamfer_mm < 6.0, chamfer_mm
    np.testing.assert_allclose(mesh.centroid, gt.centroid, atol=0.015)


@pytest.mark.slow
def test_transfer_recovers_known_rotation(mug_field) -> None:
    mug = get_category("mug").canonical()
    ref = trimesh.sample.sample_surface(mug.mesh, 1500, seed=0)[0]
    T = make_T(Rotation.random(random_state=3).as_matrix(), [0.3, 0.1, 0.2])
    target = ref @ T[:3, :3].T + T[:3, 3]
    T_ref = semantic_grasp(mug)
    res = transfer_pose(mug_field, ref, T_ref, box_queries(np.array([0.02, 0.02, 0.03]), 100, 0), target,
                        n_starts=10, iters=60, seed=0)
    gt = T @ T_ref
    assert np.linalg.norm(res.T[:3, 3] - gt[:3, 3]) < 0.01
    assert rotation_angle_deg(res.T[:3, :3], gt[:3, :3]) < 10.0
    assert res.loss == pytest.approx(res.all_loss.min())


@pytest.mark.slow
def test_mimo_show_recording(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    from vil_app.mimo.show import show_mimo
    from vil_app.viz.core import read_entity_paths

    path = show_mimo("mug", "mimo4", tmp_path, seed=0)
    paths = set(read_entity_paths(path))
    for e in ("/mimo/observed/points", "/mimo/reconstruction", "/mimo/descriptors/reference",
              "/mimo/descriptors/novel", "/mimo/transfer/transferred_pose"):
        assert e in paths or e.lstrip("/") in paths, (e, sorted(paths))
