"""Rearrangement trials with the real categories: mug rim grasp placed into the container and
bottle body grasp poured into the bowl."""

from __future__ import annotations

import numpy as np
import pytest

from vil_app.geometry.se3 import make_T
from vil_app.objects import get_category
from vil_app.sim.rearrange import pour_goal, run_rearrange_trial
from vil_app.sim.reference_grasps import bottle_body_grasp, mug_rim_grasp


@pytest.mark.slow
def test_mug_place_and_bottle_pour() -> None:
    T_wt = make_T(t=[0.6, 0.0, 0.75])
    mug, container = get_category("mug").canonical(), get_category("container").canonical()
    place = run_rearrange_trial("place", mug, container, mug_rim_grasp(mug), T_wt, make_T(t=[0, 0, 0.008]))
    assert place.success, place.reason
    bottle, bowl = get_category("bottle").canonical(), get_category("bowl").canonical()
    pour = run_rearrange_trial("pour", bottle, bowl, bottle_body_grasp(bottle), T_wt, pour_goal(bottle, bowl, [np.radians(120), 0, 0]))
    assert pour.success, pour.reason
