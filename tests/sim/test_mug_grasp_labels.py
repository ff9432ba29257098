"""Grasp labels are physically meaningful on the canonical mug: designed handle and rim grasps
succeed; the same grasps moved 5 cm or turned 90 deg about the approach axis fail."""

from __future__ import annotations

import pytest

from vil_app.objects import get_category
from vil_app.sim.grasp_trial import GraspTrialWorld
from vil_app.sim.reference_grasps import (
    mug_handle_grasp,
    mug_rim_grasp,
    offset_grasp,
    rotated_about_approach,
)


@pytest.mark.slow
def test_mug_good_and_bad_grasps() -> None:
    mug = get_category("mug").canonical()
    world = GraspTrialWorld(mug)  # first run: CoACD decomposition (~30 s), then cached
    for name, T in [("handle", mug_handle_grasp(mug)), ("rim", mug_rim_grasp(mug))]:
        good = world.run(T, seed=0)
        assert good.success, f"{name}: {good.reason}"
        bad = {
            "offset_x": offset_grasp(T, [0.05, 0, 0]),
            "offset_back": offset_grasp(T, [0, 0, -0.05]),
            "rotated_90": rotated_about_approach(T, 90.0),
        }
        for bad_name, Tb in bad.items():
            res = world.run(Tb, seed=0)
            assert not res.success, f"{name} {bad_name} should fail"
            assert res.reason in ("no_contact", "collision_at_approach", "slipped_during_lift", "dropped_during_shake", "dropped_during_hold")
