"""Approach paths against obstacle points: the primitive kept when free, replaced by an
up-over-down transit when it would sweep the hand through an object, and no path when the
grasp's entry legs are blocked."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T
from vil_app.grasping.collision import hand_spheres
from vil_app.grasping.hand_model import load_hand
from vil_app.motion.approach import (
    ApproachConfig,
    HandPathChecker,
    densify,
    hover_pose,
    plan_approach,
)

CFG = ApproachConfig()


def _checker(points: np.ndarray) -> HandPathChecker:
    c, r, _ = hand_spheres(load_hand())
    return HandPathChecker(c, r, points, CFG)


def _cylinder(x: float, y: float, height: float, radius: float = 0.04) -> np.ndarray:
    m = trimesh.creation.cylinder(radius=radius, height=height)
    m.apply_translation([x, y, 0.75 + height / 2])
    return np.asarray(trimesh.sample.sample_surface(m, 3000, seed=0)[0])


def _top_down_grasp(x: float, y: float, z: float) -> np.ndarray:
    # approach axis (hand z) pointing down
    return make_T(np.diag([1.0, -1.0, -1.0]), [x, y, z])


def test_free_primitive_is_kept() -> None:
    scene = _checker(_cylinder(0.6, -0.2, 0.10))
    T_now = _top_down_grasp(0.3, -0.4, 1.2)
    T_grasp = _top_down_grasp(0.6, -0.2, 0.90)
    primitive = densify(T_now, [hover_pose(T_grasp, CFG)], 0.05)[:-1]
    path = plan_approach(T_now, T_grasp, primitive, scene, CFG)
    assert path is not None and path.kind == "primitive" and path.entry == "hover"
    assert not scene.path_collides(T_now, path.transit + [path.T_entry, path.T_pre])


def test_sweep_through_a_tall_object_goes_over_it() -> None:
    tall = _cylinder(0.45, -0.3, 0.30)  # stands between the hand and the grasped object
    scene = _checker(np.vstack([tall, _cylinder(0.6, -0.2, 0.10)]))
    T_now = _top_down_grasp(0.3, -0.4, 0.95)
    T_grasp = _top_down_grasp(0.6, -0.2, 0.90)
    primitive = densify(T_now, [hover_pose(T_grasp, CFG)], 0.05)[:-1]  # straight through the tall one
    assert scene.path_collides(T_now, primitive + [hover_pose(T_grasp, CFG)])
    path = plan_approach(T_now, T_grasp, primitive, scene, CFG)
    assert path is not None and path.kind == "over"
    assert not scene.path_collides(T_now, path.transit + [path.T_pre])
    assert max(T[2, 3] for T in path.transit) > tall[:, 2].max()
    steps = np.linalg.norm(np.diff([T[:3, 3] for T in [T_now] + path.transit], axis=0), axis=1)
    assert steps.max() <= CFG.waypoint_spacing + 1e-9


def test_blocked_entry_gives_no_path() -> None:
    # the grasp's pre-grasp pose lies inside a wide obstacle
    T_grasp = _top_down_grasp(0.6, -0.2, 0.90)
    T_pre = T_grasp @ make_T(t=[0.0, 0.0, -CFG.pregrasp_offset])
    box = trimesh.creation.box([0.4, 0.4, 0.4])
    box.apply_translation(T_pre[:3, 3])
    scene = _checker(np.asarray(trimesh.sample.sample_surface(box, 5000, seed=0)[0]))
    assert plan_approach(_top_down_grasp(0.3, -0.4, 1.2), T_grasp, None, scene, CFG) is None
