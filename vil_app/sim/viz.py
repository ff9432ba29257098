"""Rerun logging of simulation episodes on the ``sim_time`` timeline.

- Rearrangement trials (``log_rearrange_trial``): ``<root>/{source,target}``, ``<root>/hand/<link>``,
  ``<root>/phase``, ``<root>/result``.
- Grasp trials (``log_grasp_trial``): ``<root>/object`` (mesh, pose per sample), ``<root>/hand/
  <link>`` (collision meshes, pose per sample), ``<root>/hand_state/<joint>`` (finger joint
  scalars), ``<root>/phase`` and ``<root>/result`` (text).
- Robot scenes (``log_robot_state``): ``<root>/robot/<link>`` transforms (meshes static once),
  ``<root>/objects/<name>``, and the head camera (``<camera_root>`` pinhole + rgb/depth/seg).
The caller passes the recording stream; these helpers never drive the simulation.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import rerun as rr

from vil_app.paths import robots_dir
from vil_app.robots.armar_de import urdf_link_meshes
from vil_app.viz.core import TIMELINE_SIM, log_mesh, log_pose

if TYPE_CHECKING:
    import trimesh

    from vil_app.sim.grasp_trial import GraspTrialResult
    from vil_app.sim.rearrange import RearrangeTrialResult
    from vil_app.sim.robot_sim import RobotSim


def _set_time(rec: rr.RecordingStream, t: float) -> None:
    rec.set_time(TIMELINE_SIM, duration=float(t))


def log_grasp_trial(
    rec: rr.RecordingStream,
    root: str,
    result: GraspTrialResult,
    obj_mesh: trimesh.Trimesh,
    side: str = "right",
) -> None:
    """Log a recorded grasp trial (``run(..., record=True)``) under ``root`` (e.g. ``sim/trial_0``)."""
    trace = result.trace
    if trace is None:
        raise ValueError("the trial was not recorded; run it with record=True")
    log_mesh(rec, f"{root}/object", obj_mesh, color=(200, 180, 120), static=True)
    meshes = _log_hand_meshes(rec, root, trace.link_poses, side)
    last_phase = None
    for k, t in enumerate(trace.times):
        _set_time(rec, t)
        log_pose(rec, f"{root}/object", trace.T_world_obj[k])
        for j, v in enumerate(trace.finger_q[k]):
            rec.log(f"{root}/hand_state/q{j:02d}", rr.Scalars([float(v)]))
        last_phase = _log_hand_step(rec, root, trace, meshes, k, last_phase)
    rec.log(
        f"{root}/result",
        rr.TextLog(
            f"{result.reason} drift {result.drift_translation:.4f} m; contacts {', '.join(result.contact_links)}"
        ),
    )


def log_rearrange_trial(
    rec: rr.RecordingStream,
    root: str,
    result: RearrangeTrialResult,
    source_mesh: trimesh.Trimesh,
    target_mesh: trimesh.Trimesh,
    side: str = "right",
) -> None:
    """Log a recorded rearrangement trial (``run_rearrange_trial(..., record=True)``):
    ``<root>/source``, ``<root>/target``, ``<root>/hand/<link>``, ``<root>/phase``, ``<root>/result``."""
    trace = result.trace
    if trace is None:
        raise ValueError("the trial was not recorded; run it with record=True")
    log_mesh(rec, f"{root}/source", source_mesh, color=(200, 180, 120), static=True)
    log_mesh(rec, f"{root}/target", target_mesh, color=(120, 170, 200), static=True)
    meshes = _log_hand_meshes(rec, root, trace.link_poses, side)
    last_phase = None
    for k, t in enumerate(trace.times):
        _set_time(rec, t)
        log_pose(rec, f"{root}/source", trace.T_world_source[k])
        log_pose(rec, f"{root}/target", trace.T_world_target[k])
        last_phase = _log_hand_step(rec, root, trace, meshes, k, last_phase)
    rec.log(f"{root}/result", rr.TextLog(f"{result.reason}"))



def _log_hand_meshes(rec: rr.RecordingStream, root: str, link_names: object, side: str) -> dict[str, trimesh.Trimesh]:
    """Static meshes of the floating hand's links that a trace records, under ``<root>/hand``."""
    meshes = urdf_link_meshes(Path(robots_dir()) / "armar_de_hand" / f"armar_de_hand_{side}.urdf")
    for name in link_names:  # type: ignore[attr-defined]
        if name in meshes:
            log_mesh(rec, f"{root}/hand/{name}", meshes[name], color=(90, 110, 160), static=True)
    return meshes


def _log_hand_step(rec: rr.RecordingStream, root: str, trace: object, meshes: dict, k: int,
                   last_phase: str | None) -> str:
    """Hand link poses of sample ``k`` of a trace, and its phase when it changed."""
    for name, poses in trace.link_poses.items():  # type: ignore[attr-defined]
        if name in meshes:
            log_pose(rec, f"{root}/hand/{name}", poses[k])
    phase = trace.phase[k]  # type: ignore[attr-defined]
    if phase != last_phase:
        rec.log(f"{root}/phase", rr.TextLog(phase))
    return phase

def log_robot_state(
    rec: rr.RecordingStream,
    sim: RobotSim,
    root: str = "execute/world",
    camera_root: str | None = "execute/head_camera",
    meshes_logged: set[str] | None = None,
    time_offset: float = 0.0,
) -> set[str]:
    """Log the robot's links, the objects and (optionally) a head camera frame at the sim's
    current time (plus ``time_offset``, to put several episodes on one timeline). Returns the set of entities whose static meshes are logged (pass it back in to
    avoid re-logging them)."""
    from vil_app.sim.scene import T_from_pose
    from vil_app.viz.rgbd import log_rgbd

    done = set() if meshes_logged is None else meshes_logged
    _set_time(rec, time_offset + sim.time)
    robot = sim.robot
    for link in sim.links:
        mesh = robot.link_meshes.get(link.name)
        if mesh is None:
            continue
        ent = f"{root}/robot/{link.name}"
        if ent not in done:
            log_mesh(rec, ent, mesh, color=(110, 110, 125), static=True)
            done.add(ent)
        log_pose(rec, ent, T_from_pose(link.entity_pose))
    for name, (obj, entity) in sim.objects.items():
        ent = f"{root}/objects/{name}"
        if ent not in done:
            log_mesh(rec, ent, obj.mesh, color=(200, 180, 120), static=True)
            done.add(ent)
        log_pose(rec, ent, T_from_pose(entity.pose))
    if camera_root is not None:
        frame = sim.render_head_camera()
        log_rgbd(rec, camera_root, frame, robot.camera.intrinsics, sim.T_world_camera())
    return done
