"""Sim episodes in Rerun: grasp trial and robot state on the sim_time timeline."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T
from vil_app.objects.base import ObjectInstance
from vil_app.sim.grasp_trial import GraspTrialWorld
from vil_app.sim.robot_sim import RobotSim
from vil_app.sim.viz import log_grasp_trial, log_robot_state
from vil_app.viz.core import close_recording, open_recording, read_entity_paths


def test_grasp_trial_and_robot_state_recorded(tmp_path) -> None:
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.15, sections=32)
    mesh.apply_translation([0, 0, 0.075])
    obj = ObjectInstance("cylinder", "c", mesh, {})
    T = make_T(np.column_stack([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]), [0.0, 0.0, 0.07]) @ np.linalg.inv(
        make_T(t=[0.0, 0.02, 0.04])
    )
    res = GraspTrialWorld(obj).run(T, seed=0, record=True)
    path = tmp_path / "sim.rrd"
    rec = open_recording("vil-app-test", path)
    log_grasp_trial(rec, "sim/trial_0", res, obj.mesh)
    sim = RobotSim()
    sim.add_object(obj, make_T(t=[0.6, -0.1, 0.75]), "cyl")
    done = log_robot_state(rec, sim)
    sim.step(10)
    log_robot_state(rec, sim, camera_root=None, meshes_logged=done)
    close_recording(rec)
    paths = read_entity_paths(path)
    for ent in ["/sim/trial_0/object", "/sim/trial_0/hand/palm", "/sim/trial_0/hand_state/q00", "/sim/trial_0/result",
                "/execute/world/robot/right_palm", "/execute/world/objects/cyl", "/execute/head_camera/depth"]:
        assert ent in paths or ent.lstrip("/") in paths, ent
