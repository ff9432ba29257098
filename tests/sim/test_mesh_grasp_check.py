"""Grasp checks at execution on a world-frame mesh (a reconstruction) standing on a table."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.sim.grasp_trial import GraspCheckConfig, GraspTrialConfig, MeshGraspChecker
from vil_app.sim.scene import PhysicsConfig

# a light (170 g) capsule: the side grasp holds it with a wide margin, so the test is about the
# set-up (cut, table, world frame), not about a grasp at the edge of slipping
LIGHT = GraspCheckConfig(trial=GraspTrialConfig(on_table=True, physics=PhysicsConfig(object_density=400.0)))

# a side grasp of an upright cylinder of radius 3 cm (see test_grasp_trial_cylinder.SIDE), in the
# cylinder's frame (base at the origin)
SIDE = make_T(np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]), [0.0, 0.0, 0.07]) @ np.linalg.inv(
    make_T(t=[0.0, 0.02, 0.04]))


def _capsule_in_world(x: float, y: float, table: float) -> trimesh.Trimesh:
    """An upright capsule (rounded underside, like a one-view reconstruction) resting on the table."""
    m = trimesh.creation.capsule(height=0.11, radius=0.03, count=[24, 24])
    m.apply_translation([x, y, table + 0.085])  # its lowest point on the table
    return m


def test_rounded_underside_is_cut_flat_and_the_side_grasp_holds() -> None:
    table = 0.75
    mesh = _capsule_in_world(0.55, -0.2, table)
    checker = MeshGraspChecker(mesh, LIGHT, "right", table)
    base = checker.obj.mesh
    assert base.is_watertight and abs(base.bounds[0][2]) < 1e-6
    down = base.face_normals[:, 2] < -0.99
    assert base.area_faces[down].sum() > 0.8 * np.pi * 0.02**2  # a flat disc to stand on
    # the capsule's frame in the world: its axis at (0.55, -0.2), the cut base 8 mm above its lowest point
    T_world_base = make_T(t=[0.55, -0.2, table + 0.008])
    held = checker.check(T_world_base @ SIDE, 0)
    assert held.success, held.reason
    beside = checker.check(T_world_base @ SIDE @ make_T(t=[0.12, 0.0, 0.0]), 1)
    assert not beside.success and beside.reason == "no_contact"


def test_a_mesh_through_the_table_is_cut_at_the_table() -> None:
    mesh = _capsule_in_world(0.5, 0.0, 0.74)  # 1 cm below the table top at 0.75
    checker = MeshGraspChecker(mesh, GraspCheckConfig(), "right", 0.75)
    assert abs(checker.T_world_ref[2, 3] - 0.75) < 1e-6
    assert abs(checker.obj.mesh.bounds[1][2] - (0.74 + 0.17 - 0.75)) < 1e-3


def test_a_mesh_below_the_table_is_a_clear_error() -> None:
    mesh = _capsule_in_world(0.5, 0.0, 0.40)  # wholly under a table top at 0.75
    with pytest.raises(VilError, match="cannot be cut at the table"):
        MeshGraspChecker(mesh, GraspCheckConfig(), "right", 0.75)


def test_a_closed_hand_touching_the_object_beside_fails_the_check() -> None:
    table = 0.75
    mesh = _capsule_in_world(0.55, -0.2, table)
    T_world_base = make_T(t=[0.55, -0.2, table + 0.008])
    # the side grasp approaches along world +x: its fingers curl round the far (+x) side
    near = trimesh.creation.box(bounds=[[0.55 + 0.035, -0.28, table], [0.55 + 0.10, -0.12, table + 0.15]])
    far = near.copy().apply_translation([0.25, 0.0, 0.0])
    blocked = MeshGraspChecker(mesh, LIGHT, "right", table, obstacles_world=(near,)).check(T_world_base @ SIDE, 0)
    assert not blocked.success and blocked.reason == "obstacle_contact"
    clear = MeshGraspChecker(mesh, LIGHT, "right", table, obstacles_world=(far,)).check(T_world_base @ SIDE, 0)
    assert clear.success, clear.reason


def test_a_held_grasp_is_confirmed_by_more_shakes_and_a_miss_is_tried_once() -> None:
    """``confirmations`` trials (each shaken in other directions) for a grasp that holds, one for
    a grasp that misses (only the shake is random, so a miss would miss again)."""
    from dataclasses import replace

    from vil_app.sim.grasp_trial import GraspTrialWorld

    table = 0.75
    checker = MeshGraspChecker(_capsule_in_world(0.55, -0.2, table), replace(LIGHT, confirmations=3), "right", table)
    T_world_base = make_T(t=[0.55, -0.2, table + 0.008])
    seeds: list[int] = []
    run = GraspTrialWorld.run

    def counted(self, T, seed=0, record=False, task_turn=None):  # the real trial, its seeds noted
        seeds.append(seed)
        return run(self, T, seed, record, task_turn)

    GraspTrialWorld.run = counted
    try:
        held = checker.check(T_world_base @ SIDE, 0)
        n_held = len(seeds)
        miss = checker.check(T_world_base @ SIDE @ make_T(t=[0.12, 0.0, 0.0]), 1)
    finally:
        GraspTrialWorld.run = run
    assert held.success and n_held == 3 and len(set(seeds[:3])) == 3
    assert not miss.success and len(seeds) == 4


def test_a_grasp_that_shoves_the_object_while_closing_is_not_counted_as_held() -> None:
    """``max_closing_shift``: the capsule's side grasp 1.5 cm further along the palm's z pushes
    the capsule about twice as far while the fingers close; both hold in the sim."""
    from dataclasses import replace

    table = 0.75
    checker = MeshGraspChecker(_capsule_in_world(0.55, -0.2, table), LIGHT, "right", table)
    T_world_base = make_T(t=[0.55, -0.2, table + 0.008])
    centred = checker.check(T_world_base @ SIDE, 0)
    shoving = checker.check(T_world_base @ SIDE @ make_T(t=[0.0, 0.0, -0.015]), 1)
    assert centred.success and shoving.success
    assert shoving.closing_translation > centred.closing_translation + 0.005
    limit = 0.5 * (centred.closing_translation + shoving.closing_translation)
    strict = replace(LIGHT, max_closing_shift=limit)
    assert strict.verdict(centred) == "success"
    assert strict.verdict(shoving) == "pushed_while_closing"
    assert LIGHT.verdict(shoving) == "success"  # the default 5 cm lets it through
    assert replace(LIGHT, max_closing_shift=None).verdict(shoving) == "success"


@pytest.mark.parametrize("override, field", [
    ("grasp_check.max_lift_shift=-0.01", "max_lift_shift"),
    ("grasp_check.confirmations=0", "confirmations"),
    ("grasp_check.max_closing_shift=0", "max_closing_shift"),
    ("grasp_check.trial.turn_drift_translation=0", "turn_drift_translation"),
    ("grasp_check.trial.turn_drift_rotation_deg=-5", "turn_drift_rotation_deg"),
])
def test_thresholds_that_would_quietly_change_every_check_are_refused(override: str, field: str) -> None:
    from vil_app.config import load_config
    from vil_app.pipeline.execute import ExecuteConfig

    with pytest.raises(VilError, match=field):
        load_config(ExecuteConfig, None, [override])
    # None switches the loose-lift deferral off, which is allowed
    assert load_config(ExecuteConfig, None, ["grasp_check.max_lift_shift=null"]).grasp_check.max_lift_shift is None


def test_the_simulated_mass_follows_the_given_solid_volume() -> None:
    """A reconstruction's thin walls make it light; given the volume of material it should have,
    the check's body weighs that much (here 3 times the capsule's own), inertia alike."""
    table = 0.75
    mesh = _capsule_in_world(0.55, -0.2, table)
    T_world_base = make_T(t=[0.55, -0.2, table + 0.008])
    plain = MeshGraspChecker(mesh, LIGHT, "right", table)
    vol = float(plain.obj.mesh.volume)
    heavy = MeshGraspChecker(mesh, LIGHT, "right", table, solid_volume=3.0 * vol)
    assert plain.mass_scale == 1.0 and np.isclose(heavy.mass_scale, 3.0)
    bodies = []
    for c in (plain, heavy):
        assert c.check(T_world_base @ SIDE, 0).success
        assert c._world is not None
        bodies.append(c._world.body)
    assert np.isclose(bodies[0].mass, vol * 400.0, rtol=1e-3)
    assert np.isclose(bodies[1].mass, 3.0 * bodies[0].mass, rtol=1e-3)
    assert np.allclose(bodies[1].inertia, 3.0 * np.asarray(bodies[0].inertia), rtol=1e-3)
