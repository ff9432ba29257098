"""The ARMAR-DE-like robot description: files, DoF per group, masses, hand.yaml."""

from __future__ import annotations

import warnings

import numpy as np
import yaml

from vil_app.paths import robots_dir
from vil_app.robots import ROBOTS, get_robot
from vil_app.robots.armar_de_description import generate

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import sapien


def _load(path: str):  # type: ignore[no-untyped-def]
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    return scene, loader.load(path)


def test_committed_files_match_generator(tmp_path) -> None:
    generate(tmp_path)
    for rel in ["armar_de/armar_de.urdf", "armar_de_hand/armar_de_hand_right.urdf", "armar_de_hand/armar_de_hand_left.urdf", "armar_de_hand/hand.yaml"]:
        assert (tmp_path / rel).read_text() == (robots_dir() / rel).read_text(), f"{rel} is stale: regenerate"


def test_urdf_loads_with_expected_dof_per_group() -> None:
    robot = get_robot("armar-de-sim")
    _, art = _load(str(robot.urdf_path))
    names = [j.name for j in art.get_active_joints()]
    expected = {"base": 3, "torso": 1, "head": 2, "left_arm": 8, "right_arm": 8, "left_hand": 14, "right_hand": 14}
    for group, n in expected.items():
        assert len(robot.groups[group]) == n, group
        assert all(j in names for j in robot.groups[group]), group
    assert art.dof == sum(expected.values()) == 50
    torso = art.find_joint_by_name("TorsoJoint")
    assert torso.type == "prismatic"
    assert np.allclose(torso.get_limits()[0], [-0.365, 0.0])
    assert "armar-de-sim" in ROBOTS


def test_every_link_has_positive_mass_and_inertia() -> None:
    robot = get_robot("armar-de-sim")
    for path in [robot.urdf_path, robots_dir() / "armar_de_hand" / "armar_de_hand_right.urdf"]:
        _, art = _load(str(path))
        for link in art.get_links():
            assert link.mass > 0, link.name
            assert np.all(np.asarray(link.inertia) > 0), link.name


def test_hand_yaml_frame_and_keypoints() -> None:
    hand = yaml.safe_load((robots_dir() / "armar_de_hand" / "hand.yaml").read_text())
    assert hand["frame"]["approach_axis"] == [0.0, 0.0, 1.0]
    assert hand["closing_axis"] == [0.0, 1.0, 0.0]
    kp = np.array(list(hand["keypoints"].values()))
    assert 10 <= len(kp) <= 25
    assert np.allclose(hand["keypoints"]["palm_centre"], 0.0)
    # right hand: thumb on +x, fingers towards +y
    assert hand["keypoints"]["thumb_tip"][0] > 0 and hand["keypoints"]["middle_tip"][1] > 0.1
    assert hand["keypoints_left"]["thumb_tip"][0] < 0
    assert 0.05 < hand["max_aperture"] < 0.15


def test_link_meshes_follow_fk() -> None:
    robot = get_robot("armar-de-sim")
    q = robot.keyframe("home")
    meshes = robot.world_meshes(q)
    poses = robot.link_poses(q)
    palm = meshes["right_palm"]
    centre = palm.bounds.mean(axis=0)
    assert np.linalg.norm(centre - poses["right_palm"][:3, 3]) < 0.1
    cam = poses[robot.camera.link]
    assert cam[2, 3] > 1.2  # on the head
    # OpenCV camera: looking forward-down at the look_at_table keyframe
    cam2 = robot.link_poses(robot.keyframe("look_at_table"))[robot.camera.link]
    assert cam2[0, 2] > 0.5 and cam2[2, 2] < -0.3
