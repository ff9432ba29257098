"""Rearrangement trials (pour, place) and their success checks on final poses.

- **pour**: the grasped source is tilted over the target so that its opening points down
  (tilted more than ``min_tilt_deg`` from upright) and the opening's centre is above the target's
  opening, inside its rim (radially, with a margin) and not far above it.
- **place**: the source was released upright inside the container and rests there: upright
  within ``max_tilt_deg``, its footprint inside the container's inner footprint, no
  penetration of the container beyond ``max_penetration``, and it moved less than
  ``max_rest_motion`` during the last second.

Openings: a category's canonical frame is upright with the opening at the top (mug, bowl,
bottle, container), so the opening centre is the top of the mesh on its axis.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import apply_T, invert_T, make_T, rotation_angle_deg
from vil_app.objects.base import ObjectInstance
from vil_app.sim.hand import FloatingHand
from vil_app.sim.scene import (
    PhysicsConfig,
    T_from_pose,
    add_ground,
    add_mesh_actor,
    add_table,
    make_scene,
    rigid_body,
)

TaskKind = Literal["pour", "place"]
TASK_KINDS: tuple[str, ...] = ("pour", "place")


@dataclass(frozen=True)
class RearrangeCheckConfig:
    min_tilt_deg: float = 95.0  # pour: source axis at least this far from upright
    rim_margin: float = 0.01  # pour: opening centre this far inside the target rim
    max_height_above_rim: float = 0.2  # pour: opening centre at most this far above the rim
    max_tilt_deg: float = 15.0  # place: upright tolerance
    max_penetration: float = 0.004  # place: m
    max_rest_motion: float = 0.005  # place: m during the last second
    footprint_margin: float = 0.0  # place: m inside the container's inner footprint


@dataclass(frozen=True)
class CheckResult:
    success: bool
    reason: str
    metrics: dict[str, float] = field(default_factory=dict)


def opening_centre(obj: ObjectInstance) -> np.ndarray:
    """The centre of the object's opening in its canonical frame (top of the mesh, on the axis)."""
    return np.array([0.0, 0.0, float(obj.mesh.bounds[1, 2])])


def rim_radius(obj: ObjectInstance, band: float = 0.01) -> float:
    """Inner radius of the opening: smallest radial distance of the top-band vertices (the
    handle of a mug does not reach the top band)."""
    v = np.asarray(obj.mesh.vertices)
    top = v[v[:, 2] > obj.mesh.bounds[1, 2] - band]
    rho = np.linalg.norm(top[:, :2], axis=1)
    return float(np.min(rho)) if len(rho) else 0.0


