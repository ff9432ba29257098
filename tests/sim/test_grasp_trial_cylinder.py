"""Floating-hand grasp trials on a cylinder: closes and lifts it, failure reasons, determinism."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T
from vil_app.objects.base import ObjectInstance
from vil_app.sim.grasp_trial import GraspTrialWorld, run_grasp_trials


def _cylinder() -> ObjectInstance:
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.15, sections=32)
    mesh.apply_translation([0, 0, 0.075])
    return ObjectInstance("cylinder", "cylinder_r30", mesh, {})


# side grasp: approach along +x, fingers along +y around the body, hand x pointing down; the
# cylinder's axis at hand (., 0.02, 0.04), the hand.yaml grasp centre for a 6 cm object
SIDE = make_T(np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]), [0.0, 0.0, 0.07]) @ np.linalg.inv(
    make_T(t=[0.0, 0.02, 0.04])
)


def test_hand_closes_on_cylinder_and_lifts_it() -> None:
    world = GraspTrialWorld(_cylinder())
    res = world.run(SIDE, seed=0, record=True)
    assert res.success, res.reason
    assert res.drift_translation < 0.02
    assert len(res.contact_links) >= 3
    tr = res.trace
    assert tr is not None
    # the object was lifted with the hand by about 0.15 m
    assert tr.T_world_obj[-1][2, 3] - tr.T_world_obj[0][2, 3] > 0.13
    assert tr.finger_q.shape[1] == 14 and tr.finger_q[-1].max() > 0.5


def test_failure_reasons() -> None:
    world = GraspTrialWorld(_cylinder())
    inside = world.run(SIDE @ make_T(t=[0, 0, 0.02]), seed=0)
    assert not inside.success and inside.reason == "collision_at_approach"
    beside = world.run(SIDE @ make_T(t=[0.12, 0, 0.0]), seed=0)
    assert not beside.success and beside.reason == "no_contact"


def test_same_seed_same_result_and_workers_agree() -> None:
    obj = _cylinder()
    world = GraspTrialWorld(obj)
    a = world.run(SIDE, seed=5)
    b = world.run(SIDE, seed=5)
    assert (a.success, a.reason, a.steps) == (b.success, b.reason, b.steps)
    assert a.drift_translation == b.drift_translation
    poses = np.stack([SIDE, SIDE @ make_T(t=[0.12, 0, 0])])
    one = run_grasp_trials(obj, poses, seed=1, workers=1)
    two = run_grasp_trials(obj, poses, seed=1, workers=2)
    assert [r.reason for r in one] == [r.reason for r in two] == ["success", "no_contact"]
    assert one[0].drift_translation == two[0].drift_translation


def test_left_hand_mirror_grasp() -> None:
    from vil_app.sim.grasp_trial import GraspTrialConfig

    # the side grasp is symmetric in hand x, so the mirrored left hand holds the cylinder too
    res = GraspTrialWorld(_cylinder(), GraspTrialConfig(side="left")).run(SIDE, seed=0)
    assert res.success, res.reason


def test_on_table_the_object_rests_and_the_side_grasp_lifts_it() -> None:
    from vil_app.sim.grasp_trial import GraspTrialConfig

    obj = _cylinder()
    world = GraspTrialWorld(obj, GraspTrialConfig(on_table=True))
    assert abs(world.table_top - 0.6) < 1e-6  # the cylinder's base is at its frame's origin
    res = world.run(SIDE, seed=0, record=True)
    assert res.success, res.reason
    tr = res.trace
    assert tr is not None
    # it stood on the table (gravity on) while the hand approached, then rose with the hand
    z0 = tr.T_world_obj[0][2, 3]
    assert abs(z0 - world.table_top) < 0.003
    assert tr.T_world_obj[-1][2, 3] - z0 > 0.13


def test_on_table_a_grasp_from_below_fails_that_holds_in_the_air() -> None:
    from vil_app.geometry.se3 import invert_T, rotvec_to_matrix
    from vil_app.sim.grasp_trial import GraspTrialConfig

    obj = _cylinder()
    R = rotvec_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))  # lying: the axis along world y
    T0 = make_T(R, [0.0, 0.0, 0.6])
    # the palm under the lying cylinder's middle, approaching upwards (world +z), fingers along x
    centre = (T0 @ np.array([0.0, 0.0, 0.075, 1.0]))[:3]
    T_world_palm = make_T(np.column_stack([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]]), centre) @ invert_T(
        make_T(t=[0.0, 0.02, 0.04]))
    T_obj_hand = invert_T(T0) @ T_world_palm
    floating = GraspTrialWorld(obj, GraspTrialConfig(), R)
    assert floating.run(T_obj_hand, seed=0).success
    on_table = GraspTrialWorld(obj, GraspTrialConfig(on_table=True), R)
    assert abs(on_table.table_top - (0.6 - 0.03)) < 1e-3  # the lying cylinder's lowest point
    res = on_table.run(T_obj_hand, seed=0)
    assert not res.success and res.reason == "collision_at_approach"


def test_a_grasp_that_holds_the_shake_can_fail_when_the_task_turns_it() -> None:
    from vil_app.geometry.se3 import rotvec_to_matrix
    from vil_app.sim.grasp_trial import GraspTrialConfig

    # a 26 cm cylinder held 4 cm above its base survives the lift, shake and hold upright, but
    # tilted 90 deg (a pour) it swings about the fingers; held at its middle it stays put
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.26, sections=32)
    mesh.apply_translation([0, 0, 0.13])
    world = GraspTrialWorld(ObjectInstance("cylinder", "cylinder_tall", mesh, {}), GraspTrialConfig(on_table=True))
    tilt = rotvec_to_matrix(np.radians(90.0) * np.array([0.0, 1.0, 0.0]))
    low, middle = SIDE @ make_T(t=[0.03, 0.0, 0.0]), SIDE @ make_T(t=[-0.06, 0.0, 0.0])  # hand x points down
    assert world.run(low, seed=0).success
    turned = world.run(low, seed=0, task_turn=tilt)
    assert turned.reason == "dropped_when_turned" and turned.drift_rotation_deg > 25.0
    held = world.run(middle, seed=0, task_turn=tilt)
    assert held.success, held.reason
    assert held.drift_rotation_deg < 25.0


def test_instance_trials_hold_where_each_instance_is() -> None:
    """Each pose on each instance: the side grasp holds the 30 and 35 mm cylinders, the same
    hand 12 cm beside them closes on nothing; the matrix is the same with one worker or two."""
    from vil_app.sim.grasp_trial import run_instance_grasp_trials

    def cyl(r: float) -> ObjectInstance:
        mesh = trimesh.creation.cylinder(radius=r, height=0.15, sections=32)
        mesh.apply_translation([0, 0, 0.075])
        return ObjectInstance("cylinder", f"cylinder_r{round(r * 1000)}", mesh, {})

    objs = (cyl(0.03), cyl(0.035), cyl(0.03))
    far = SIDE @ make_T(t=[0.12, 0, 0])
    poses = np.stack([SIDE, far])
    one = run_instance_grasp_trials(objs, poses, seed=3, workers=1)
    assert one.shape == (2, 3)
    assert one[0].all() and not one[1].any()
    two = run_instance_grasp_trials(objs, poses, seed=3, workers=2)
    assert (one == two).all()
