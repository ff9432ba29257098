"""Physical pour / place trials with the floating hand on primitive cup and tray meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.objects.base import ObjectInstance
from vil_app.sim.rearrange import run_rearrange_trial


def _open_cylinder(name: str, radius: float, height: float, wall: float) -> ObjectInstance:
    outer = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
    outer.apply_translation([0, 0, height / 2])
    inner = trimesh.creation.cylinder(radius=radius - wall, height=height, sections=48)
    inner.apply_translation([0, 0, height / 2 + wall])
    return ObjectInstance(name, name, trimesh.boolean.difference([outer, inner], engine="manifold"), {})


@pytest.mark.slow
def test_pour_and_place_trials(tmp_path) -> None:
    tray = _open_cylinder("tray", 0.12, 0.04, 0.005)
    cup = _open_cylinder("cup", 0.035, 0.12, 0.004)
    # side grasp high on the cup body (hand.yaml grasp centre for a 7 cm object)
    R = np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]])
    T_src_hand = make_T(R, [0, 0, 0.09]) @ np.linalg.inv(make_T(t=[0, 0.0225, 0.045]))
    T_wt = make_T(t=[0.6, 0, 0.75])
    place = run_rearrange_trial("place", cup, tray, T_src_hand, T_wt, make_T(t=[0, 0, 0.008]), record=True)
    assert place.success, place.reason
    assert place.trace is not None and {"grasp", "transport", "place"} <= set(place.trace.phase)
    miss = run_rearrange_trial("place", cup, tray, T_src_hand, T_wt, make_T(t=[0.25, 0, 0.008]))
    assert not miss.success and "outside_container" in miss.reason
    Rp = rotvec_to_matrix([np.radians(120), 0, 0])
    opening = np.array([0, 0, 0.12])
    pour = run_rearrange_trial("pour", cup, tray, T_src_hand, T_wt, make_T(Rp, np.array([0, 0, 0.09]) - Rp @ opening))
    assert pour.success, pour.reason
    upright = run_rearrange_trial("pour", cup, tray, T_src_hand, T_wt, make_T(t=[0, 0, 0.09]))
    assert not upright.success and "not_tilted" in upright.reason

    from vil_app.sim.viz import log_rearrange_trial
    from vil_app.viz.core import close_recording, open_recording, read_entity_paths

    rec = open_recording("vil-app-test", tmp_path / "r.rrd")
    log_rearrange_trial(rec, "sim/rearrange", place, cup.mesh, tray.mesh)
    close_recording(rec)
    paths = {p.lstrip("/") for p in read_entity_paths(tmp_path / "r.rrd")}
    assert {"sim/rearrange/source", "sim/rearrange/target", "sim/rearrange/hand/palm"} <= paths
