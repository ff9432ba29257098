"""Geometric registration of object-frame transfers: free-space scoring and ICP from bad starts,
on the canonical mug seen in one rendered, noisy view."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from vil_app.geometry.se3 import apply_T, make_T, rotation_angle_deg
from vil_app.mimo.dataset import render_partial_cloud
from vil_app.mimo.transfer import (RegistrationConfig, TransferResult, ViewEvidence, free_space_violation,
                                  register_starts, rest_on_plane, snap_up_axis)
from vil_app.objects import get_category

VIEW = np.array([-0.6, -0.5, 0.7])  # from the mug towards the camera
DIST = 0.75


@pytest.fixture(scope="module")
def view():
    mug = get_category("mug").canonical()
    T = make_T(Rotation.from_euler("z", 35, degrees=True).as_matrix(), [0.55, -0.1, 0.8])
    rng = np.random.default_rng(3)
    partial = render_partial_cloud(mug.mesh, T, VIEW, DIST, 320, True, rng)
    centre = T[:3, :3] @ mug.mesh.bounds.mean(axis=0) + T[:3, 3]
    camera = centre + DIST * VIEW / np.linalg.norm(VIEW)
    ref = np.asarray(trimesh.sample.sample_surface(mug.mesh, 1500, seed=0)[0])
    return mug, T, partial, camera, ref, centre


def _about_centre(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    return make_T(R, centre - R @ centre)


def test_free_space_flags_a_flipped_and_a_shifted_mug(view) -> None:
    _, T, partial, camera, ref, centre = view
    assert len(partial) > 200
    true = free_space_violation(apply_T(T, ref), partial, camera)
    flipped = free_space_violation(apply_T(_about_centre(Rotation.from_euler("x", 180, degrees=True).as_matrix(),
                                                         centre) @ T, ref), partial, camera)
    towards = camera - centre
    shifted = free_space_violation(apply_T(make_T(t=0.03 * towards / np.linalg.norm(towards)) @ T, ref), partial,
                                   camera)
    assert true < 0.03
    assert flipped > true + 0.05
    assert shifted > 0.2


def test_registration_recovers_the_pose_from_wrong_starts(view) -> None:
    _, T, partial, camera, ref, centre = view
    flip = _about_centre(Rotation.from_euler("x", 180, degrees=True).as_matrix(), centre) @ T
    turned = _about_centre(Rotation.from_euler("z", 70, degrees=True).as_matrix(), centre) @ T
    starts = TransferResult(flip, 1.0, np.stack([flip, turned]), np.array([1.0, 2.0]), 0, 0.0)
    # a perfect completion stands in for MIMO's: this tests the geometric part alone
    full = apply_T(T, np.asarray(trimesh.sample.sample_surface(get_category("mug").canonical().mesh, 1500, seed=5)[0]))
    out = register_starts(starts, ref, full, ViewEvidence(partial, camera), RegistrationConfig())
    assert rotation_angle_deg(out.T[:3, :3], T[:3, :3]) < 10.0
    assert np.linalg.norm(out.T[:3, 3] - T[:3, 3]) < 0.01
    # ICP alone stays in the wrong azimuth (the body is nearly axisymmetric): the sweep is needed
    only = register_starts(starts, ref, full, ViewEvidence(partial, camera), RegistrationConfig(azimuth_steps=1))
    assert rotation_angle_deg(only.T[:3, :3], T[:3, :3]) > 30.0
    assert out.fit < only.fit



def test_snap_up_axis_levels_a_small_tilt_only(view) -> None:
    _, T, _, _, ref, centre = view
    c_ref = ref.mean(axis=0)
    tilted = _about_centre(Rotation.from_euler("x", 12, degrees=True).as_matrix(), centre) @ T
    up = np.array([0.0, 0.0, 1.0])
    s = snap_up_axis(tilted, c_ref, up, 20.0)
    assert np.isclose(s[2, 2], 1.0)
    placed = lambda M: M[:3, :3] @ c_ref + M[:3, 3]  # noqa: E731
    assert np.allclose(placed(s), placed(tilted))  # turned about the object's centre
    flipped = _about_centre(Rotation.from_euler("x", 170, degrees=True).as_matrix(), centre) @ T
    assert np.isclose(snap_up_axis(flipped, c_ref, up, 20.0)[2, 2], -1.0)  # upside down stays upside down, levelled
    lying = _about_centre(Rotation.from_euler("x", 60, degrees=True).as_matrix(), centre) @ T
    assert np.array_equal(snap_up_axis(lying, c_ref, up, 20.0), lying)


def test_rest_on_plane_puts_a_tilted_floating_estimate_on_the_table(view) -> None:
    mug, T, _, _, ref, centre = view
    base = T[2, 3] + mug.mesh.bounds[0, 2]
    plane = np.array([0.0, 0.0, 1.0, -base])  # z = base
    est = make_T(t=[0.0, 0.0, 0.015]) @ _about_centre(Rotation.from_euler("y", 8, degrees=True).as_matrix(), centre) @ T
    out = rest_on_plane(est, ref, plane, 20.0)
    assert np.isclose(out[2, 2], 1.0)
    assert abs(float(apply_T(out, ref)[:, 2].min()) - base) < 1e-9
    lying = _about_centre(Rotation.from_euler("y", 80, degrees=True).as_matrix(), centre) @ T
    assert np.array_equal(rest_on_plane(lying, ref, plane, 20.0), lying)  # not resting upright: unchanged


def test_upright_evidence_rules_out_an_upside_down_frame(view) -> None:
    mug, T, partial, camera, ref, centre = view
    flip = _about_centre(Rotation.from_euler("x", 180, degrees=True).as_matrix(), centre) @ T
    starts = TransferResult(flip, 1.0, flip[None], np.array([1.0]), 0, 0.0)
    # a completion that came out upside down (as the poorly trained container field's did)
    wrong = apply_T(flip, np.asarray(trimesh.sample.sample_surface(mug.mesh, 1500, seed=5)[0]))
    plane = np.array([0.0, 0.0, 1.0, -(T[2, 3] + mug.mesh.bounds[0, 2])])
    free = register_starts(starts, ref, wrong, ViewEvidence(partial, camera, plane), RegistrationConfig())
    assert free.T[2, 2] < 0.0  # the completion wins: upside down
    up = register_starts(starts, ref, wrong, ViewEvidence(partial, camera, plane, upright=True), RegistrationConfig())
    assert up.T[2, 2] > np.cos(np.radians(RegistrationConfig().upright_deg))


def test_poses_are_scored_resting_on_the_table() -> None:
    """An upright bottle of another size than the reference, with only an upside-down start
    (the canonical frame's height as a flipped descriptor start leaves it): scored as returned,
    on the table, the sweep's upright pose wins; scored where ICP left them, it did not."""
    bottle = get_category("bottle")
    inst = bottle.sample("test", 1)
    table_z = 0.75
    T = make_T(Rotation.from_euler("z", 20, degrees=True).as_matrix(), [0.55, -0.1, table_z - inst.mesh.bounds[0, 2]])
    rng = np.random.default_rng(4)
    partial = render_partial_cloud(inst.mesh, T, VIEW, DIST, 320, True, rng)
    centre = T[:3, :3] @ inst.mesh.bounds.mean(axis=0) + T[:3, 3]
    camera = centre + DIST * VIEW / np.linalg.norm(VIEW)
    full = apply_T(T, np.asarray(trimesh.sample.sample_surface(inst.mesh, 1500, seed=5)[0]))
    canon = bottle.canonical().mesh
    ref = np.asarray(trimesh.sample.sample_surface(canon, 1500, seed=0)[0])
    T0 = make_T(T[:3, :3], centre - T[:3, :3] @ canon.bounds.mean(axis=0))  # the canonical body centred on it
    flip = _about_centre(Rotation.from_euler("x", 180, degrees=True).as_matrix(), centre) @ T0
    starts = TransferResult(flip, 1.0, flip[None], np.array([1.0]), 0, 0.0)
    plane = np.array([0.0, 0.0, 1.0, -table_z])
    out = register_starts(starts, ref, full, ViewEvidence(partial, camera, plane), RegistrationConfig())
    old = register_starts(starts, ref, full, ViewEvidence(partial, camera, plane), RegistrationConfig(score_at_rest=False))
    assert old.T[2, 2] < -0.99  # scored where ICP left them, the upside-down pose won
    assert out.T[2, 2] > 0.99
    assert abs(float(apply_T(out.T, ref)[:, 2].min()) - table_z) < 1e-6
