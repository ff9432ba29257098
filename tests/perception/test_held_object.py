"""Re-locating an object held in the hand from one rendered view: the robot's own link is
filtered out by its mesh, and the object's shift from where it was expected is recovered."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T, rotation_angle_deg, rotvec_to_matrix
from vil_app.perception.single_view import locate_held_object
from vil_app.rendering.camera import Intrinsics, look_at
from vil_app.rendering.raycast import SceneObject, render_rgbd


def test_recovers_the_in_hand_shift() -> None:
    mug = trimesh.creation.annulus(r_min=0.035, r_max=0.042, height=0.10)  # a cup's wall
    mug = trimesh.util.concatenate([mug, trimesh.creation.box([0.02, 0.06, 0.01], make_T(t=[0.05, 0.0, 0.02]))])
    T_pred = make_T(t=[0.6, -0.1, 1.0])
    T_true = make_T(rotvec_to_matrix(np.radians(12.0) * np.array([1.0, 0.0, 0.0])), [0.612, -0.092, 1.005])
    palm = trimesh.creation.box([0.09, 0.03, 0.10])
    T_palm = make_T(t=[0.60, -0.16, 1.06])
    K = Intrinsics.azure_kinect_nfov()
    T_wc = look_at(np.array([0.1, -0.1, 1.5]), T_pred[:3, 3], np.array([0.0, 0.0, 1.0]))
    frame = render_rgbd([SceneObject("mug", mug, T_true, instance_id=1),
                         SceneObject("robot/palm", palm, T_palm, instance_id=2)], K, T_wc)
    model = np.asarray(trimesh.sample.sample_surface(mug, 3000, seed=0)[0]) + T_pred[:3, 3]
    est = locate_held_object(frame.depth, K, T_wc, model, [palm.copy().apply_transform(T_palm)])
    assert est is not None and est.fitness > 0.8
    T_est = est.T_correction @ T_pred
    assert np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) < 0.005
    assert rotation_angle_deg(T_est[:3, :3], T_true[:3, :3]) < 5.0


def test_nothing_visible_gives_none() -> None:
    K = Intrinsics.azure_kinect_nfov()
    T_wc = look_at(np.array([0.1, -0.1, 1.5]), np.array([0.6, -0.1, 1.0]), np.array([0.0, 0.0, 1.0]))
    depth = np.zeros((K.height, K.width), np.float32)
    model = np.random.default_rng(0).normal(size=(500, 3)) * 0.03 + [0.6, -0.1, 1.0]
    assert locate_held_object(depth, K, T_wc, model, []) is None


def _cup() -> trimesh.Trimesh:
    wall = trimesh.creation.annulus(r_min=0.035, r_max=0.042, height=0.10)
    return trimesh.util.concatenate([wall, trimesh.creation.box([0.02, 0.06, 0.01], make_T(t=[0.05, 0.0, 0.02]))])


def _bottle() -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=0.03, height=0.22, sections=48)


def test_an_object_that_slid_past_the_local_search_is_found_by_the_wide_one() -> None:
    from vil_app.perception.scene import TableConfig, TablePlane

    bottle = _bottle()
    T_pred = make_T(t=[0.6, -0.1, 1.0])
    T_true = make_T(rotvec_to_matrix(np.radians(8.0) * np.array([0.0, 1.0, 0.0])), [0.6, -0.1, 0.91])  # 9 cm down
    K = Intrinsics.azure_kinect_nfov()
    T_wc = look_at(np.array([0.1, -0.5, 1.5]), T_pred[:3, 3], np.array([0.0, 0.0, 1.0]))
    table = trimesh.creation.box([1.5, 1.5, 0.02], make_T(t=[0.6, -0.1, 0.72]))
    frame = render_rgbd([SceneObject("bottle", bottle, T_true, instance_id=1),
                         SceneObject("table", table, np.eye(4), instance_id=2)], K, T_wc)
    model = np.asarray(trimesh.sample.sample_surface(bottle, 3000, seed=0)[0]) + T_pred[:3, 3]
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), -0.73, np.eye(4), np.zeros((0, 2)), 0.0, TableConfig())
    est = locate_held_object(frame.depth, K, T_wc, model, [], table=plane)
    assert est is not None and est.hypothesis == "wide"
    T_est = est.T_correction @ T_pred
    assert np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) < 0.01
    axis_est, axis_true = T_est[:3, 2], T_true[:3, 2]
    assert np.degrees(np.arccos(min(1.0, abs(axis_est @ axis_true)))) < 5.0


def test_the_view_tells_the_true_pose_from_a_turned_or_shifted_one() -> None:
    from vil_app.perception.single_view import view_consistency

    cup = _cup()
    T_true = make_T(rotvec_to_matrix(np.radians(20.0) * np.array([1.0, 0.0, 0.0])), [0.6, -0.1, 1.0])
    K = Intrinsics.azure_kinect_nfov()
    T_wc = look_at(np.array([0.1, -0.3, 1.5]), T_true[:3, 3], np.array([0.0, 0.0, 1.0]))
    frame = render_rgbd([SceneObject("cup", cup, T_true, instance_id=1)], K, T_wc)
    surface = np.asarray(trimesh.sample.sample_surface(cup, 4000, seed=1)[0])
    observed = surface @ T_true[:3, :3].T + T_true[:3, 3]

    def score(T: np.ndarray) -> float:
        return view_consistency(frame.depth, K, T_wc, surface @ T[:3, :3].T + T[:3, 3], observed, 0.015, 2)

    turned = T_true @ make_T(rotvec_to_matrix(np.radians(90.0) * np.array([0.0, 1.0, 0.0])))
    shifted = make_T(T_true[:3, :3], T_true[:3, 3] + [0.0, 0.0, 0.04])
    assert score(T_true) > 0.8
    assert score(turned) < score(T_true) - 0.2
    assert score(shifted) < score(T_true) - 0.2


def test_a_correct_prediction_is_kept() -> None:
    cup = _cup()
    T_pred = make_T(rotvec_to_matrix(np.radians(-15.0) * np.array([0.0, 1.0, 0.0])), [0.6, -0.1, 1.0])
    K = Intrinsics.azure_kinect_nfov()
    T_wc = look_at(np.array([0.1, -0.1, 1.5]), T_pred[:3, 3], np.array([0.0, 0.0, 1.0]))
    frame = render_rgbd([SceneObject("cup", cup, T_pred, instance_id=1)], K, T_wc)
    surface = np.asarray(trimesh.sample.sample_surface(cup, 3000, seed=2)[0])
    est = locate_held_object(frame.depth, K, T_wc, surface @ T_pred[:3, :3].T + T_pred[:3, 3], [])
    assert est is not None and est.consistency > 0.8
    assert np.linalg.norm(est.T_correction[:3, 3]) < 0.01
    assert rotation_angle_deg(est.T_correction[:3, :3], np.eye(3)) < 3.0


def test_a_source_still_standing_is_told_from_a_lifted_one() -> None:
    from vil_app.perception.scene import TableConfig, TablePlane, pointmap_world
    from vil_app.perception.single_view import foot_in_view, source_left_behind

    cup = _cup()  # its foot at z = -0.05 in its frame
    K = Intrinsics.azure_kinect_nfov()
    table = trimesh.creation.box([1.5, 1.5, 0.02], make_T(t=[0.6, -0.1, 0.74]))
    plane = TablePlane(np.array([0.0, 0.0, 1.0]), -0.75, np.eye(4), np.zeros((0, 2)), 0.0, TableConfig())
    T_cup = make_T(t=[0.6, -0.1, 0.80])
    T_wc = look_at(np.array([0.1, -0.1, 1.5]), T_cup[:3, 3], np.array([0.0, 0.0, 1.0]))
    bowl = trimesh.creation.annulus(r_min=0.06, r_max=0.065, height=0.06)
    T_bowl = make_T(t=[0.6, 0.12, 0.78])
    scene = [SceneObject("table", table, np.eye(4), instance_id=1), SceneObject("bowl", bowl, T_bowl, instance_id=3)]
    before = render_rgbd([*scene, SceneObject("cup", cup, T_cup, instance_id=2)], K, T_wc)
    points = pointmap_world(before.depth, K, T_wc)
    source = points[before.seg == 2]
    target = points[before.seg == 3]
    palm = trimesh.creation.box([0.09, 0.03, 0.10])
    T_palm = make_T(t=[0.6, -0.1, 0.95])
    robot = [SceneObject("robot/palm", palm, T_palm, instance_id=4)]
    robot_meshes = [palm.copy().apply_transform(T_palm)]

    still = render_rgbd([*scene, *robot, SceneObject("cup", cup, make_T(t=[0.61, -0.09, 0.80]), instance_id=2)], K, T_wc)
    stayed, share = source_left_behind(still.depth, K, T_wc, source, plane, robot_meshes, target)
    assert stayed and share > 0.6
    pushed = render_rgbd([*scene, *robot, SceneObject("cup", cup, make_T(t=[0.55, -0.25, 0.80]), instance_id=2)],
                         K, T_wc)
    assert source_left_behind(pushed.depth, K, T_wc, source, plane, robot_meshes, target)[0]  # pushed 16 cm away
    lifted = render_rgbd([*scene, *robot, SceneObject("cup", cup, make_T(t=[0.6, -0.1, 0.88]), instance_id=2)], K, T_wc)
    stayed, share = source_left_behind(lifted.depth, K, T_wc, source, plane, robot_meshes, target)
    assert not stayed and share < 0.1
    # the view says so only where it sees the foot's place: a hand in front of it leaves it blind
    foot = source[plane.height(source) < 0.04]
    assert foot_in_view(render_rgbd(scene, K, T_wc).depth, K, T_wc, foot) > 0.9  # the place empty
    assert foot_in_view(lifted.depth, K, T_wc, foot) > 0.5  # the lifted cup and the palm hide some of it
    wall = trimesh.creation.box([0.02, 0.30, 0.40])
    T_wall = make_T(t=[0.45, -0.1, 0.95])  # between the camera and the cup's place
    hidden = render_rgbd([*scene, SceneObject("robot/wall", wall, T_wall, instance_id=5)], K, T_wc)
    assert foot_in_view(hidden.depth, K, T_wc, foot) < 0.1
