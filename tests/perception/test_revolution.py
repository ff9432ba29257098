"""Bodies of revolution: the axis of a partial view, the symmetry test (a bottle is one, a mug
with its handle in view is not), and the profile registration that recovers a tilted bottle's
pose up to its spin, which it leaves as the start had it. Views rendered with our ray caster."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vil_app.geometry.se3 import apply_T, make_T, rotation_angle_deg, rotvec_to_matrix
from vil_app.objects import get_category
from vil_app.perception.revolution import Profile, fit_axis, is_revolution, register_to_profile
from vil_app.perception.scene import pointmap_world
from vil_app.rendering.camera import Intrinsics, look_at
from vil_app.rendering.noise import DepthNoise
from vil_app.rendering.raycast import Renderer, SceneObject

K = Intrinsics(width=200, height=180, fx=260.0, fy=260.0, cx=99.5, cy=89.5)
T_WC = look_at(np.array([0.45, -0.35, 0.45]), np.array([0.0, 0.0, 0.08]))
UP = np.array([0.0, 0.0, 1.0])


def _view(mesh: trimesh.Trimesh, T_world_obj: np.ndarray, seed: int = 0) -> np.ndarray:
    """World points of the object alone, one noisy depth view."""
    fr = Renderer().render([SceneObject("obj", mesh, T_world_obj)], K, T_WC, noise=DepthNoise(), rng=np.random.default_rng(seed))
    pw = pointmap_world(fr.depth.astype(np.float64), K, T_WC)
    P = pw[(fr.seg > 0) & np.isfinite(pw[..., 0])]
    return P[:: max(1, len(P) // 1500)]


@pytest.fixture(scope="module")
def bottle() -> trimesh.Trimesh:
    return get_category("bottle").sample("test", 0).mesh


def test_a_bottle_view_is_a_body_of_revolution_about_its_axis(bottle: trimesh.Trimesh) -> None:
    T = make_T(rotvec_to_matrix([0.0, 0.0, 0.7]), [0.02, 0.01, 0.0])
    axis = fit_axis(_view(bottle, T), UP)
    assert is_revolution(axis)
    assert np.degrees(np.arccos(min(1.0, abs(axis.direction @ UP)))) < 3.0
    # the axis passes through the bottle's centre line (x, y of its placement)
    off = (axis.point - T[:3, 3]) - ((axis.point - T[:3, 3]) @ UP) * UP
    assert np.linalg.norm(off) < 0.004


def test_a_mug_with_its_handle_in_view_is_not() -> None:
    mug = get_category("mug").sample("test", 0)
    # turn the handle (the mug's +x side) towards the camera's side
    yaw = np.arctan2(T_WC[1, 3], T_WC[0, 3])
    axis = fit_axis(_view(mug.mesh, make_T(rotvec_to_matrix([0.0, 0.0, yaw + 0.6]))), UP)
    assert not is_revolution(axis)


def test_profile_registration_recovers_a_tilted_bottle_but_keeps_the_start_spin(bottle: trimesh.Trimesh) -> None:
    T_rest = make_T(rotvec_to_matrix([0.0, 0.0, 0.3]), [0.0, 0.0, 0.0])
    rest = _view(bottle, T_rest, seed=1)
    axis = fit_axis(rest, UP)
    profile = Profile(rest, axis, floor_height=float(-(axis.point @ UP) / (axis.direction @ UP)))
    # held and tilted over by 110 deg about a point 8 cm up, moved 16 cm up: now the camera sees its base and another side
    R_true = rotvec_to_matrix([1.92, 0.0, 0.0])
    M_true = make_T(R_true, np.array([0.03, 0.04, 0.24]) - R_true @ [0.0, 0.0, 0.08])
    view = _view(bottle, M_true @ T_rest, seed=2)
    d = T_rest[:3, :3] @ UP
    spin = rotvec_to_matrix(d * np.radians(40.0))  # a hand that got the spin 40 deg wrong ...
    tilt = rotvec_to_matrix([0.0, np.radians(12.0), 0.0])  # ... the tilt 12 deg ...
    start = make_T(tilt @ M_true[:3, :3] @ spin, M_true[:3, 3] + [0.02, -0.015, 0.01])  # ... and 2.7 cm
    M, fit = register_to_profile(profile, view, [start])
    assert fit > 0.9
    # the axis and the position along it are the view's ...
    ends = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.15]]) @ T_rest[:3, :3].T + T_rest[:3, 3]
    assert np.linalg.norm(apply_T(M, ends) - apply_T(M_true, ends), axis=1).max() < 0.006
    # ... and the spin is the start's: M is the start turned (minimally) to the true axis; the
    # registration does not guess what the view cannot show
    a, b = start[:3, :3] @ d, R_true @ d
    ax = np.cross(a, b)
    turn = rotvec_to_matrix(ax / np.linalg.norm(ax) * np.arctan2(np.linalg.norm(ax), a @ b))
    assert rotation_angle_deg(M[:3, :3], turn @ start[:3, :3]) < 3.0
    assert rotation_angle_deg(M[:3, :3], R_true) > 20.0  # (the true spin is 40 deg away)
