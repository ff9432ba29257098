"""Simulated grasp trials with the floating ARMAR-DE hand (ACRONYM / 6-DOF GraspNet style).

Two set-ups: the object floats with gravity off until the hand has closed, then gravity is
switched on (every approach direction can be tried: the evaluator's training data); or
(``on_table``) it rests on a table with gravity on throughout, as the robot meets it: the fingers
cannot curl under it and closing must pull it against the table's friction (learn's trials, and
the check of candidate grasps on the reconstruction at execution, ``MeshGraspChecker``).

Sequence: hand open (thumb pre-shaped) at a pre-grasp offset along -approach -> approach ->
close -> gravity on ->
lift 0.15 m -> shake (translation and rotation cycles) -> hold. Success: the object is still in
the hand, drift of the palm-to-object pose below 2 cm / 15 deg.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import trimesh

from vil_app.config import require_positive
from vil_app.errors import VilError
from vil_app.geometry.se3 import (
    invert_T,
    make_T,
    matrix_to_rotvec,
    rotation_angle_deg,
    rotvec_to_matrix,
)
from vil_app.objects.base import ObjectInstance
from vil_app.sim.hand import FloatingHand
from vil_app.sim.scene import (
    PhysicsConfig,
    T_from_pose,
    add_mesh_actor,
    add_table,
    cached_mesh_file,
    convex_hull_file,
    make_scene,
    pose_from_T,
    prepare_collision,
    rigid_body,
)

Reason = Literal[
    "success",
    "collision_at_approach",
    "obstacle_contact",
    "no_contact",
    "slipped_during_lift",
    "dropped_during_shake",
    "dropped_during_hold",
    "dropped_when_turned",
]


@dataclass(frozen=True)
class GraspTrialConfig:
    """Timings and thresholds of one grasp trial (defaults follow REFERENCE.md 7)."""

    side: str = "right"
    pregrasp_offset: float = 0.08  # m back along the approach axis
    preshape_fingers: float = 0.0  # actuator values of the open hand during the approach
    preshape_thumb: float = 0.35  # thumb raised towards the palm normal (fits inside a mug)
    approach_time: float = 0.35  # s
    close_time: float = 0.45  # s, actuator ramp 0 -> squeeze
    squeeze: float = 1.0  # final actuator value (beyond contact: the fingers press)
    settle_time: float = 0.15  # s after closing, gravity still off
    lift_height: float = 0.15  # m, world +z
    lift_time: float = 0.5  # s
    shake_cycles: int = 3
    shake_frequency: float = 2.0  # Hz
    shake_translation: float = 0.04  # m amplitude
    shake_rotation_deg: float = 20.0  # amplitude
    hold_time: float = 0.4  # s
    approach_move_tol: float = 0.006  # m: the object pushed this far while approaching = collision
    lift_settle_translation: float = 0.05  # m
    lift_settle_rotation_deg: float = 45.0
    """Lifting, the object may settle in the grasp this far (palm frame, since closing) and still
    count as lifted: a mug closed on by its handle on the table turns 30 deg and drops 4 cm as
    its weight comes on, then hangs as still as one grasped floating, which settles the same way
    while the hand closes. (With the shake's limits here, 10 of 12 such grasps failed.)"""
    drift_translation: float = 0.02  # m, during the shake and hold, since the lift
    drift_rotation_deg: float = 15.0
    turn_time: float = 1.0
    """s to turn the lifted hand as the task turns it (``run(task_turn=...)``), then ``hold_time``."""
    turn_drift_translation: float = 0.03  # m, since the lift, once turned and held
    turn_drift_rotation_deg: float = 25.0
    object_height: float = 0.6  # world z of the floating object's frame
    on_table: bool = False
    """The object rests on a table (gravity on throughout, in the orientation given to the world)
    instead of floating: closing then has to pull it against the table's friction, and the fingers
    cannot curl under it; this is how the robot meets it (see ``GraspTrialWorld``)."""
    rest_time: float = 0.25  # s the object settles on the table before the approach
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)

    def __post_init__(self) -> None:
        require_positive(self, "approach_time", "close_time", "lift_height", "lift_time", "hold_time",
                         "approach_move_tol", "lift_settle_translation", "lift_settle_rotation_deg",
                         "drift_translation", "drift_rotation_deg", "turn_time", "turn_drift_translation",
                         "turn_drift_rotation_deg")


