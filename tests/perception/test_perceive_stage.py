"""The perception stage end to end on a small generated demo: CLI, Demonstration, recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vil_app.demo.ground_truth import GT_DIR, load_ground_truth
from vil_app.geometry.se3 import rotation_angle_deg
from vil_app.perception.demonstration import Demonstration
from vil_app.viz.core import read_entity_paths


@pytest.mark.slow
def test_perceive_accuracy(small_demo: Path, perceived: Path) -> None:
    dem = Demonstration.load(perceived / "demonstration")
    gt = load_ground_truth(small_demo)
    assert dem.n_frames == gt.n_frames
    assert abs(dem.t_g - gt.t_grasp) <= 2
    assert dem.t_T > dem.t_g
    assert dem.hand_observed.mean() > 0.8
    # roles: our source mask overlaps the true source, not the target
    seg = np.load(small_demo / GT_DIR / "seg.npz")["seg"]
    t = dem.t_g - 5
    iou = lambda a, b: (a & b).sum() / max(1, (a | b).sum())  # noqa: E731
    assert iou(dem.source_masks[t], seg[t] == 2) > 0.6
    assert iou(dem.target_masks[t], seg[t] == 3) > 0.6
    # the source cloud at t_g lies on the true source
    from vil_app.geometry.se3 import apply_T, invert_T
    import open3d as o3d

    local = apply_T(invert_T(gt.T_world_source[dem.t_g]), dem.source_cloud_tg)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(gt.source.mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(gt.source.mesh.faces, np.uint32)))
    d = scene.compute_distance(o3d.core.Tensor(local[::5].astype(np.float32))).numpy()
    assert np.median(d) < 0.01
    # the palm at t_g is a grasp pose near the source (palm frame of docs/hand_frame.md)
    err = np.linalg.norm(dem.T_world_palm[gt.t_grasp, :3, 3] - gt.T_world_palm[gt.t_grasp, :3, 3])
    assert err < 0.05
    assert rotation_angle_deg(dem.T_world_palm[gt.t_grasp, :3, :3], gt.T_world_palm[gt.t_grasp, :3, :3]) < 45
    # the primitive reproduces the palm trajectory and passes the grasp phase
    roll = dem.vmp.rollout(dem.n_frames)
    ok = dem.hand_observed
    assert np.sqrt((np.linalg.norm(roll[ok, :3, 3] - dem.T_world_palm[ok, :3, 3], axis=1) ** 2).mean()) < 0.01
    assert 0.0 < dem.grasp_phase < 1.0


@pytest.mark.slow
def test_outputs_and_recording(perceived: Path) -> None:
    assert (perceived / "config.yaml").is_file()
    dem = Demonstration.load(perceived / "demonstration")
    # save/load round trip keeps everything
    dem.save(perceived.parent / "copy")
    back = Demonstration.load(perceived.parent / "copy")
    assert back.t_g == dem.t_g and back.t_T == dem.t_T
    assert np.array_equal(back.source_masks, dem.source_masks)
    assert np.allclose(back.T_source_palm, dem.T_source_palm)
    assert np.allclose(back.vmp.rollout(20), dem.vmp.rollout(20))
    paths = read_entity_paths(perceived / "perceive.rrd")
    for e in ("/demo/camera/rgb", "/demo/camera/depth", "/demo/camera/masks", "/demo/hand",
              "/demo/objects/source/cloud", "/demo/objects/target/cloud", "/demo/grasp/palm", "/demo/primitive",
              "/demo/release/source_registered"):
        assert e in paths, (e, sorted(paths)[:30])
