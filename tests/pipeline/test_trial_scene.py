"""Execution-side scene and single-view perception on a real SAPIEN scene and real renders."""

import numpy as np
import pytest

from vil_app.errors import VilError
from vil_app.pipeline.trial_scene import make_trial_scene, trial_instances


def test_trial_scene_is_seeded_and_separated() -> None:
    src, tgt = trial_instances("mug", "bowl", "test", 3)
    a = make_trial_scene(src, tgt, "upright", np.random.default_rng(5))
    b = make_trial_scene(src, tgt, "upright", np.random.default_rng(5))
    assert np.array_equal(a.T_world_source, b.T_world_source)
    assert np.linalg.norm(a.T_world_source[:2, 3] - a.T_world_target[:2, 3]) > 0.1
    assert a.T_world_source[2, 2] == pytest.approx(1.0)  # upright
    c = make_trial_scene(src, tgt, "arbitrary", np.random.default_rng(5))
    assert c.settle_with_physics


def test_objects_option_needs_two_meshes(tmp_path) -> None:
    with pytest.raises(VilError, match="two meshes"):
        trial_instances("mug", "bowl", "test", 0, (tmp_path / "a.obj",))


@pytest.mark.slow
def test_head_camera_segments_both_objects() -> None:
    from vil_app.perception.single_view import segment_tabletop
    from vil_app.rendering.noise import DepthNoise, apply_depth_noise
    from vil_app.rendering.raycast import render_rgbd
    from vil_app.sim.robot_sim import RobotSceneConfig, RobotSim

    src, tgt = trial_instances("mug", "bowl", "test", 0)
    rng = np.random.default_rng(0)
    scene = make_trial_scene(src, tgt, "upright", rng)
    sim = RobotSim(RobotSceneConfig())
    sim.add_object(src, scene.T_world_source, "source")
    sim.add_object(tgt, scene.T_world_target, "target")
    sim.settle(0.2)
    sim.look_at(np.array([0.6, -0.08, sim.table_top]))
    sim.settle(0.5)
    K = sim.robot.camera.intrinsics
    objs = sim.scene_objects()
    f = render_rgbd(objs, K, sim.T_world_camera(), renderer=sim.renderer, with_normals=True)
    depth = apply_depth_noise(f.depth, f.normals, K, DepthNoise(), rng)
    robot = [o.mesh.copy().apply_transform(o.T_world_obj) for o in objs if o.name.startswith("robot/")]
    obs = segment_tabletop(depth, K, sim.T_world_camera(), robot_meshes=robot)
    centres = sorted([c.mean(axis=0)[:2] for c in obs.clouds], key=lambda c: c[1])
    truth = sorted([scene.T_world_source[:2, 3], scene.T_world_target[:2, 3]], key=lambda c: c[1])
    for c, t in zip(centres, truth):
        assert np.linalg.norm(c - t) < 0.06  # visible-surface centroid near the object's axis
    assert abs(obs.table.height(np.array([[0.6, 0.0, sim.table_top]]))[0]) < 0.01
