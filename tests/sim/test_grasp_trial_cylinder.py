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
