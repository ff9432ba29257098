"""ARMAR-DE in a SAPIEN scene: table, objects, PD-tracked joint trajectories, hands, head camera.

Controller: every joint has a PD drive (gains per group from the robot class); the robot's links
have gravity disabled, i.e. an ideal gravity-compensated joint controller (ARMAR's controllers
compensate gravity too), so the PD gains only fight contacts and inertia. The hands use the
coupled finger drives of ``vil_app.sim.hand.HandDrive``. The base joints exist and are held by
stiff drives (a fixed base here). Self-collision of the robot is off (no SRDF needed); the robot
collides with the table and the objects.

The head camera's RGB-D image is rendered by our ray caster from the current sim state: object
meshes at their actor poses, the table, and the robot's links as primitive meshes (so an arm can
occlude the scene).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.motion.ik import ArmKinematics, IKConfig, head_look_at
from vil_app.objects.base import ObjectInstance
from vil_app.rendering.camera import Intrinsics
from vil_app.rendering.raycast import Renderer, RGBDFrame, SceneObject, render_rgbd
from vil_app.robots.armar_de import ArmarDESim
from vil_app.sim.hand import HandDrive, set_link_material, set_no_self_collision
from vil_app.sim.scene import (
    PhysicsConfig,
    T_from_pose,
    add_ground,
    add_mesh_actor,
    add_table,
    make_scene,
)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import sapien


class ReconfigurationError(VilError):
    """A path whose IK solutions jump between branches (``plan_hand_poses``' ``max_joint_step``)."""


@dataclass(frozen=True)
class Descent:
    """How far a guarded descent went (m), where it first touched (None: never), and why it
    stopped early (None: it did not)."""

    lowered: float
    touched_at: float | None
    error: str | None = None


@dataclass(frozen=True)
class RobotSceneConfig:
    """The execution scene: robot at the world origin facing +x, a table in front."""

    table_centre_xy: tuple[float, float] = (0.75, 0.0)
    table_size: tuple[float, float, float] = (0.7, 1.2, 0.75)  # depth, width, height
    keyframe: str = "look_at_table"
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    seed: int = 0
    joint_speed_fraction: float = 0.5
    """Tracked trajectories are slowed where a segment would move a joint faster on average than
    this fraction of its URDF velocity limit (a clamped spline's peak speed runs above the
    segment average). Without it an IK branch change inside a transport swung the wrist at
    ~10 rad/s and threw a held bottle 2.5 m."""


@dataclass(frozen=True)
class TrackingResult:
    """Outcome of tracking a joint trajectory: the worst joint error seen and at the end."""

    max_error: float  # rad (or m for prismatic joints)
    final_error: float
    steps: int


class RobotSim:
    """A SAPIEN world with ARMAR-DE, a table and objects."""

    def __init__(self, cfg: RobotSceneConfig = RobotSceneConfig(), robot: ArmarDESim | None = None) -> None:
        if cfg.joint_speed_fraction <= 0.0:
            raise VilError(f"joint_speed_fraction must be above 0, got {cfg.joint_speed_fraction}")
        self.cfg = cfg
        self.robot = robot or ArmarDESim()
        self.rng = np.random.default_rng(cfg.seed)
        self.scene = make_scene(cfg.physics)
        self.dt = self.scene.get_timestep()
        add_ground(self.scene, cfg.physics)
        self.table = add_table(self.scene, cfg.table_centre_xy, cfg.table_size, cfg.physics)
        self.table_top = float(cfg.table_size[2])
        loader = self.scene.create_urdf_loader()
        loader.fix_root_link = True
        self.articulation = loader.load(str(self.robot.urdf_path))
        self.articulation.set_solver_position_iterations(cfg.physics.solver_position_iterations)
        self.links = self.articulation.get_links()
        for link in self.links:
            link.set_disable_gravity(True)
        set_no_self_collision(self.links, bit=1 << 4)
        hand_links = [l for l in self.links if "palm" in l.name or l.name.startswith("Hand")]
        set_link_material(hand_links, sapien.physx.PhysxMaterial(cfg.physics.hand_static_friction, cfg.physics.hand_dynamic_friction, 0.0))
        self.joints = {j.name: j for j in self.articulation.get_active_joints()}
        self.joint_index = {j.name: i for i, j in enumerate(self.articulation.get_active_joints())}
        for group, gains in self.robot.gains.items():
            for name in self.robot.groups[group]:
                self.joints[name].set_drive_properties(gains.stiffness, gains.damping, gains.force_limit, "force")
        self.hands = {"right": HandDrive(self.articulation, "HandR_"), "left": HandDrive(self.articulation, "HandL_")}
        self.objects: dict[str, tuple[ObjectInstance, sapien.Entity]] = {}
        self.kinematics: dict[str, ArmKinematics] = {}
        self.renderer = Renderer()
        self.time = 0.0
        self.n_steps = 0
        self.step_callbacks: list = []
        """Called as ``cb(sim)`` after every physics step (e.g. to log the episode)."""
        self.set_configuration(self.robot.keyframe(cfg.keyframe))

    # ---- state ---------------------------------------------------------------------------
    def qpos(self) -> dict[str, float]:
        q = self.articulation.get_qpos()
        return {n: float(q[i]) for n, i in self.joint_index.items()}

    def set_configuration(self, q: dict[str, float]) -> None:
        """Teleport joints (others keep their value) and hold them there."""
        full = self.articulation.get_qpos().copy()
        for n, v in q.items():
            full[self.joint_index[n]] = v
        self.articulation.set_qpos(full)
        self.articulation.set_qvel(np.zeros_like(full))
        self.drive_to({n: float(full[i]) for n, i in self.joint_index.items() if not n.startswith("Hand")})

    def drive_to(self, q: dict[str, float]) -> None:
        for n, v in q.items():
            self.joints[n].set_drive_target(float(v))

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.scene.step()
            self.time += self.dt
            self.n_steps += 1
            for cb in self.step_callbacks:
                cb(self)

    def link_pose(self, link: str) -> np.ndarray:
        for l in self.links:
            if l.name == link:
                return T_from_pose(l.entity_pose)
        raise VilError(f"no link {link!r}")

    # ---- objects ---------------------------------------------------------------------------
    def add_object(self, obj: ObjectInstance, T_world_obj: np.ndarray, name: str | None = None) -> sapien.Entity:
        name = name or obj.name
        entity = add_mesh_actor(self.scene, obj.mesh, name, T_world_obj, self.cfg.physics)
        self.objects[name] = (obj, entity)
        return entity

    def add_object_on_table(self, obj: ObjectInstance, x: float, y: float, yaw: float = 0.0, name: str | None = None) -> sapien.Entity:
        """Place ``obj`` upright on the table top at (x, y) turned by ``yaw`` (rad) about z."""
        from vil_app.geometry.se3 import rotvec_to_matrix

        z = self.table_top - float(obj.mesh.bounds[0, 2]) + 0.001
        return self.add_object(obj, make_T(rotvec_to_matrix([0.0, 0.0, yaw]), [x, y, z]), name)

    def objects_top(self) -> float:
        """Highest point of all objects (world z), or the table top if there are none."""
        tops = [self.table_top]
        for obj, entity in self.objects.values():
            v = np.asarray(obj.mesh.vertices) @ T_from_pose(entity.pose)[:3, :3].T + T_from_pose(entity.pose)[:3, 3]
            tops.append(float(v[:, 2].max()))
        return max(tops)

    def object_pose(self, name: str) -> np.ndarray:
        return T_from_pose(self.objects[name][1].pose)

    def settle(self, seconds: float = 0.5) -> None:
        self.step(round(seconds / self.dt))

    def settle_until_rest(self, min_seconds: float = 0.5, max_seconds: float = 5.0, speed: float = 0.005,
                          spin: float = 0.05, rolling_damping: float = 2.0) -> bool:
        """Let dropped objects come to rest: step until every object moves slower than ``speed``
        (m/s) and turns slower than ``spin`` (rad/s), at least ``min_seconds`` and at most
        ``max_seconds``; returns whether they rest. Meanwhile their angular damping is
        ``rolling_damping`` (1/s), a stand-in for the rolling resistance PhysX does not model:
        without it a bottle dropped on its side rolled on at constant speed, 0.4-0.9 m and off
        the table, in 4 of 4 arbitrary-pose pour_bottle trials. It is restored afterwards."""
        from vil_app.sim.scene import rigid_body

        bodies = [rigid_body(entity) for _, entity in self.objects.values()]
        before = [b.get_angular_damping() for b in bodies]
        for b in bodies:
            b.set_angular_damping(rolling_damping)
        try:
            self.settle(min_seconds)
            t = min_seconds
            while not all(np.linalg.norm(b.get_linear_velocity()) < speed and np.linalg.norm(b.get_angular_velocity()) < spin
                          for b in bodies):
                if t >= max_seconds:
                    return False
                self.settle(0.1)
                t += 0.1
            return True
        finally:
            for b, d in zip(bodies, before):
                b.set_angular_damping(d)

    # ---- kinematics ------------------------------------------------------------------------
    def arm(self, side: str) -> ArmKinematics:
        if side not in self.kinematics:
            self.kinematics[side] = ArmKinematics(side, use_torso=True, urdf=self.robot.urdf_path)
        return self.kinematics[side]

    def chain_q(self, side: str) -> np.ndarray:
        q = self.qpos()
        return np.array([q[n] for n in self.arm(side).joint_names])

    def look_at(self, point_world: np.ndarray) -> dict[str, float]:
        """Drive the neck so the head camera looks at ``point_world``; returns the angles."""
        head = head_look_at(
            self.robot.link_poses,
            self.qpos(),
            point_world,
            self.robot.camera.link,
            tuple(self.joints["Neck_1_Yaw"].get_limits()[0]),
            tuple(self.joints["Neck_2_Pitch"].get_limits()[0]),
        )
        self.drive_to(head)
        return head

    # ---- motion ----------------------------------------------------------------------------
    def track(self, names: list[str], waypoints: np.ndarray, durations: np.ndarray) -> TrackingResult:
        """PD-track a joint trajectory from the current state through ``waypoints`` (K, n),
        reaching waypoint k after ``sum(durations[:k+1])`` s: a cubic spline in time with zero
        velocity at both ends (smooth through dense waypoints, e.g. from a movement primitive)."""
        from scipy.interpolate import CubicSpline

        q_now = self.qpos()
        start = np.array([q_now[n] for n in names])
        Q = np.vstack([start, np.asarray(waypoints, dtype=np.float64).reshape(-1, len(names))])
        d = np.asarray(durations, dtype=np.float64).reshape(-1)
        if len(d) != len(Q) - 1 or np.any(d <= 0):
            raise VilError(f"need one positive duration per waypoint, got {d.tolist()} for {len(Q) - 1} waypoints")
        limits = self.robot.velocity_limits
        v_max = self.cfg.joint_speed_fraction * np.array([limits.get(n, np.inf) for n in names])
        d = np.maximum(d, np.max(np.abs(np.diff(Q, axis=0)) / v_max, axis=1))
        times = np.concatenate([[0.0], np.cumsum(d)])
        spline = CubicSpline(times, Q, bc_type="clamped")
        idx = [self.joint_index[n] for n in names]
        n_steps = max(1, round(times[-1] / self.dt))
        max_err = 0.0
        for i in range(n_steps):
            cmd = spline(min((i + 1) * self.dt, times[-1]))
            self.drive_to(dict(zip(names, cmd.tolist())))
            self.step()
            q = self.articulation.get_qpos()
            max_err = max(max_err, float(np.max(np.abs(q[idx] - cmd))))
        self.step(round(0.1 / self.dt))
        q = self.articulation.get_qpos()
        final = float(np.max(np.abs(q[idx] - Q[-1])))
        return TrackingResult(max_err, final, n_steps)

    def plan_hand_poses(self, side: str, T_world_hands: list[np.ndarray], ik_cfg: IKConfig = IKConfig(),
                        max_joint_step: float = np.inf, q_start: np.ndarray | None = None) -> np.ndarray:
        """IK for each hand pose (world frame) with warm starts from the arm's configuration now
        (or ``q_start``); VilError if one is unreachable or if consecutive solutions differ by
        more than ``max_joint_step`` rad in a joint."""
        arm = self.arm(side)
        T_world_base = self.link_pose("platform")
        q_seed = self.chain_q(side) if q_start is None else np.asarray(q_start, dtype=np.float64)
        out = []
        for k, T in enumerate(T_world_hands):
            T_base = invert_T(T_world_base) @ np.asarray(T, dtype=np.float64)
            res = arm.ik(T_base, q_seed, self.rng, ik_cfg, n_solutions=8)
            if not res.success:
                raise VilError(
                    f"waypoint {k} of the {side} hand is unreachable (IK error {res.pos_error * 1000:.0f} mm, "
                    f"{res.rot_error_deg:.0f} deg) at {np.round(np.asarray(T)[:3, 3], 3).tolist()}; move the "
                    "target closer to the robot",
                    stage="execute",
                )
            step = float(np.max(np.abs(res.q - q_seed)))
            if step > max_joint_step:
                # a jump between IK branches: the tracked spline would swing the arm through the
                # scene (measured: 2 rad tracking errors and the fingers driven into the table)
                raise ReconfigurationError(
                    f"waypoint {k} of the {side} hand needs an arm reconfiguration ({step:.2f} rad in one step) "
                    f"at {np.round(np.asarray(T)[:3, 3], 3).tolist()}",
                    stage="execute",
                )
            out.append(res.q)
            q_seed = res.q
        return np.array(out)

    def execute_hand_poses(self, side: str, T_world_hands: list[np.ndarray], durations: list[float] | np.ndarray) -> TrackingResult:
        """Move the ``side`` hand through poses (IK per waypoint, warm-started, min-jerk joint
        interpolation, PD tracking)."""
        q = self.plan_hand_poses(side, T_world_hands)
        return self.track(self.arm(side).joint_names, q, np.asarray(durations, dtype=np.float64))

    def track_arm(self, side: str, q: np.ndarray, durations: list[float] | np.ndarray) -> TrackingResult:
        """PD-track a joint trajectory of the ``side`` arm planned by ``plan_hand_poses``."""
        return self.track(self.arm(side).joint_names, q, np.asarray(durations, dtype=np.float64))

    def set_hand(self, side: str, fingers: float, thumb: float | None = None, seconds: float = 0.5) -> None:
        """Ramp the hand's actuators to (fingers, thumb) over ``seconds``."""
        drive = self.hands[side]
        f0, t0 = drive.values["fingers"], drive.values["thumb"]
        thumb = fingers if thumb is None else thumb
        n = max(1, round(seconds / self.dt))
        for i in range(n):
            s = (i + 1) / n
            drive.set(f0 + (fingers - f0) * s, t0 + (thumb - t0) * s)
            self.step()

    # ---- camera ----------------------------------------------------------------------------
    def T_world_camera(self) -> np.ndarray:
        return self.link_pose(self.robot.camera.link)

    def scene_objects(self, include_robot: bool = True) -> list[SceneObject]:
        """Everything the head camera can see, as ray-caster objects at their current poses."""
        objs: list[SceneObject] = []
        sx, sy, sz = self.cfg.table_size
        table = trimesh.creation.box([sx, sy, sz])
        objs.append(SceneObject("table", table, T_from_pose(self.table.pose), (150, 120, 90), instance_id=1))
        for k, (name, (obj, entity)) in enumerate(self.objects.items()):
            objs.append(SceneObject(name, obj.mesh, T_from_pose(entity.pose), (200, 200, 210), instance_id=2 + k))
        if include_robot:
            rid = 2 + len(self.objects)
            for link in self.links:
                mesh = self.robot.link_meshes.get(link.name)
                if mesh is None or link.name in ("head", "head_camera", "neck"):
                    continue
                objs.append(SceneObject(f"robot/{link.name}", mesh, T_from_pose(link.entity_pose), (90, 90, 100), instance_id=rid))
        return objs

    def render_head_camera(self, intrinsics: Intrinsics | None = None) -> RGBDFrame:
        """RGB-D of the head camera (OpenCV frame = the ``head_camera`` link), noise-free."""
        K = intrinsics or self.robot.camera.intrinsics
        return render_rgbd(self.scene_objects(), K, self.T_world_camera(), renderer=self.renderer)

    # ---- grasping with the robot's own hand ------------------------------------------------
    def grasp_at(
        self,
        side: str,
        T_world_grasp: np.ndarray,
        pregrasp_offset: float = 0.1,
        lift: float = 0.15,
        preshape_thumb: float = 0.35,
        clearance: float = 0.2,
    ) -> None:
        """Above -> pre-grasp -> approach -> close -> lift, for a grasp pose in the world frame
        (e.g. estimated from perception). VilError if a waypoint is out of reach."""
        T_grasp = np.asarray(T_world_grasp, dtype=np.float64)
        T_pre = T_grasp @ make_T(t=[0.0, 0.0, -pregrasp_offset])
        # no collision-aware planner: come down from above all objects
        T_above = T_pre.copy()
        T_above[2, 3] = max(T_pre[2, 3] + 0.15, self.objects_top() + clearance)
        T_lift = T_grasp.copy()
        T_lift[2, 3] += lift
        self.set_hand(side, 0.0, preshape_thumb, 0.3)
        self.execute_hand_poses(side, [T_above, T_pre], [1.5, 1.0])
        self.execute_hand_poses(side, [T_grasp], [1.0])
        self.set_hand(side, 1.0, 1.0, 0.6)
        self.execute_hand_poses(side, [T_lift], [1.2])
        self.settle(0.3)

    def grasp(
        self,
        side: str,
        object_name: str,
        T_obj_hand: np.ndarray,
        pregrasp_offset: float = 0.1,
        lift: float = 0.15,
        preshape_thumb: float = 0.35,
    ) -> bool:
        """``grasp_at`` the object's current pose composed with ``T_obj_hand``; True if the object
        was lifted with the hand."""
        T_grasp = self.object_pose(object_name) @ np.asarray(T_obj_hand, dtype=np.float64)
        z0 = self.object_pose(object_name)[2, 3]
        self.grasp_at(side, T_grasp, pregrasp_offset, lift, preshape_thumb)
        return bool(self.object_pose(object_name)[2, 3] - z0 > 0.7 * lift)

    def release(self, side: str, retreat: float = 0.1, seconds: float = 0.6) -> None:
        """Open the hand, then move it back along its approach axis."""
        self.set_hand(side, 0.0, 0.0, seconds)
        T = self.link_pose(self.robot.palm_links[side]) @ make_T(t=[0.0, 0.0, -retreat])
        self.execute_hand_poses(side, [T], [0.8])

    def holds(self, side: str, object_name: str, max_distance: float = 0.12) -> bool:
        """Whether the object is near the palm and touches the hand."""
        palm = self.link_pose(self.robot.palm_links[side])
        obj = self.objects[object_name][0]
        centre = self.object_pose(object_name) @ np.append(np.asarray(obj.mesh.centroid), 1.0)
        if np.linalg.norm(centre[:3] - palm[:3, 3]) > max_distance:
            return False
        prefix = "HandR_" if side == "right" else "HandL_"
        for c in self.scene.get_contacts():
            names = [b.entity.name for b in c.bodies]
            if object_name in names and any(n.startswith(prefix) or n == self.robot.palm_links[side] for n in names):
                return True
        return False

    # ---- rearrangement with the robot ----------------------------------------------------------
    def carry_object_to(
        self,
        side: str,
        object_name: str,
        T_world_object_goal: np.ndarray,
        via_height: float = 0.12,
        durations: tuple[float, float, float] = (1.0, 1.5, 1.0),
        n_interp: int = 4,
    ) -> TrackingResult:
        """Move a held object to ``T_world_object_goal``: up to a travel height (``via_height``
        above the goal, or the current height if higher), across above the goal, down.
        Hand poses follow from the object's current pose in the hand; orientation is
        interpolated (slerp) along the way, ``n_interp`` IK waypoints per segment."""
        from scipy.spatial.transform import Rotation, Slerp

        T_palm = self.link_pose(self.robot.palm_links[side])
        T_obj_palm = invert_T(self.object_pose(object_name)) @ T_palm
        T_goal = np.asarray(T_world_object_goal, dtype=np.float64) @ T_obj_palm
        height = max(T_palm[2, 3], T_goal[2, 3] + via_height)  # travel height
        T_up = T_palm.copy()
        T_up[2, 3] = height
        T_via = T_goal.copy()
        T_via[2, 3] = height
        poses: list[np.ndarray] = []
        times: list[float] = []
        for (A, B), dur in zip([(T_palm, T_up), (T_up, T_via), (T_via, T_goal)], durations):
            slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]])))
            for k in range(1, n_interp + 1):
                u = k / n_interp
                poses.append(make_T(slerp([u]).as_matrix()[0], A[:3, 3] + (B[:3, 3] - A[:3, 3]) * u))
                times.append(dur / n_interp)
        return self.execute_hand_poses(side, poses, times)

    def place_object(
        self,
        side: str,
        object_name: str,
        T_world_object_goal: np.ndarray,
        above: float = 0.03,
        press: float = 0.01,
        max_descent: float = 0.08,
    ) -> None:
        """Carry the object to ``above`` m over the goal, lower it until it touches something
        (then ``press`` further), open the hand, retreat and let it settle."""
        T_pre = np.asarray(T_world_object_goal, dtype=np.float64).copy()
        T_pre[2, 3] += above
        self.carry_object_to(side, object_name, T_pre)
        self.settle(0.3)
        d = self.lower_until_support(side, object_name, max_descent, press, step=0.004, step_seconds=0.08)
        if d.error is not None:
            raise VilError(d.error, stage="execute")
        self.settle(0.3)
        self.release(side)
        self.settle(1.0)

    def lower_until_support(self, side: str, object_name: str, max_descent: float, press: float,
                            step: float = 0.004, step_seconds: float = 0.08, min_normal_z: float = 0.0) -> Descent:
        """A guarded move: lower the ``side`` hand, holding the object, in ``step`` m steps until
        the object touches a support (``object_touches_support``; with a wrist force sensor on
        the real robot), then ``press`` m further, at most ``max_descent`` m. A step out of reach
        ends it (``Descent.error``)."""
        T = self.link_pose(self.robot.palm_links[side])
        depth, touched = 0.0, None
        while depth < max_descent:
            if touched is None and self.object_touches_support(object_name, min_normal_z):
                touched = depth
            if touched is not None and depth >= touched + press:
                break
            depth += step
            try:
                self.execute_hand_poses(side, [make_T(t=[0.0, 0.0, -depth]) @ T], [step_seconds])
            except VilError as e:
                return Descent(depth, touched, str(e))
        return Descent(depth, touched)

    def object_touches_support(self, object_name: str, min_normal_z: float = 0.0) -> bool:
        """Whether the object touches anything but the hands (the table, another object); with
        ``min_normal_z`` only contacts whose normal is at least that vertical count (something
        it stands on, not a wall it leans on)."""
        hand_prefixes = ("HandR_", "HandL_")
        for c in self.scene.get_contacts():
            names = [b.entity.name for b in c.bodies]
            if object_name not in names:
                continue
            other = names[1] if names[0] == object_name else names[0]
            if other.startswith(hand_prefixes) or other.endswith("_palm"):
                continue
            if any(p.separation < 1e-3 and abs(float(p.normal[2])) >= min_normal_z for p in c.points):
                return True
        return False

    def check_task(self, kind: str, source: str, target: str, source_trajectory: np.ndarray | None = None) -> object:
        """``check_pour`` / ``check_place`` on the current poses of two scene objects."""
        from vil_app.sim.rearrange import check_place, check_pour

        src_obj, tgt_obj = self.objects[source][0], self.objects[target][0]
        if kind == "pour":
            return check_pour(src_obj, tgt_obj, self.object_pose(source), self.object_pose(target))
        if kind == "place":
            return check_place(src_obj, tgt_obj, self.object_pose(source), self.object_pose(target), source_trajectory)
        raise VilError(f"unknown task kind {kind!r}; known: pour, place")
