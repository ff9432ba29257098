"""``--scene demo``: the demo's reconstructed objects on the robot's table, laid out as in the video.

The skill directory is a copy of the one ``vil-app learn`` wrote for the tiny synthetic demo
(tests/pipeline/conftest.py: real perception, real untrained MIMO networks), its reconstruction
stage redone by ``reconstruct_demo`` with MIMO for both objects (no target template).
A second skill swaps in the demo's true meshes at their true poses as the "reconstruction", so
the layout can be compared with the ground truth exactly.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import torch
import trimesh
import yaml

from vil_app.errors import VilError
from vil_app.pipeline.demo_scene import DemoLayout, demo_layout, demo_stage_paths, demo_trial_scene
from vil_app.pipeline.learn import LearnResult
from vil_app.pipeline.trial_scene import TrialSceneConfig
from vil_app.sim.robot_sim import RobotSceneConfig

if TYPE_CHECKING:
    from conftest import TinyWorld  # tests/pipeline/conftest.py

CFG = TrialSceneConfig()
TABLE = RobotSceneConfig()


def _untrained_field(category: str):  # type: ignore[no-untyped-def]
    """A real MIMO network, untrained (seeded): its reconstructions are blobs around the cloud."""
    from vil_app.mimo.field import MimoField
    from vil_app.mimo.model import MimoNet, ModelConfig

    torch.manual_seed(0)
    return MimoField(MimoNet(ModelConfig()), category, "mimo4")


def _write_skill_yaml(skill: Path, demo: Path) -> None:
    meta = {"skill_format_version": 1, "task": "pour_mug", "kind": "pour", "source_category": "mug",
            "target_category": "bowl", "demos": [str(demo)]}
    (skill / "skill.yaml").write_text(yaml.safe_dump(meta))


@pytest.fixture(scope="module")
def world(tiny: TinyWorld, tiny_learned: LearnResult, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("demo_scene")
    demo = tiny.demo
    skill = root / "skill"
    shutil.copytree(tiny_learned.skill_dir, skill)  # the learn tests rerun learn in the original
    # learn's perception stage; the reconstruction redone without the target template, so that
    # the untrained blobs reach below the table and the layout has to cut them there
    from vil_app.mimo.field import MiseConfig
    from vil_app.perception.demonstration import Demonstration
    from vil_app.pipeline.learn import reconstruct_demo
    from vil_app.pipeline.learn_config import ReconstructionConfig

    perc, recon = demo_stage_paths(skill, 0)
    fields = [_untrained_field(c) for c in ("mug", "bowl")]
    shutil.rmtree(recon)
    recon.mkdir()
    reconstruct_demo(Demonstration.load(perc), fields[0], fields[1],
                     ReconstructionConfig(n_points=300, mise=MiseConfig(resolution_0=8)), 0).save(recon)

    # the same skill with the true meshes at their true poses (frame 0) as the reconstruction
    from vil_app.demo.ground_truth import load_ground_truth

    gt = load_ground_truth(demo)
    gt_skill = root / "gt_skill"
    shutil.copytree(skill, gt_skill)
    for role, T in (("source", gt.T_world_source[0]), ("target", gt.T_world_target[0])):
        m = getattr(gt, role).mesh.copy()
        m.apply_transform(T)
        m.export(demo_stage_paths(gt_skill, 0)[1] / f"{role}_mesh.ply")
    return {"root": root, "demo": demo, "skill": skill, "gt_skill": gt_skill}


@pytest.fixture(scope="module")
def recon_layout(world: dict[str, Path]) -> DemoLayout:
    return demo_layout(world["skill"], 0, CFG)


@pytest.fixture(scope="module")
def gt_layout(world: dict[str, Path]) -> DemoLayout:
    return demo_layout(world["gt_skill"], 0, CFG)


def _world_mesh(obj, T: np.ndarray) -> trimesh.Trimesh:  # type: ignore[no-untyped-def]
    m = obj.mesh.copy()
    m.apply_transform(T)
    return m


def _check_on_table(lay: DemoLayout) -> None:
    cx, cy = TABLE.table_centre_xy
    sx, sy = TABLE.table_size[:2]
    for obj, T in ((lay.source, lay.T_world_source), (lay.target, lay.T_world_target)):
        m = obj.mesh
        assert m.is_watertight and m.is_winding_consistent and m.body_count == 1, obj.name
        assert 0 < len(m.faces) <= 5000
        assert m.volume > 0
        # canonical-like: origin at the base, base centre on the axis
        assert abs(m.bounds[0, 2]) < 1e-9
        assert np.allclose(T[:3, 2], [0, 0, 1], atol=1e-9), "not upright"
        w = _world_mesh(obj, T)
        assert abs(w.bounds[0, 2] - (CFG.table_height + 0.001)) < 1e-6
        assert w.bounds[0, 0] >= cx - sx / 2 and w.bounds[1, 0] <= cx + sx / 2, obj.name
        assert w.bounds[0, 1] >= cy - sy / 2 and w.bounds[1, 1] <= cy + sy / 2, obj.name
        labels = obj.part_labels(m.sample(300, seed=0))
        assert set(labels) <= set(obj.part_names) | {"none"}
        assert len(set(labels) - {"none"}) >= 1


def _centroid_above(mesh: trimesh.Trimesh, T_world_table: np.ndarray, pitch: float = 0.003) -> np.ndarray:
    """World centroid of the largest connected part of a closed mesh's volume above the table
    plane, from its occupancy on a voxel grid (independent of the module's mesh cutting)."""
    import open3d as o3d
    from scipy import ndimage

    from vil_app.geometry.se3 import invert_T

    local = mesh.copy()
    local.apply_transform(invert_T(T_world_table))
    lo, hi = local.bounds
    axes = [np.arange(max(lo[k], 0.0) if k == 2 else lo[k], hi[k], pitch) + pitch / 2 for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(local.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(local.faces, np.uint32)))
    occ = scene.compute_occupancy(o3d.core.Tensor(grid.reshape(-1, 3).astype(np.float32))).numpy()
    occ = occ.reshape(grid.shape[:3]) > 0
    lab, n = ndimage.label(occ)
    assert n >= 1
    sizes = ndimage.sum(occ, lab, np.arange(1, n + 1))
    c = grid[lab == 1 + int(np.argmax(sizes))].mean(0)
    return T_world_table[:3, :3] @ c + T_world_table[:3, 3]


def _planar_distance(a: np.ndarray, b: np.ndarray, T_world_table: np.ndarray) -> float:
    d = T_world_table[:3, :3].T @ (a - b)
    return float(np.linalg.norm(d[:2]))


@pytest.mark.slow
def test_scene_from_the_learned_reconstructions(world: dict[str, Path], recon_layout: DemoLayout) -> None:
    from vil_app.perception.demonstration import Demonstration
    from vil_app.pipeline.learn import Reconstruction

    lay = recon_layout
    _check_on_table(lay)
    x0, x1, y0, y1 = CFG.source_region
    sx, sy = lay.T_world_source[:2, 3]
    assert x0 <= sx <= x1 and y0 <= sy <= y1, (sx, sy)
    assert lay.T_world_target[1, 3] > sy  # the target stays on the left of the source, as in the video
    # the layout equals the demo's: centroids of the reconstructions' volume above the demo's table
    # plane (here by sampling their occupancy) against the placed objects' centroids
    perc, recon = demo_stage_paths(world["skill"], 0)
    dem = Demonstration.load(perc)
    rec = Reconstruction.load(recon)
    T_wt = dem.T_world_table
    cents = []
    for m in (rec.source_mesh, rec.target_mesh):
        assert m.bounds[0] @ T_wt[:3, 2] < T_wt[:3, 3] @ T_wt[:3, 2] - 0.01  # the untrained blobs reach below
        cents.append(_centroid_above(m, T_wt))
    placed = [_world_mesh(lay.source, lay.T_world_source).center_mass,
              _world_mesh(lay.target, lay.T_world_target).center_mass]
    d_demo = _planar_distance(cents[0], cents[1], T_wt)
    d_robot = float(np.linalg.norm((placed[0] - placed[1])[:2]))
    assert abs(d_demo - d_robot) < 0.01, (d_demo, d_robot)
    # the placement is one rigid map of the demo's world (the objects dropped onto the table)
    for T_d, T_w in ((lay.T_demo_source, lay.T_world_source), (lay.T_demo_target, lay.T_world_target)):
        T = lay.T_robot_demo @ T_d
        assert np.allclose(T[:3, :3], T_w[:3, :3], atol=1e-9)
        assert np.allclose(T[:2, 3], T_w[:2, 3], atol=1e-9)
    # the TrialScene the executor gets
    sc = demo_trial_scene(world["skill"], 0, CFG)
    assert sc.pose_mode == "demo" and not sc.settle_with_physics
    assert np.allclose(sc.T_world_source, lay.T_world_source) and np.allclose(sc.T_world_target, lay.T_world_target)
    assert sc.source.category == "mug" and sc.target.category == "bowl"
    assert "shift_x" in sc.notes and "shift_y" in sc.notes


def _yaw(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


@pytest.mark.slow
def test_layout_matches_the_true_scene(world: dict[str, Path], gt_layout: DemoLayout) -> None:
    from vil_app.demo.ground_truth import load_ground_truth

    gt = load_ground_truth(world["demo"])
    lay = gt_layout
    _check_on_table(lay)
    # base centres: true distance (table z = 0 in the synthetic world) == placed distance
    gs, gtg = gt.T_world_source[0][:3, 3], gt.T_world_target[0][:3, 3]
    ps, pt = lay.T_world_source[:3, 3], lay.T_world_target[:3, 3]
    d_true = float(np.linalg.norm((gs - gtg)[:2]))
    d_placed = float(np.linalg.norm((ps - pt)[:2]))
    assert abs(d_true - d_placed) < 0.01, (d_true, d_placed)
    # the mug's handle (+x of both frames) keeps its angle to the source->target direction
    a_true = _wrap(_yaw(gt.T_world_source[0][:3, 0]) - _yaw(gtg - gs))
    a_placed = _wrap(_yaw(lay.T_world_source[:3, 0]) - _yaw(pt - ps))
    assert abs(_wrap(a_true - a_placed)) < np.radians(5), (np.degrees(a_true), np.degrees(a_placed))
    # the shapes are the true ones (re-canonicalised): same height, same volume
    for obj, true in ((lay.source, gt.source.mesh), (lay.target, gt.target.mesh)):
        assert abs(obj.mesh.extents[2] - true.extents[2]) < 0.003
        assert abs(obj.mesh.volume - true.volume) / true.volume < 0.05
    # the mug's handle is labelled where it is
    assert "handle" in set(lay.source.part_labels(lay.source.mesh.sample(500, seed=1)))


@pytest.mark.slow
def test_demo_objects_stand_still_in_sapien(gt_layout: DemoLayout) -> None:
    """Both meshes go through SAPIEN's (CoACD) collision building and rest where they were put."""
    from vil_app.sim.scene import T_from_pose, add_ground, add_mesh_actor, add_table, make_scene

    scene = make_scene(TABLE.physics)
    add_ground(scene, TABLE.physics)
    add_table(scene, TABLE.table_centre_xy, TABLE.table_size, TABLE.physics)
    lay = gt_layout
    ents = [add_mesh_actor(scene, lay.source.mesh, "source", lay.T_world_source, TABLE.physics),
            add_mesh_actor(scene, lay.target.mesh, "target", lay.T_world_target, TABLE.physics)]
    for _ in range(int(1.0 / scene.get_timestep())):
        scene.step()
    for e, T0 in zip(ents, (lay.T_world_source, lay.T_world_target)):
        T = T_from_pose(e.get_pose())
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) < 0.01, e.name
        assert np.degrees(np.arccos(np.clip(T[2, 2], -1, 1))) < 3.0, e.name


def test_missing_demo_stages_say_how_to_fix(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not exist"):
        demo_trial_scene(tmp_path / "nope")
    (tmp_path / "skill").mkdir()
    with pytest.raises(VilError, match="not a skill directory"):
        demo_trial_scene(tmp_path / "skill")
    _write_skill_yaml(tmp_path / "skill", tmp_path / "demo")
    with pytest.raises(VilError, match=r"lacks the demo stages.*re-run `vil-app learn"):
        demo_trial_scene(tmp_path / "skill")
    with pytest.raises(VilError, match="1 demo"):
        demo_trial_scene(tmp_path / "skill", demo_index=1)


def test_a_layout_too_wide_for_the_source_region_is_shifted_as_a_whole() -> None:
    from vil_app.pipeline.demo_scene import _shift

    # the target 50 cm right of the source: the source cannot reach its region (y -0.34..-0.14)
    # without the target leaving the table (y >= -0.58 with the 2 cm margin)
    src, tgt = np.array([0.0, 0.0]), np.array([0.0, -0.5])
    lo, hi = np.array([-0.05, -0.55]), np.array([0.05, 0.05])
    t, notes = _shift(src, tgt, lo, hi, CFG, TABLE, 0.02)
    assert "shifted as a whole" in notes["shift_y"]
    assert t[1] == pytest.approx(-0.03)
    assert CFG.source_region[0] <= t[0] <= CFG.source_region[1]
    assert notes["shift_x"] == "source and target in their regions"
    with pytest.raises(VilError, match="does not fit on the robot's table"):
        _shift(src, tgt, np.array([-0.05, -1.2]), hi, CFG, TABLE, 0.02)


@pytest.mark.slow
def test_overlapping_reconstructions_are_refused(world: dict[str, Path]) -> None:
    from vil_app.demo.ground_truth import load_ground_truth

    gt = load_ground_truth(world["demo"])
    bad = world["root"] / "overlap_skill"
    shutil.copytree(world["gt_skill"], bad)
    m = gt.target.mesh.copy()
    r = 0.5 * float(m.extents[0])
    m.apply_transform(gt.T_world_source[0] @ np.array(  # the bowl's wall through the mug's body
        [[1, 0, 0, r], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    m.export(demo_stage_paths(bad, 0)[1] / "target_mesh.ply")
    with pytest.raises(VilError, match="overlap"):
        demo_trial_scene(bad)


@pytest.mark.slow
def test_on_a_skill_written_by_learn(tiny: TinyWorld, tiny_learned: LearnResult) -> None:
    """The whole chain: `learn` wrote the skill (its stage caches inside), then the demo scene."""
    sc = demo_trial_scene(tiny_learned.skill_dir)
    lay = DemoLayout(sc.source, sc.target, np.eye(4), np.eye(4), np.eye(4), sc.T_world_source, sc.T_world_target)
    _check_on_table(lay)
    assert sc.notes["demo"] == str(tiny.demo)
    x0, x1, y0, y1 = CFG.source_region
    assert x0 <= sc.T_world_source[0, 3] <= x1 and y0 <= sc.T_world_source[1, 3] <= y1
