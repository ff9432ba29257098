"""Synthetic demonstrations: format round trip, ground-truth consistency, grasps, recording,
determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from vil_app.demo.format import load_demo, validate_demo
from vil_app.demo.ground_truth import load_ground_truth
from vil_app.demo.synth import MeshShape, SynthResult, generate_demo, resolve_intrinsics
from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T, invert_T, make_T
from vil_app.objects import human_hand as hh

from .conftest import TASK_NAMES, small_config


@pytest.mark.parametrize("task", TASK_NAMES)
def test_round_trip_through_reader(synth_demos: dict[str, SynthResult], task: str) -> None:
    res = synth_demos[task]
    assert validate_demo(res.path) == []
    demo = load_demo(res.path)
    assert demo.task.task == task and demo.task.fps == 15.0 and demo.task.hand == "right"
    assert demo.task.generated_by == "" or demo.task.generated_by.startswith("vil-app synth-demo")
    assert len(demo) == res.n_frames
    f = demo.frame(res.ground_truth.t_grasp)
    assert f.rgb.shape == (144, 160, 3)
    valid = f.depth[f.depth > 0]
    assert valid.size > 0.6 * f.depth.size and 0.4 < np.median(valid) < 2.5
    # the camera looks down at the table 45-60 deg from about 1 m
    T = demo.T_world_cam
    tilt = np.degrees(np.arcsin(-T[2, 2]))
    assert 44.0 < tilt < 61.0 and 0.5 < T[2, 3] < 1.1


@pytest.mark.parametrize("task", TASK_NAMES)
def test_ground_truth_consistent(synth_demos: dict[str, SynthResult], task: str) -> None:
    res = synth_demos[task]
    gt = load_ground_truth(res.path)
    n = gt.n_frames
    assert n == res.n_frames and gt.joints.shape == (n, 20) and gt.keypoints_world.shape == (n, 21, 3)
    assert 0 < gt.t_grasp < gt.t_release < n
    np.testing.assert_allclose(gt.keypoints_world, hh.forward_kinematics(gt.T_world_wrist, gt.joints), atol=1e-9)
    np.testing.assert_allclose(gt.T_world_palm, hh.palm_frame(gt.T_world_wrist), atol=1e-9)
    # the object rests until the grasp, then moves rigidly with the palm
    np.testing.assert_allclose(gt.T_world_source[: gt.t_grasp], np.repeat(gt.T_world_source[:1], gt.t_grasp, 0), atol=1e-12)
    for t in range(gt.t_grasp, gt.t_release + 1):
        T_obj_palm = invert_T(gt.T_world_source[t]) @ gt.T_world_palm[t]
        np.testing.assert_allclose(T_obj_palm, gt.T_obj_palm, atol=1e-9)
    assert np.linalg.norm(gt.T_world_source[gt.t_release, :3, 3] - gt.T_world_source[0, :3, 3]) > 0.1
    # at the grasp the fingers touch the object surface without deep penetration
    shape = MeshShape(gt.source.mesh)
    T_obj_wrist = invert_T(gt.T_world_source[gt.t_grasp]) @ gt.T_world_wrist[gt.t_grasp]
    pts, radii = hh.capsule_samples(T_obj_wrist, gt.joints[gt.t_grasp], per_segment=8)
    gap = shape.sdf(pts) - radii[:, None]
    assert gap.min() > -0.005, f"finger penetrates {gap.min() * 1000:.1f} mm"
    touching = (gap.reshape(5, -1).min(axis=1) < 0.004).sum()
    assert touching >= 3, f"only {touching} fingers touch the object"
    kp_obj = apply_T(invert_T(gt.T_world_source[gt.t_grasp]), gt.keypoints_world[gt.t_grasp])
    assert np.abs(shape.sdf(kp_obj[[4, 8, 12]])).min() < 0.02
    # the hand never goes through the table
    assert gt.keypoints_world[..., 2].min() > -0.002


def test_task_relations(synth_demos: dict[str, SynthResult]) -> None:
    for task in TASK_NAMES:
        gt = synth_demos[task].ground_truth
        T_src, T_tgt = gt.T_world_source[-1], gt.T_world_target[-1]
        up = T_src[:3, 2]
        local = apply_T(invert_T(T_tgt), T_src[:3, 3][None])[0]
        if task.startswith("place"):
            # upright inside the container footprint, resting on its floor, released
            assert up[2] > 0.99
            kp = gt.target.keypoints
            assert abs(local[0]) < kp["rim_px"][0] and abs(local[1]) < kp["rim_py"][1]
            assert abs(local[2] - kp["floor_centre"][2]) < 0.005
            assert np.linalg.norm(gt.T_world_palm[-1, :3, 3] - gt.T_world_palm[gt.t_release, :3, 3]) > 0.05
        else:
            # tilted beyond horizontal, opening above the bowl and inside its rim
            assert up[2] < -0.2
            opening = (np.array([0, 0, gt.source.keypoints["rim_opposite_handle"][2]]) if gt.source.category == "mug"
                       else gt.source.keypoints["cap_top"])
            o = apply_T(invert_T(T_tgt), apply_T(T_src, opening[None]))[0]
            assert np.linalg.norm(o[:2]) < np.linalg.norm(gt.target.keypoints["rim_px"][:2])
            assert o[2] > gt.target.keypoints["rim_px"][2]


def test_recording_has_expected_entities(synth_demos: dict[str, SynthResult]) -> None:
    from vil_app.viz.core import read_entity_paths

    path = synth_demos["pour_mug"].path / "synth_demo.rrd"
    paths = read_entity_paths(path)
    for e in ("/demo/camera", "/demo/camera/rgb", "/demo/camera/depth", "/demo/hand",
              "/demo/objects/source", "/demo/objects/target", "/demo/objects/source/mesh", "/demo/objects/target/mesh"):
        assert e in paths or e.lstrip("/") in paths, (e, sorted(paths))
    assert not (synth_demos["place_mug"].path / "synth_demo.rrd").exists()


def test_deterministic_by_seed(tmp_path: Path, synth_demos: dict[str, SynthResult]) -> None:
    ref = synth_demos["place_bottle"]
    again = generate_demo(small_config("place_bottle"), tmp_path / "again")
    other = generate_demo(small_config("place_bottle", seed=2), tmp_path / "other")
    for sub in ("rgb", "depth"):
        a = sorted((ref.path / sub).iterdir())
        b = sorted((again.path / sub).iterdir())
        assert [p.name for p in a] == [p.name for p in b]
        assert all(x.read_bytes() == y.read_bytes() for x, y in zip(a, b))
    np.testing.assert_array_equal(ref.ground_truth.joints, again.ground_truth.joints)
    assert (other.ground_truth.source.name != ref.ground_truth.source.name
            or not np.allclose(other.ground_truth.T_world_source[0], ref.ground_truth.T_world_source[0]))


def test_bad_options() -> None:
    with pytest.raises(VilError, match="unknown synthetic demo task"):
        generate_demo(small_config("stack_cups"), Path("/nonexistent/never"))
    with pytest.raises(VilError, match="10:9"):
        resolve_intrinsics("100x100")
    assert resolve_intrinsics("640x576").width == 640


def test_real_difficulty_occlusion_and_noise(synth_demos: dict[str, SynthResult]) -> None:
    from vil_app.rendering.raycast import Renderer, SceneObject

    res = synth_demos["pour_mug"]
    gt, demo = res.ground_truth, load_demo(res.path)
    seg = np.load(res.path / "ground_truth" / "seg.npz")["seg"]
    r = Renderer()
    occluded = []
    for t in range(gt.t_grasp - 2, gt.t_release, 2):
        alone = r.render([SceneObject("s", gt.source.mesh, gt.T_world_source[t], instance_id=2)],
                         demo.intrinsics, demo.T_world_cam, with_normals=False)
        full = int((alone.seg == 2).sum())
        occluded.append(1.0 - (seg[t] == 2).sum() / max(full, 1))
    assert max(occluded) > 0.15, occluded  # the hand hides a good part of the mug while grasping
    # depth is noisy: compare frame 0 with a noise-free render of the same scene's table
    box = trimesh.creation.box(extents=[1.2, 1.6, 0.04])  # the generator's table
    table = r.render([SceneObject("t", box, make_T(t=np.array([0.15, 0.0, -0.02])))],
                     demo.intrinsics, demo.T_world_cam, with_normals=False)
    d0 = demo.depth(0)
    m = (seg[0] == 1) & (d0 > 0) & (table.depth > 0)
    diff = d0[m] - table.depth[m]
    assert 0.0007 < np.std(diff) < 0.01 and abs(np.median(diff)) < 0.002
    assert (d0 == 0).mean() > 0.001  # some invalid pixels (edges, grazing, dropout)