def inner_footprint(obj: ObjectInstance, band: float = 0.01) -> np.ndarray:
    """Axis-aligned inner opening of a container in its frame ``[[xmin, ymin], [xmax, ymax]]``:
    rays from the axis, ``band`` below the rim, to the inner walls along +-x and +-y.
    (The nearest top-band vertices used before missed the long walls of a rounded box, whose
    only vertices there sit at the corners, and gave an opening of zero width.)"""
    import open3d as o3d

    mesh = obj.mesh
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    z = float(mesh.bounds[1, 2]) - band
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    rays = np.hstack([np.tile([0.0, 0.0, z], (4, 1)), dirs]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    t = np.where(np.isfinite(t), t, 0.0)  # no wall that way: an opening of zero width there
    return np.array([[-t[1], -t[3]], [t[0], t[2]]])


def _depth_inside(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """How deep each point is inside the (watertight) mesh's solid; negative outside."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    sd = scene.compute_signed_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy()
    return -sd.astype(np.float64)  # Open3D: negative inside


def _tilt_deg(T_world_obj: np.ndarray) -> float:
    z = T_world_obj[:3, 2]
    return float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))


def check_pour(
    source: ObjectInstance,
    target: ObjectInstance,
    T_world_source: np.ndarray,
    T_world_target: np.ndarray,
    cfg: RearrangeCheckConfig = RearrangeCheckConfig(),
) -> CheckResult:
    """Is the source held so that it pours into the target? (pure check on final poses)"""
    tilt = _tilt_deg(np.asarray(T_world_source))
    p = apply_T(invert_T(np.asarray(T_world_target)) @ np.asarray(T_world_source), opening_centre(source)[None])[0]
    r = float(np.linalg.norm(p[:2]))
    r_rim = rim_radius(target)
    h_rim = float(target.mesh.bounds[1, 2])
    target_tilt = _tilt_deg(np.asarray(T_world_target))
    m = {"tilt_deg": tilt, "radial": r, "rim_radius": r_rim, "height_above_rim": float(p[2] - h_rim), "target_tilt_deg": target_tilt}
    if target_tilt > 30.0:
        return CheckResult(False, "target_tipped_over", m)
    if tilt < cfg.min_tilt_deg:
        return CheckResult(False, "not_tilted", m)
    if r > r_rim - cfg.rim_margin:
        return CheckResult(False, "outside_rim", m)
    if p[2] < h_rim - 0.02:
        return CheckResult(False, "inside_target", m)
    if p[2] > h_rim + cfg.max_height_above_rim:
        return CheckResult(False, "too_high", m)
    return CheckResult(True, "success", m)


def check_place(
    source: ObjectInstance,
    target: ObjectInstance,
    T_world_source: np.ndarray,
    T_world_target: np.ndarray,
    source_trajectory: np.ndarray | None = None,
    cfg: RearrangeCheckConfig = RearrangeCheckConfig(),
    n_points: int = 400,
) -> CheckResult:
    """Is the source resting upright inside the target? ``source_trajectory`` ``(T, 4, 4)``: the
    source's poses during the last second (for the rest check; skipped when ``None``)."""
    T_ws = np.asarray(T_world_source, dtype=np.float64)
    T_wt = np.asarray(T_world_target, dtype=np.float64)
    tilt = _tilt_deg(T_ws)
    T_ts = invert_T(T_wt) @ T_ws
    rng = np.random.default_rng(0)
    pts_s, _ = trimesh.sample.sample_surface(source.mesh, n_points, seed=int(rng.integers(1 << 31)))
    pts_t = apply_T(T_ts, np.asarray(pts_s))  # source surface in the target frame
    fp = inner_footprint(target)
    base = apply_T(T_ts, np.zeros((1, 3)))[0]
    pen = float(max(0.0, np.max(_depth_inside(target.mesh, pts_t))))
    motion = 0.0
    if source_trajectory is not None and len(source_trajectory) > 1:
        tr = np.asarray(source_trajectory)[:, :3, 3]
        motion = float(np.max(np.linalg.norm(tr - tr[-1], axis=1)))
    m = {"tilt_deg": tilt, "penetration": pen, "rest_motion": motion, "base_x": float(base[0]), "base_y": float(base[1]), "base_z": float(base[2])}
    inside_xy = np.all(pts_t[:, :2] >= fp[0] + cfg.footprint_margin - 1e-3) and np.all(pts_t[:, :2] <= fp[1] - cfg.footprint_margin + 1e-3)
    low_pts = pts_t[pts_t[:, 2] < np.percentile(pts_t[:, 2], 10)]
    inside_xy = inside_xy or bool(
        np.all(low_pts[:, :2] >= fp[0] - 1e-3) and np.all(low_pts[:, :2] <= fp[1] + 1e-3)
    )
    if tilt > cfg.max_tilt_deg:
        return CheckResult(False, "not_upright", m)
    if not (fp[0, 0] < base[0] < fp[1, 0] and fp[0, 1] < base[1] < fp[1, 1]) or not inside_xy:
        return CheckResult(False, "outside_container", m)
    if base[2] > float(target.mesh.bounds[1, 2]):
        return CheckResult(False, "not_inside", m)
    below = float(-np.min(pts_t[:, 2]))  # below the container's base plane = through its floor
    m["below_base"] = below
    if pen > cfg.max_penetration or below > cfg.max_penetration:
        return CheckResult(False, "penetration", m)
    if motion > cfg.max_rest_motion:
        return CheckResult(False, "not_at_rest", m)
    return CheckResult(True, "success", m)


@dataclass(frozen=True)
class RearrangeTrialConfig:
    side: str = "right"
    table_height: float = 0.75
    start_offset: tuple[float, float, float] = (-0.25, 0.0, 0.2)  # source start, from the target
    move_time: float = 1.5  # s per segment
    via_height: float = 0.12  # above the goal before descending
    hold_time: float = 0.5  # pour: s at the goal
    release_rest_time: float = 2.0
    """place: s after the retreat; the check looks at the source's motion over the last second.
    (With 1 s, 5 of 8 place_mug trials failed as not_at_rest: the retreat had nudged the source
    and the container, and the source, upright inside, was still sliding 7 mm.)"""
    retreat: float = 0.1  # m the open hand moves away after releasing
    retreat_along: Literal["approach", "up"] = "up"
    """Straight up, or back along the hand's approach axis (as execute's ``PlaceConfig``)."""
    preshape_fingers: float = 0.0  # hand pre-shape before closing on the source (as in grasp trials)
    preshape_thumb: float = 0.35
    held_contact_m: float = 0.002
    """Held at the goal: a hand link touches the source (contact separation below this, m). A
    source that shifted in the hand but is still held is judged by the task check (its pose is
    corrected above the goal, ``locate_in_hand``), as the robot's ``holds`` does in execute;
    judged by a 5 cm shift instead, the reference rim grasp of the mug, set down upright in the
    container, counted as dropped."""
    settle_before_release: float = 0.5  # place: s at the goal before opening (lets a swing die out)
    release_time: float = 0.6  # place: s to open the hand
    place_max_descent: float = 0.03  # place: m below the goal the guarded descent may go
    place_descent_time: float = 0.5  # s for that full descent
    place_press: float = 0.01  # m further down after the first contact (sets a tilted source flat)
    source_on_support: bool = True
    """The source stands on a support (a block under its base, as the robot finds it on the table)
    while the hand closes, gravity on, instead of floating. Closed on a floating mug, 7 of 9
    place_mug grasps turned the mug 30-70 deg in the hand as soon as gravity came on, yet had
    held in learn's grasp trials on the table (those close on the resting object)."""
    support_margin: float = 0.01  # m beyond the source's footprint on each side
    pregrasp_offset: float = 0.08
    """m: the open hand starts this far back along its approach axis and moves in (as in the
    grasp trials); 0 starts it at the grasp pose, around the source."""
    approach_time: float = 0.35  # s
    support_rest_time: float = 0.2  # s the source settles on the support before the hand closes
    locate_in_hand: bool = True  # above the goal, correct the hand goal for the source's pose in the hand
    max_in_hand_shift: float = 0.06  # m: larger corrections are not applied (execute: 0.10 since 2026-12-18)
    max_in_hand_turn_deg: float = 45.0
    check: RearrangeCheckConfig = field(default_factory=RearrangeCheckConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)


@dataclass(frozen=True)
class RearrangeTrace:
    """Poses sampled during a rearrangement trial, for Rerun (``sim_time`` timeline)."""

    times: np.ndarray  # (T,)
    T_world_source: np.ndarray  # (T, 4, 4)
    T_world_target: np.ndarray  # (T, 4, 4)
    link_poses: dict[str, np.ndarray]  # hand link -> (T, 4, 4)
    phase: tuple[str, ...]


@dataclass(frozen=True)
class RearrangeTrialResult:
    success: bool
    reason: str
    grasp_held: bool
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    check: CheckResult | None
    wall_time: float
    trace: RearrangeTrace | None = None


def _touching(scene: object, name: str, others: set[str], max_separation: float = 1e-3) -> bool:
    """Whether the body ``name`` touches one of ``others`` (contact separation below ``max_separation``)."""
    for c in scene.get_contacts():  # type: ignore[attr-defined]
        names = {body.entity.name for body in c.bodies}
        if name in names and (names - {name}) & others and any(p.separation < max_separation for p in c.points):
            return True
    return False


def retreat_pose(T_world_palm: np.ndarray, distance: float, along: Literal["approach", "up"]) -> np.ndarray:
    """Where the open hand goes after releasing: ``distance`` m back along its approach axis, or
    straight up."""
    if along == "approach":
        return T_world_palm @ make_T(t=[0.0, 0.0, -distance])
    return make_T(t=[0.0, 0.0, distance]) @ T_world_palm


def _slerp_T(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))([s]).as_matrix()[0]
    return make_T(R, T0[:3, 3] + (T1[:3, 3] - T0[:3, 3]) * s)


def run_rearrange_trial(
    task_kind: str,
    source: ObjectInstance,
    target: ObjectInstance,
    T_src_hand: np.ndarray,
    T_world_target: np.ndarray,
    T_target_source_goal: np.ndarray,
    cfg: RearrangeTrialConfig = RearrangeTrialConfig(),
    seed: int = 0,
    record: bool = False,
) -> RearrangeTrialResult:
    """Grasp the source with the floating hand (``T_src_hand``), carry it to
    ``T_world_target @ T_target_source_goal`` and pour or place; the target rests on a table
    (``T_world_target`` should put its base on the table top, ``cfg.table_height``)."""
    if task_kind not in TASK_KINDS:
        raise VilError(f"unknown task kind {task_kind!r}; known: {', '.join(TASK_KINDS)}")
    t_wall = time.perf_counter()
    del seed  # the trial has no random choices; kept for a uniform trial signature
    scene = make_scene(cfg.physics)
    dt = scene.get_timestep()
    T_wt = np.asarray(T_world_target, dtype=np.float64)
    add_table(scene, (float(T_wt[0, 3]), float(T_wt[1, 3])), (0.8, 1.2, cfg.table_height), cfg.physics)
    add_ground(scene, cfg.physics)
    tgt = add_mesh_actor(scene, target.mesh, "target", T_wt, cfg.physics)
    T_ws0 = make_T(t=T_wt[:3, 3] + np.asarray(cfg.start_offset))
    src = add_mesh_actor(scene, source.mesh, "source", T_ws0, cfg.physics)
    src_body = rigid_body(src)
    if cfg.source_on_support:
        lo, hi = np.asarray(source.mesh.bounds, dtype=np.float64)
        centre = T_ws0[:3, 3] + 0.5 * (lo + hi)
        footprint = (hi - lo)[:2] + 2.0 * cfg.support_margin
        add_table(scene, (float(centre[0]), float(centre[1])), (float(footprint[0]), float(footprint[1]), float(T_ws0[2, 3] + lo[2])),
                  cfg.physics, name="support")
    else:
        src_body.set_disable_gravity(True)
    T_wh0 = T_ws0 @ np.asarray(T_src_hand, dtype=np.float64)
    T_goal_src = T_wt @ np.asarray(T_target_source_goal, dtype=np.float64)
    T_wh_goal = T_goal_src @ np.asarray(T_src_hand, dtype=np.float64)
    # virtual-joint reference half-way in rotation so that the Euler angles stay moderate
    T_ref = _slerp_T(T_wh0, T_wh_goal, 0.5)
    T_ref[:3, 3] = T_wh0[:3, 3]
    hand = FloatingHand(scene, cfg.side, cfg.physics)
    hand.T_world_ref = T_ref
    T_pre = T_wh0 @ make_T(t=[0.0, 0.0, -cfg.pregrasp_offset])
    off0 = hand.offset_for(T_pre)
    hand.reset(T_ref, off0)
    hand.fingers.set(cfg.preshape_fingers, cfg.preshape_thumb)
    hand.articulation.set_qpos(hand.preshape_qpos(off0, cfg.preshape_fingers, cfg.preshape_thumb))

    rec: dict[str, list] = {"t": [], "src": [], "tgt": [], "links": [], "phase": []}
    phase = ["grasp"]
    n_steps = [0]

    def steps(n: int) -> None:
        for _ in range(n):
            scene.step()
            n_steps[0] += 1
            if record and n_steps[0] % 4 == 0:
                rec["t"].append(n_steps[0] * dt)
                rec["src"].append(T_from_pose(src.pose))
                rec["tgt"].append(T_from_pose(tgt.pose))
                rec["links"].append([T_from_pose(link.entity_pose) for link in hand.hand_links])
                rec["phase"].append(phase[0])

    steps(round(cfg.support_rest_time / dt) if cfg.source_on_support else 5)

    def move(T_a: np.ndarray, T_b: np.ndarray, seconds: float) -> None:
        k = max(1, round(seconds / dt))
        for i in range(k):
            s = (i + 1) / k
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            hand.set_float_target(hand.offset_for(_slerp_T(T_a, T_b, s)))
            steps(1)

    if cfg.pregrasp_offset > 0.0:
        move(T_pre, T_wh0, cfg.approach_time)
        steps(round(0.05 / dt))
    n = int(0.5 / dt)
    for i in range(n):
        s = (i + 1) / n
        hand.fingers.set(
            cfg.preshape_fingers + (1.0 - cfg.preshape_fingers) * s,
            cfg.preshape_thumb + (1.0 - cfg.preshape_thumb) * s,
        )
        steps(1)
    steps(round(0.15 / dt))
    src_body.set_disable_gravity(False)
    src_body.wake_up()
    steps(round(0.2 / dt))

    phase[0] = "transport"
    T_up = T_wh0.copy()
    T_up[2, 3] += cfg.via_height
    move(T_wh0, T_up, cfg.move_time * 0.5)
    T_via = T_wh_goal.copy()
    T_via[2, 3] += cfg.via_height
    move(T_up, T_via, cfg.move_time)
    if cfg.locate_in_hand:
        # as the robot does above the goal (execute: it looks at the held source): the goal of the
        # hand follows how the source sits in it now; here the simulator says where it is
        T_palm_src = invert_T(hand.T_world_palm()) @ T_from_pose(src.pose)
        T_new = T_goal_src @ invert_T(T_palm_src)
        shift = float(np.linalg.norm(T_new[:3, 3] - T_wh_goal[:3, 3]))
        if shift < cfg.max_in_hand_shift and rotation_angle_deg(T_new[:3, :3], T_wh_goal[:3, :3]) < cfg.max_in_hand_turn_deg:
            T_wh_goal = T_new
            T_via_new = T_wh_goal.copy()
            T_via_new[2, 3] += cfg.via_height
            move(T_via, T_via_new, cfg.move_time * 0.4)
            T_via = T_via_new
    move(T_via, T_wh_goal, cfg.move_time * 0.6)
    held = _touching(scene, "source", hand.hand_link_names, cfg.held_contact_m)
    phase[0] = task_kind
    if task_kind == "pour":
        steps(round(cfg.hold_time / dt))
        res = check_pour(source, target, T_from_pose(src.pose), T_from_pose(tgt.pose), cfg.check)
    else:
        # guarded descent: keep lowering (at most place_max_descent) until the source touches the
        # container, then press place_press further, so that a source that tilted in the hand is
        # set down flat on its base instead of being dropped on an edge
        k = round(cfg.place_descent_time / dt)
        depth, touched_at = 0.0, None
        for i in range(k):
            if touched_at is None and _touching(scene, "source", {"target"}):
                touched_at = depth
            if touched_at is not None and depth >= touched_at + cfg.place_press:
                break
            depth = cfg.place_max_descent * (i + 1) / k
            T_down = T_wh_goal.copy()
            T_down[2, 3] -= depth
            hand.set_float_target(hand.offset_for(T_down))
            steps(1)
        T_wh_goal = T_wh_goal.copy()
        T_wh_goal[2, 3] -= depth
        steps(round(cfg.settle_before_release / dt))
        n = round(cfg.release_time / dt)
        for i in range(n):
            s = (i + 1) / n
            hand.fingers.set(1.0 - s, 1.0 - s)  # fully open: a thumb left raised drags the source out on the retreat
            steps(1)
        move(T_wh_goal, retreat_pose(T_wh_goal, cfg.retreat, cfg.retreat_along), 0.5)
        traj = []
        for _ in range(int(cfg.release_rest_time / dt)):
            steps(1)
            traj.append(T_from_pose(src.pose))
        res = check_place(source, target, T_from_pose(src.pose), T_from_pose(tgt.pose), np.array(traj[-int(1.0 / dt):]), cfg.check)
    reason = res.reason if held else f"dropped_in_transport:{res.reason}"
    trace = None
    if record and rec["t"]:
        links = np.array(rec["links"])
        trace = RearrangeTrace(
            np.array(rec["t"]),
            np.array(rec["src"]),
            np.array(rec["tgt"]),
            {link.name: links[:, i] for i, link in enumerate(hand.hand_links)},
            tuple(rec["phase"]),
        )
    return RearrangeTrialResult(
        res.success and held,
        "success" if res.success and held else reason,
        held,
        T_from_pose(src.pose),
        T_from_pose(tgt.pose),
        res,
        time.perf_counter() - t_wall,
        trace,
    )


def pour_goal(source: ObjectInstance, target: ObjectInstance, tilt_rotvec: np.ndarray, height: float = 0.05) -> np.ndarray:
    """``T_target_source``: the source rotated by ``tilt_rotvec`` with its opening centre on the
    target's axis, ``height`` above the target's rim."""
    from vil_app.geometry.se3 import rotvec_to_matrix

    R = rotvec_to_matrix(np.asarray(tilt_rotvec, dtype=np.float64))
    top = np.array([0.0, 0.0, float(target.mesh.bounds[1, 2]) + height])
    return make_T(R, top - R @ opening_centre(source))