@dataclass(frozen=True)
class SimTrace:
    """Poses sampled during a trial, for Rerun (``sim_time`` timeline)."""

    times: np.ndarray  # (T,)
    T_world_palm: np.ndarray  # (T, 4, 4)
    T_world_obj: np.ndarray  # (T, 4, 4)
    finger_q: np.ndarray  # (T, 14)
    link_poses: dict[str, np.ndarray]  # link name -> (T, 4, 4)
    phase: tuple[str, ...]


@dataclass(frozen=True)
class GraspTrialResult:
    success: bool
    reason: str
    drift_translation: float  # m, palm-to-object change since closing
    drift_rotation_deg: float
    contact_links: tuple[str, ...]  # hand links touching the object after closing
    sim_time: float
    wall_time: float
    steps: int
    trace: SimTrace | None = None
    cpu_time: float = 0.0  # process CPU seconds (PhysX runs on the calling thread: one core)
    closing_translation: float = float("nan")  # m, the object's shift in the palm frame while the hand closed
    closing_rotation_deg: float = float("nan")
    settling_translation: float = float("nan")  # m, the object's shift in the palm frame during the lift
    settling_rotation_deg: float = float("nan")


def _drift(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(rotation_angle_deg(T_a[:3, :3], T_b[:3, :3]))


def _min_jerk(s: float) -> float:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class GraspTrialWorld:
    """The floating hand and one object. The collision geometry (CoACD) is prepared once; each
    trial runs in a freshly built scene (about 15 ms wall, 7 ms CPU) because PhysX keeps contact and solver
    caches across teleports, which made re-used scenes give slightly different results for the
    same trial: a fresh scene makes a trial a pure function of (object, pose, config, seed)."""

    def __init__(self, obj: ObjectInstance, cfg: GraspTrialConfig = GraspTrialConfig(),
                 R_world_obj: np.ndarray | None = None, obstacles: tuple[trimesh.Trimesh, ...] = ()) -> None:
        """``R_world_obj``: the object's orientation (default: its own frame, z up); with
        ``cfg.on_table`` the table's top touches its lowest point. ``obstacles``: meshes in the
        object's frame (the other objects beside it) added as static convex hulls; a hand that
        touches one once closed fails the trial (``obstacle_contact``)."""
        self.cfg = cfg
        self.obj = obj
        R = np.eye(3) if R_world_obj is None else np.asarray(R_world_obj, dtype=np.float64)
        self.T_world_obj0 = make_T(R, [0.0, 0.0, cfg.object_height])
        # hull files written once: every trial builds a fresh scene
        self.obstacle_files = tuple(convex_hull_file(str(cached_mesh_file(m.convex_hull.copy().apply_transform(self.T_world_obj0))))
                                    for m in obstacles)
        self.table_top = float(cfg.object_height + np.min(np.asarray(obj.mesh.vertices) @ R[2]))
        self._build()

    def _build(self) -> None:
        cfg = self.cfg
        self.scene = make_scene(cfg.physics)
        self.hand = FloatingHand(self.scene, cfg.side, cfg.physics)
        self.actor = add_mesh_actor(self.scene, self.obj.mesh, "object", self.T_world_obj0, cfg.physics)
        self.body = rigid_body(self.actor)
        if cfg.on_table:
            # a slab whose top is at the object's lowest point, wide enough for any approach
            add_table(self.scene, (0.0, 0.0), (1.0, 1.0, self.table_top), cfg.physics)
        for k, path in enumerate(self.obstacle_files):
            b = self.scene.create_actor_builder()
            b.add_convex_collision_from_file(path)
            b.build_static(name=f"obstacle_{k}")
        self.dt = self.scene.get_timestep()

    # ---- helpers -------------------------------------------------------------------------
    def _T_obj(self) -> np.ndarray:
        return T_from_pose(self.actor.pose)

    def contact_links(self, max_separation: float = 0.002, with_name: str = "object") -> tuple[str, ...]:
        """Hand links touching the body ``with_name`` (entity names starting with it)."""
        names = set()
        for c in self.scene.get_contacts():
            ents = [b.entity.name for b in c.bodies]
            hit = [e for e in ents if e.startswith(with_name)]
            if not hit:
                continue
            other = ents[1] if ents[0] == hit[0] else ents[0]
            if other in self.hand.hand_link_names and any(p.separation < max_separation for p in c.points):
                names.add(other)
        return tuple(sorted(names))

    def run(self, T_obj_hand: np.ndarray, seed: int = 0, record: bool = False,
            task_turn: np.ndarray | None = None) -> GraspTrialResult:
        """One trial of the hand pose ``T_obj_hand`` (hand frame -> object frame). ``task_turn``:
        a world rotation (3x3) the task gives the hand after the lift (a pour tilts the held
        object); after the hold the hand turns by it about the palm and holds again, and an
        object that slides or turns in the hand beyond ``turn_drift_*`` fails
        (``dropped_when_turned``)."""
        cfg = self.cfg
        t_wall = time.perf_counter()
        t_cpu = time.process_time()
        rng = np.random.default_rng(seed)
        T_obj_hand = np.asarray(T_obj_hand, dtype=np.float64)
        if T_obj_hand.shape != (4, 4):
            raise VilError(f"T_obj_hand must be 4x4, got {T_obj_hand.shape}")
        self._build()
        self.actor.set_pose(pose_from_T(self.T_world_obj0))
        self.body.set_linear_velocity(np.zeros(3))
        self.body.set_angular_velocity(np.zeros(3))
        self.body.set_disable_gravity(not cfg.on_table)
        T_world_obj_start = self.T_world_obj0
        if cfg.on_table:
            # the hand is placed out of the way while the object comes to rest
            self.hand.reset(make_T(t=[0.0, 0.0, cfg.object_height + 2.0]), np.zeros(6))
            for _ in range(max(1, round(cfg.rest_time / self.dt))):
                self.scene.step()
            T_world_obj_start = self._T_obj()
        T_world_grasp = T_world_obj_start @ T_obj_hand
        pre = np.array([0.0, 0.0, -cfg.pregrasp_offset, 0.0, 0.0, 0.0])
        self.hand.reset(T_world_grasp, pre)
        self.hand.fingers.set(cfg.preshape_fingers, cfg.preshape_thumb)
        self.hand.articulation.set_qpos(self.hand.preshape_qpos(pre, cfg.preshape_fingers, cfg.preshape_thumb))

        steps = 0
        trace: dict[str, list] = {"t": [], "palm": [], "obj": [], "q": [], "phase": [], "links": []}
        link_list = self.hand.hand_links

        def step(n: int, phase: str) -> None:
            nonlocal steps
            for _ in range(n):
                self.scene.step()
                steps += 1
                if record and steps % 4 == 0:
                    trace["t"].append(steps * self.dt)
                    trace["palm"].append(self.hand.T_world_palm())
                    trace["obj"].append(self._T_obj())
                    trace["q"].append(self.hand.finger_qpos())
                    trace["phase"].append(phase)
                    trace["links"].append([T_from_pose(l.entity_pose) for l in link_list])

        closing = settling = (float("nan"), float("nan"))

        def finish(reason: str, drift: tuple[float, float] = (float("nan"), float("nan")), contacts: tuple[str, ...] = ()) -> GraspTrialResult:
            tr = None
            if record and trace["t"]:
                links = np.array(trace["links"])
                tr = SimTrace(
                    np.array(trace["t"]),
                    np.array(trace["palm"]),
                    np.array(trace["obj"]),
                    np.array(trace["q"]),
                    {l.name: links[:, i] for i, l in enumerate(link_list)},
                    tuple(trace["phase"]),
                )
            return GraspTrialResult(
                reason == "success", reason, drift[0], drift[1], contacts, steps * self.dt,
                time.perf_counter() - t_wall, steps, tr, time.process_time() - t_cpu, closing[0], closing[1],
                settling[0], settling[1],
            )

        n_app = max(1, round(cfg.approach_time / self.dt))
        for i in range(n_app):
            s = _min_jerk((i + 1) / n_app)
            self.hand.set_float_target(pre * (1.0 - s))
            step(1, "approach")
        step(int(0.05 / self.dt), "approach")
        moved = np.linalg.norm(self._T_obj()[:3, 3] - T_world_obj_start[:3, 3])
        if moved > cfg.approach_move_tol:
            return finish("collision_at_approach")

        T_palm_obj_open = invert_T(self.hand.T_world_palm()) @ self._T_obj()
        n_close = max(1, round(cfg.close_time / self.dt))
        for i in range(n_close):
            s = (i + 1) / n_close
            self.hand.fingers.set(
                cfg.preshape_fingers + (cfg.squeeze - cfg.preshape_fingers) * s,
                cfg.preshape_thumb + (cfg.squeeze - cfg.preshape_thumb) * s,
            )
            step(1, "close")
        step(int(cfg.settle_time / self.dt), "close")
        contacts = self.contact_links()
        if self.obstacle_files and self.contact_links(with_name="obstacle_"):
            return finish("obstacle_contact", contacts=contacts)
        T_palm_obj_ref = invert_T(self.hand.T_world_palm()) @ self._T_obj()
        closing = _drift(T_palm_obj_ref, T_palm_obj_open)
        self.body.set_disable_gravity(False)
        self.body.wake_up()

        def drift() -> tuple[float, float]:
            return _drift(invert_T(self.hand.T_world_palm()) @ self._T_obj(), T_palm_obj_ref)

        def failed(d: tuple[float, float]) -> bool:
            return d[0] > cfg.drift_translation or d[1] > cfg.drift_rotation_deg

        n_lift = max(1, round(cfg.lift_time / self.dt))

        def rise(T_from: np.ndarray, dz: float, phase: str) -> None:
            """The hand straight up by ``dz`` from ``T_from`` (min-jerk, ``lift_time``)."""
            for i in range(n_lift):
                T = T_from.copy()
                T[2, 3] += dz * _min_jerk((i + 1) / n_lift)
                self.hand.set_float_target(self.hand.offset_for(T))
                step(1, phase)

        rise(T_world_grasp, cfg.lift_height, "lift")
        step(int(0.1 / self.dt), "lift")
        d = drift()
        if d[0] > cfg.lift_settle_translation or d[1] > cfg.lift_settle_rotation_deg:
            return finish("no_contact" if not contacts else "slipped_during_lift", d, contacts)
        settling = d
        T_palm_obj_ref = invert_T(self.hand.T_world_palm()) @ self._T_obj()

        T_lifted = T_world_grasp.copy()
        T_lifted[2, 3] += cfg.lift_height
        trans_dir = rng.normal(size=3)
        trans_dir /= np.linalg.norm(trans_dir)
        rot_axis = rng.normal(size=3)
        rot_axis /= np.linalg.norm(rot_axis)
        n_shake = round(cfg.shake_cycles / cfg.shake_frequency / self.dt)
        amp_r = np.radians(cfg.shake_rotation_deg)
        for i in range(n_shake):
            t = (i + 1) * self.dt
            w = np.sin(2 * np.pi * cfg.shake_frequency * t)
            # alternate cycles between translating and rotating
            cycle = int(t * cfg.shake_frequency)
            T = T_lifted.copy()
            if cycle % 2 == 0:
                T[:3, 3] += cfg.shake_translation * w * trans_dir
            else:
                T[:3, :3] = rotvec_to_matrix(amp_r * w * rot_axis) @ T_lifted[:3, :3]
            self.hand.set_float_target(self.hand.offset_for(T))
            step(1, "shake")
        self.hand.set_float_target(self.hand.offset_for(T_lifted))
        step(int(0.1 / self.dt), "shake")
        d = drift()
        if failed(d):
            return finish("dropped_during_shake", d, contacts)
        step(int(cfg.hold_time / self.dt), "hold")
        d = drift()
        if failed(d):
            return finish("dropped_during_hold", d, contacts)
        if task_turn is not None:
            # up by the object's size first, so that the turned object clears the table
            T_up = T_lifted.copy()
            T_up[2, 3] += float(np.max(self.obj.mesh.extents))
            rise(T_lifted, T_up[2, 3] - T_lifted[2, 3], "turn")
            rv = matrix_to_rotvec(np.asarray(task_turn, dtype=np.float64))
            n_turn = max(1, round(cfg.turn_time / self.dt))
            for i in range(n_turn):
                T = T_up.copy()
                T[:3, :3] = rotvec_to_matrix(_min_jerk((i + 1) / n_turn) * rv) @ T_up[:3, :3]
                self.hand.set_float_target(self.hand.offset_for(T))
                step(1, "turn")
            step(int(cfg.hold_time / self.dt), "turn")
            d = drift()
            if d[0] > cfg.turn_drift_translation or d[1] > cfg.turn_drift_rotation_deg:
                return finish("dropped_when_turned", d, contacts)
        return finish("success", d, contacts)


def trial_seed(seed: int, index: int) -> int:
    """The seed of trial ``index`` in a batch (independent of how trials are split over workers)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def run_grasp_trial(
    obj: ObjectInstance,
    T_obj_hand: np.ndarray,
    cfg: GraspTrialConfig = GraspTrialConfig(),
    seed: int = 0,
    record: bool = False,
) -> GraspTrialResult:
    """One trial in a fresh scene (use ``run_grasp_trials`` or ``GraspTrialWorld`` for many)."""
    return GraspTrialWorld(obj, cfg).run(T_obj_hand, seed, record)


_WORKER_OBJECTS: tuple[ObjectInstance, ...] = ()
_WORKER_CFG: GraspTrialConfig | None = None
_WORKER_WORLDS: dict[int, GraspTrialWorld] = {}


def _worker_init(objs: tuple[ObjectInstance, ...], cfg: GraspTrialConfig) -> None:
    global _WORKER_OBJECTS, _WORKER_CFG
    _WORKER_OBJECTS, _WORKER_CFG = objs, cfg
    _WORKER_WORLDS.clear()


def _worker_world(k: int) -> GraspTrialWorld:
    """Object ``k``'s world in this worker (built on its first trial: loads the collision pieces)."""
    if k not in _WORKER_WORLDS:
        assert _WORKER_CFG is not None
        _WORKER_WORLDS[k] = GraspTrialWorld(_WORKER_OBJECTS[k], _WORKER_CFG)
    return _WORKER_WORLDS[k]


_Job = tuple[int, int, np.ndarray, int, np.ndarray | None]  # (result slot, object, pose, seed, task turn)


def _worker_run(job: _Job) -> tuple[int, GraspTrialResult]:
    i, k, T, s, turn = job
    return i, _worker_world(k).run(T, s, task_turn=turn)


def _run_jobs(objs: tuple[ObjectInstance, ...], jobs: list[_Job], cfg: GraspTrialConfig,
              workers: int) -> list[GraspTrialResult]:
    """Trials ``jobs`` on ``objs`` in spawned workers (or here with ``workers <= 1``), in job order."""
    if workers <= 1 or len(jobs) <= 1:
        worlds = {k: GraspTrialWorld(objs[k], cfg) for k in sorted({j[1] for j in jobs})}
        return [worlds[k].run(T, s, task_turn=turn) for _, k, T, s, turn in jobs]
    for obj in objs:
        prepare_collision(obj.mesh, cfg.physics)  # workers only read the pieces (they cannot run CoACD)
    ctx = mp.get_context("spawn")
    out: list[GraspTrialResult | None] = [None] * len(jobs)
    with ctx.Pool(workers, initializer=_worker_init, initargs=(objs, cfg)) as pool:
        for i, res in pool.imap_unordered(_worker_run, jobs, chunksize=max(1, len(jobs) // (4 * workers))):
            out[i] = res
    return [r for r in out if r is not None]


def run_grasp_trials(
    obj: ObjectInstance,
    poses: np.ndarray,
    cfg: GraspTrialConfig = GraspTrialConfig(),
    seed: int = 0,
    workers: int = 2,
    indices: np.ndarray | None = None,
) -> list[GraspTrialResult]:
    """Trials of many hand poses ``(N, 4, 4)`` on one object, in ``workers`` spawned processes
    (each loads the object and its collision geometry once, then builds a fresh ~15 ms scene per
    trial, see ``GraspTrialWorld``). Results are in input order and
    do not depend on ``workers``. Trial ``i`` is seeded by ``trial_seed(seed, indices[i])``
    (default ``indices[i] = i``), so a subset of a batch repeats the batch's trials. Callers'
    entry points need an ``if __name__ == "__main__":`` guard (spawned workers and CoACD
    re-import the main module)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    ids = np.arange(len(poses)) if indices is None else np.asarray(indices)
    jobs: list[_Job] = [(i, 0, poses[i], trial_seed(seed, int(ids[i])), None) for i in range(len(poses))]
    return _run_jobs((obj,), jobs, cfg, workers)


def run_instance_grasp_trials(
    objs: tuple[ObjectInstance, ...],
    poses: np.ndarray,
    cfg: GraspTrialConfig = GraspTrialConfig(),
    seed: int = 0,
    workers: int = 2,
    task_turn: np.ndarray | None = None,
) -> np.ndarray:
    """Every hand pose ``(N, 4, 4)`` (object frame) on every object of ``objs`` (instances of one
    category, all in its canonical frame), each trial turned by ``task_turn`` after the hold
    (see ``GraspTrialWorld.run``). Returns the ``(N, len(objs))`` success matrix; trial (i, k)
    is seeded by ``(seed, i, k)`` whatever ``workers``."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    turn = None if task_turn is None else np.asarray(task_turn, dtype=np.float64)
    pairs = [(i, k) for i in range(len(poses)) for k in range(len(objs))]
    jobs: list[_Job] = [(j, k, poses[i], int(np.random.SeedSequence([seed, i, k]).generate_state(1)[0]), turn)
                        for j, (i, k) in enumerate(pairs)]
    res = _run_jobs(tuple(objs), jobs, cfg, workers)
    out = np.zeros((len(poses), len(objs)), dtype=bool)
    for (i, k), r in zip(pairs, res):
        out[i, k] = r.success
    return out


@dataclass(frozen=True)
class GraspCheckConfig:
    """Grasp trials at execution: candidate grasps tried on the source's reconstruction, resting
    on a table as the source does, before the robot commits to one (see ``MeshGraspChecker``)."""

    enabled: bool = True
    max_checks: int = 30
    """Candidates checked per execution trial at most (about 0.3 s a trial on one core; a miss
    ends sooner); candidates beyond are not checked. With 14, three of the five failures of
    8 place_mug trials were grasps chosen unchecked after every check had failed."""
    base_cut: float = 0.008
    """m above the mesh's lowest point where its base is cut flat, if that is above the table."""
    confirmations: int = 2
    """A grasp holds only if it holds in this many trials, each shaken in other directions (the
    only random part of a trial): a place_mug grasp that held in its one check held in 1 of 4
    such trials on the reconstruction and 1 of 3 on the true mug, and the robot lost it."""
    task_turn: bool = True
    """Each check also turns the lifted hand as the planned goal turns it (a pour tilts the
    source 90-130 deg): in a pour_bottle trial a grasp that held in the shake let the bottle turn
    69 deg in the hand on the way to the pour, and it poured beside the bowl."""
    max_lift_shift: float | None = 0.035
    """A held grasp whose object slid farther (m) in the hand during the check's lift is tried
    only after the unchecked candidates, with those lost in the shake (None: never). The robot
    fails a grasp that shifts 5 cm while lifting (``ExecuteConfig.max_grasp_drift_m``); the
    check's shift was within 1.5 cm of the robot's in 3 place_bottle trials. Seed 0, 6 trials
    each: place_bottle G 0.67 / R 0.67 -> 1.00 / 0.83, the other three tasks unchanged."""
    max_closing_shift: float | None = 0.05
    """A held grasp whose object the closing fingers pushed farther (m) is tried with the loose
    lifts (None: never): it holds by shoving the reconstruction into place, and the true object,
    of another shape, ends elsewhere. Of the 22 checked mug grasps the robot executed in
    ``bench grasp-framework --trials 6`` at 6f6adb9 (place_mug and pour_mug; upright, without the
    evaluator, arbitrary), the four pushed over 5 cm (5.7-6.9 cm) all failed (three
    grasp_failed, one dropped_in_transport); those that succeeded had been pushed 4.6 cm at most."""
    mass: Literal["reconstruction", "category_fill"] = "category_fill"
    """The reconstruction's simulated mass: its own volume, or its convex hull's times the
    fraction of the category's canonical object's hull that is material. One-view mug
    reconstructions have thin walls: their volume was 0.33-0.70 of the true mug's (median 0.55,
    13 place_mug and pour_mug trials of seed 0, 2026-12-24), so the check lifted a mug half as
    heavy as the one the robot then dropped."""
    trial: GraspTrialConfig = field(default_factory=lambda: GraspTrialConfig(on_table=True))
    """The check's own trial; its ``squeeze`` is also the value the robot's hand closes to at
    execution, so that the check holds the reconstruction as the robot will hold the object.
    Above 1 the finger targets lie beyond the fully closed angles (each finger's force still
    capped by its drive's limit), so a finger nearly closed on a thin part presses with its
    full force. 1.0 by default; a pouring skill uses ``ExecuteConfig.pour_squeeze`` instead
    (its docstring has the 50-trial measurements)."""

    def __post_init__(self) -> None:
        require_positive(self, "confirmations")
        require_positive(self, "max_lift_shift", allow_none=True)
        require_positive(self, "max_closing_shift", allow_none=True)

    def verdict(self, trial: GraspTrialResult) -> str:
        """A check's outcome, where a held grasp whose object slid far in the hand as it was
        lifted (``loose_lift``) or was pushed far as the fingers closed (``pushed_while_closing``)
        counts as not held (execute tries both with the lifted ones)."""
        if trial.success and self.max_lift_shift is not None and trial.settling_translation > self.max_lift_shift:
            return "loose_lift"
        if trial.success and self.max_closing_shift is not None and trial.closing_translation > self.max_closing_shift:
            return "pushed_while_closing"
        return trial.reason


class MeshGraspChecker:
    """Grasp trials of world-frame palm poses on a world-frame mesh (a reconstruction) standing
    on a table. The learned grasps were tried on the canonical object; on another instance,
    transferred by MIMO, the same grasp can sit at the very top of a heavy bottle, where the
    fingers slide off as the hand lifts. Replaying the grasps of 4 place_bottle trials on the true
    bottles, the on-table trial agreed with the robot's outcome in 4 of 4, the floating one in 2.

    A reconstruction's underside is rounded (the camera never sees it), and a bottle completed
    that way fell over within 0.3 s of being set on the table: the mesh is cut flat at the table
    (or ``base_cut`` above its lowest point where it ends above the table) and capped. The
    collision geometry is prepared on the first check."""

    def __init__(self, mesh_world: trimesh.Trimesh, cfg: GraspCheckConfig, side: str, table_height: float,
                 seed: int = 0, obstacles_world: tuple[trimesh.Trimesh, ...] = (),
                 solid_volume: float | None = None) -> None:
        """``obstacles_world``: the other objects on the table (world-frame meshes, e.g. the
        target's completion); a grasp whose closed hand touches one fails (in one place_mug
        trial the index finger closed on the container beside the mug, and the robot lifted
        nothing where the check without it had held). ``solid_volume`` (m^3): the object's
        volume of material, if known better than the reconstruction's own (its mass and
        inertia are scaled to it)."""
        z_cut = max(float(mesh_world.bounds[0][2]) + cfg.base_cut, table_height)
        lo, hi = mesh_world.bounds
        keep = trimesh.creation.box(bounds=[[lo[0] - 0.01, lo[1] - 0.01, z_cut], [hi[0] + 0.01, hi[1] + 0.01, hi[2] + 0.01]])
        cut = trimesh.boolean.intersection([mesh_world, keep], engine="manifold")
        if len(cut.faces) == 0 or not cut.is_watertight:
            raise VilError(f"the reconstruction cannot be cut at the table (z = {z_cut:.3f} m) into a closed mesh")
        lo, hi = cut.bounds
        self.T_world_ref = make_T(t=[(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        cut.apply_translation(-self.T_world_ref[:3, 3])
        self.obj = ObjectInstance("reconstruction", "reconstruction", cut, {})
        self.trial_cfg = replace(cfg.trial, side=side, on_table=True)
        self.mass_scale = 1.0
        if solid_volume is not None and solid_volume > 0 and cut.volume > 0:
            self.mass_scale = float(solid_volume / cut.volume)
            physics = cfg.trial.physics
            self.trial_cfg = replace(self.trial_cfg, physics=replace(
                physics, object_density=physics.object_density * self.mass_scale))
        T_ref_world = invert_T(self.T_world_ref)
        self.obstacles = tuple(m.copy().apply_transform(T_ref_world) for m in obstacles_world)
        self.seed = seed
        self.confirmations = max(1, cfg.confirmations)
        self._world: GraspTrialWorld | None = None

    def check(self, T_world_palm: np.ndarray, index: int, task_turn: np.ndarray | None = None) -> GraspTrialResult:
        """The trial of palm pose ``T_world_palm`` (candidate ``index`` seeds it): the first that
        fails of ``confirmations`` trials, else the last. ``task_turn``: the world rotation of
        the hand from the grasp to the goal (see ``GraspTrialWorld.run``); the reconstruction's
        frame here is the world's turned by nothing, so it applies as it is."""
        if self._world is None:
            self._world = GraspTrialWorld(self.obj, self.trial_cfg, obstacles=self.obstacles)
        T = invert_T(self.T_world_ref) @ T_world_palm
        res = self._world.run(T, trial_seed(self.seed, index), task_turn=task_turn)
        for j in range(1, self.confirmations):
            if not res.success:
                break
            res = self._world.run(T, int(np.random.SeedSequence([self.seed, index, j]).generate_state(1)[0]),
                                  task_turn=task_turn)
        return res
