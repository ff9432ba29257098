"""Choosing one execution trial's grasp and planning its motion: the first candidate (in the
evaluator's order) whose grasp pose, a goal pose, a grasp check on the reconstruction, an approach
path free of the observed scene and a transport to above the goal are all feasible for the arm.

Split out of ``execute.py``: the search keeps counters and caches across candidates (why each
was rejected, the goal attempts spent, the checks run), which a class holds more plainly than
closures inside one long trial function.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.motion.ik import IKConfig

if TYPE_CHECKING:
    from vil_app.motion.approach import ApproachPath
    from vil_app.pipeline.execute_config import ExecuteConfig
    from vil_app.pipeline.trial_results import Candidates, Completed, Seen, TrialReport


# ``grasping/checked``: the grasps tried on the reconstruction, by their outcome there (held;
# lifted, then lost in the shake or hold, sliding in the lift or pushed as the fingers closed; dropped, never held or lost in the turn)
CHECK_COLOURS: dict[str, tuple[int, int, int]] = {"held": (60, 200, 90), "lifted": (240, 160, 40),
                                                  "dropped": (220, 60, 60)}


def line_poses(T_a: np.ndarray, T_b: np.ndarray, n: int) -> list[np.ndarray]:
    """``n`` poses from ``T_a`` (excluded) to ``T_b`` on the straight line between their origins,
    with ``T_b``'s rotation (here both have the same one)."""
    out = []
    for s in np.linspace(0.0, 1.0, n + 1)[1:]:
        T = T_b.copy()
        T[:3, 3] = (1.0 - s) * T_a[:3, 3] + s * T_b[:3, 3]
        out.append(T)
    return out


@dataclass(frozen=True, eq=False)
class GoalOptions:
    """Where the source may end: the demonstrated relation to the target, turned about the
    target's axis where the target is symmetric under the turn, about a round source's own axis,
    and (pouring) raised."""

    T_world_target: np.ndarray
    options: list[tuple[float, float, np.ndarray, float]]
    """(target turn deg, source turn deg, the world motion of the source to the goal, raise m)."""
    raise_rank: list[int]
    """Per option, the index of its raise in the configured raises (0: the demonstrated height)."""

    def hand_goal(self, j: int, T_grasp: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The hand's goal under option ``j`` for grasp ``T_grasp`` turned by ``U``."""
        _, _, M, dz = self.options[j]
        return make_T(t=[0.0, 0.0, dz]) @ M @ invert_T(U) @ T_grasp


@dataclass(frozen=True, eq=False)
class TrialPlan:
    """The chosen grasp and the joint trajectories that execute it (planned here, executed as
    they are: IK again at execution could pick another branch)."""

    candidate: int
    T_grasp: np.ndarray
    path: ApproachPath
    q_approach: np.ndarray
    q_close: np.ndarray
    q_lift: np.ndarray
    T_goal: np.ndarray
    transport: list[np.ndarray]
    q_transport: np.ndarray
    goal_yaw_deg: float


class GraspPlanner:
    """Plans one trial's grasp and motion; every rejection is counted in ``report.metrics``."""

    def __init__(self, cfg: ExecuteConfig, skill: Any, sim: Any, hand: Any, T_palm_hand: np.ndarray,
                 arm_checker: Callable[[np.ndarray], Any], rec: Any, index: int, report: TrialReport,
                 canonical_source: trimesh.Trimesh | None = None) -> None:
        """``arm_checker(points)``: the arm's links checked against those world points and the
        table. ``canonical_source``: the source category's canonical mesh, whose material
        fraction of its convex hull weighs the reconstruction in the grasp check
        (``GraspCheckConfig.mass``); None: the reconstruction weighs its own volume."""
        self.cfg, self.skill, self.sim, self.hand, self.rec = cfg, skill, sim, hand, rec
        self.canonical_source = canonical_source
        self.side = skill.hand_side
        self.off, self.inv_off = T_palm_hand, invert_T(T_palm_hand)
        self.arm_checker, self.index, self.report = arm_checker, index, report
        self.counts: Counter[str] = Counter()
        self.goal_attempts = 0
        self.reach_ik = dataclasses.replace(IKConfig(), restarts=cfg.reach_check_restarts)
        self.gp = float(np.clip(skill.grasp_phase, 0.05, 0.95))
        self.shoulder = sim.link_pose(f"{self.side}_shoulder_1")[:3, 3]

    # -------------------------------------------------------------- goal and transport
    def _spend_goal_attempt(self) -> bool:
        """Counts one goal attempt; False (nothing counted) once the trial's budget is spent."""
        if self.goal_attempts >= self.cfg.max_goal_attempts:
            return False
        self.goal_attempts += 1
        return True

    def _first_reachable_goal(self, goals: GoalOptions, T: np.ndarray, U: np.ndarray, arm_transport: Any
                              ) -> list[int] | None:
        """The goal options of grasp ``T`` (turned by ``U``), unraised first and nearest the
        shoulder first at each height, from the first with an IK solution at all on; tried
        before the grasp is checked and its approach planned: in a place_bottle trial that
        took 131 s, 95 candidates went through both and then had no goal in reach. (In two
        pour_bottle trials the goals out of reach were 0.75-0.87 m from the shoulder, the
        reachable ones 0.59-0.81 m.) Goals where the wrist itself would meet the target
        (``arm_transport.wrist_collides``) are left out first, without IK or an attempt spent."""
        poses = [goals.hand_goal(j, T, U) for j in range(len(goals.options))]
        free = [not arm_transport.wrist_collides(G) for G in poses]
        self.counts["wrist_collision_at_goal"] += len(free) - sum(free)
        dist = [np.linalg.norm(G[:3, 3] - self.shoulder) for G in poses]
        # a raised pour only where no turn at the demonstrated height is in reach: sorted by
        # distance alone, every goal of 6 pour_mug trials was the highest (nearest the
        # shoulder), and 3 of them poured outside the rim or not at all
        order = [int(j) for j in np.lexsort((dist, goals.raise_rank)) if free[j]]
        for i, j in enumerate(order):
            if not self._spend_goal_attempt():
                return None
            try:
                self.sim.plan_hand_poses(self.side, [poses[j]], ik_cfg=self.reach_ik)
                return order[i:]
            except VilError:
                self.counts["goal_ik_failed"] += 1
        return None

    def _plan_transport(self, goals: GoalOptions, T: np.ndarray, U: np.ndarray, q_lifted: np.ndarray,
                        options: list[int], arm_transport: Any, clear: Any
                        ) -> tuple[float, np.ndarray, list[np.ndarray], np.ndarray] | None:
        """The transport of grasp ``T`` (turned by ``U`` about a symmetric source's axis): the
        primitive from the lift to above the goal (where the robot looks at the source in its
        hand), for the first reachable of the goal ``options`` (turns of the goal and, pouring,
        heights). The goal pose alone is checked first: of 86 blocked transports in one
        pour_mug trial, 81 were blocked at the goal, and a whole transport costs 15 IK
        solutions. Returns (target turn, hand goal, transport poses, their joints)."""
        from vil_app.motion.approach import densify
        from vil_app.motion.vmp import ViaPoint
        from vil_app.sim.robot_sim import ReconfigurationError

        cfg, sim = self.cfg, self.sim
        T_lift = make_T(t=[0.0, 0.0, cfg.lift_height]) @ T
        xs_t = np.linspace(self.gp, 0.0, cfg.vmp_waypoints + 1)[1:]
        for j in options:
            if not self._spend_goal_attempt():
                return None
            yaw, src_yaw, _, dz = goals.options[j]
            T_goal = goals.hand_goal(j, T, U)
            try:
                q_goal = sim.plan_hand_poses(self.side, [T_goal], ik_cfg=self.reach_ik, q_start=q_lifted)
            except VilError:
                self.counts["goal_ik_failed"] += 1
                continue
            if arm_transport.first_collision(q_goal) >= 0:
                self.counts["arm_collision_at_goal"] += 1
                continue
            T_above = clear.raised(make_T(t=[0.0, 0.0, cfg.check_height]) @ T_goal)
            vmp_t = self.skill.primitive.adapt(goal=T_above @ self.inv_off,
                                               via_points=[ViaPoint(self.gp, T_lift @ self.inv_off)])
            spacing = cfg.approach.waypoint_spacing
            poses = densify(T_lift, [P @ self.off for P in vmp_t.rollout(xs_t)], spacing)
            poses = densify(T_lift, [clear.raised(P) for P in poses], spacing)
            try:
                # a jump between IK branches spins a joint through up to 2 pi on the way
                # (traced: Elb2 turned 5.7 rad in one step, the bottle was flung 1 m)
                q = sim.plan_hand_poses(self.side, poses, q_start=q_lifted, max_joint_step=cfg.max_joint_step)
                q_goal = sim.plan_hand_poses(self.side, [T_goal], q_start=q[-1], max_joint_step=cfg.max_joint_step)
            except ReconfigurationError:
                self.counts["transport_reconfiguration"] += 1
                continue
            except VilError:
                self.counts["goal_ik_failed"] += 1
                continue
            if arm_transport.first_collision(np.vstack([q, q_goal])) >= 0:
                self.counts["arm_collision_transport"] += 1
                continue
            self.report.metrics["goal_raised_m"] = dz
            self.report.metrics["goal_source_yaw_deg"] = src_yaw
            self.report.metrics["above_goal_m"] = float(T_above[2, 3] - T_goal[2, 3])
            return yaw, T_goal, poses, q
        return None

    # -------------------------------------------------------------- the grasp check
    def _grasp_checker(self, seen: Seen, done: Completed) -> Any:
        """Grasp trials on the reconstruction (with the target beside it as the hull of its
        completed cloud), or None where disabled or where the reconstruction cannot be cut into
        a closed body."""
        from vil_app.sim.grasp_trial import MeshGraspChecker

        if not self.cfg.grasp_check.enabled:
            return None
        c_src = np.asarray(done.source_mesh.centroid)
        z_table = float(c_src[2] - seen.table.height(c_src[None])[0] / seen.table.normal[2])  # under the source
        try:
            target_hull = trimesh.PointCloud(done.target.points).convex_hull
            solid = None
            if self.canonical_source is not None:
                canon = self.canonical_source
                solid = float(done.source_mesh.convex_hull.volume * canon.volume / canon.convex_hull.volume)
            checker = MeshGraspChecker(done.source_mesh, self.cfg.grasp_check, self.side, z_table, seed=self.index,
                                       obstacles_world=(target_hull,), solid_volume=solid)
            self.report.metrics["grasp_check_mass_scale"] = checker.mass_scale
            return checker
        except VilError as e:
            self.report.metrics["grasp_check_error"] = str(e)
            if self.rec is not None:
                import rerun as rr

                self.rec.log("grasping/check_note", rr.TextLog(f"grasp checks skipped: {e}"))
            return None

    # -------------------------------------------------------------- the search
    def plan(self, seen: Seen, done: Completed, cands: Candidates, goals: GoalOptions) -> TrialPlan | None:
        """The first candidate in ``cands.order`` (candidates the grasp check lifted and lost
        later, ones it never held last) with a reachable grasp, goal, approach and transport."""
        from vil_app.grasping.collision import hand_spheres
        from vil_app.motion.approach import HandPathChecker, approach_paths, hover_pose
        from vil_app.motion.transport import TransportClearance
        from vil_app.motion.vmp import ViaPoint

        cfg, sim, report = self.cfg, self.sim, self.report
        side, off, inv_off = self.side, self.off, self.inv_off
        T_now = sim.link_pose(f"{side}_palm")
        centres, radii, _ = hand_spheres(self.hand)
        # the reconstructions and what the camera saw (a reconstruction can come out lower than
        # the object: the palm then met the top of a bottle on a path that looked free)
        tgt_points = np.vstack([done.target.points, seen.target])
        scene_points = np.vstack([done.source, done.target.points, seen.source, seen.target])
        obstacles = HandPathChecker(centres, radii, scene_points, cfg.approach)
        arm_scene = self.arm_checker(scene_points)
        # carrying the source, the arm must clear the target (the source moves with the hand)
        arm_transport = self.arm_checker(tgt_points)
        xs_a = np.linspace(1.0, self.gp, cfg.approach_waypoints + 1)[1:]
        n = cfg.straight_line_steps
        checker = self._grasp_checker(seen, done)
        # reachable, but the trial on the reconstruction lifted it and lost it in the shake or
        # hold (``lifted``), or never held it (``dropped``): tried after the unchecked candidates
        # (lifted ones before them once the trial budget is spent)
        lifted: list[int] = []
        dropped: list[int] = []
        held: set[int] = set()
        checked: set[int] = set()
        lifted_all: set[int] = set()

        def candidate_order() -> Iterator[int]:
            for k in cands.order:
                if len(checked) >= cfg.grasp_check.max_checks:
                    while lifted:
                        yield lifted.pop(0)
                yield int(k)
            while lifted:
                yield lifted.pop(0)
            yield from list(dropped)

        chosen: TrialPlan | None = None
        n_planned = 0
        goal_order: dict[int, list[int] | None] = {}
        check_shift: dict[int, tuple[float, float, float, float]] = {}
        for k in candidate_order():
            if self.goal_attempts >= cfg.max_goal_attempts:
                self.counts["planning_budget_spent"] += 1
                break
            n_planned += 1
            T, U = cands.T[k], cands.turned_by[k]
            T_hover = hover_pose(T, cfg.approach)
            primitive = [P @ off for P in self.skill.primitive.adapt(
                start=T_now @ inv_off, via_points=[ViaPoint(self.gp, T_hover @ inv_off)]).rollout(xs_a)]
            try:  # the grasp pose itself first: cheap, and most unreachable grasps fail here
                sim.plan_hand_poses(side, [T], ik_cfg=self.reach_ik)
            except VilError:
                self.counts["grasp_unreachable"] += 1
                continue
            if k not in goal_order:
                goal_order[k] = self._first_reachable_goal(goals, T, U, arm_transport)
            options = goal_order[k]
            if options is None:
                self.counts["goal_unreachable"] += 1
                continue
            if checker is not None and k not in checked and len(checked) < cfg.grasp_check.max_checks:
                checked.add(k)
                # the hand's turn from the grasp to the first reachable goal (a pour's tilt)
                turn = goals.hand_goal(options[0], T, U)[:3, :3] @ T[:3, :3].T if cfg.grasp_check.task_turn else None
                trial = checker.check(T, k, task_turn=turn)
                check_shift[k] = (trial.closing_translation, trial.closing_rotation_deg,
                                  trial.settling_translation, trial.settling_rotation_deg)
                reason = cfg.grasp_check.verdict(trial)
                if reason != "success":
                    self.counts[f"sim_check:{reason}"] += 1
                    if reason in ("dropped_during_shake", "dropped_during_hold", "loose_lift", "pushed_while_closing"):
                        lifted.append(k)
                        lifted_all.add(k)
                    else:
                        dropped.append(k)
                    continue
                held.add(k)
            path, q_plan, n_options, arm_hit = None, None, 0, False
            legs: list[list[np.ndarray]] = []
            for option in approach_paths(T_now, T, primitive[:-1], obstacles, cfg.approach):
                if n_options == cfg.approach_options:
                    break
                n_options += 1
                legs = [option.transit + line_poses(option.T_entry, option.T_pre, n), line_poses(option.T_pre, T, n),
                        line_poses(T, make_T(t=[0.0, 0.0, cfg.lift_height]) @ T, n)]
                try:
                    q_plan = sim.plan_hand_poses(side, [P for leg in legs for P in leg],
                                                 max_joint_step=cfg.max_joint_step)
                except VilError:
                    q_plan = None
                    continue
                if arm_scene.first_collision(q_plan) >= 0:
                    arm_hit, q_plan = True, None
                    continue
                path = option
                break
            if path is None or q_plan is None:
                self.counts["arm_collision" if arm_hit else "grasp_unreachable" if n_options else "no_free_approach"] += 1
                continue
            q_approach, q_close, q_lift = np.split(q_plan, np.cumsum([len(leg) for leg in legs])[:-1])
            # the carried source crosses the target's rim above it, and enters from above
            clear = TransportClearance(T, done.source, tgt_points, cfg.transport_clearance, cfg.transport_margin)
            tp = self._plan_transport(goals, T, U, q_lift[-1], options, arm_transport, clear)
            if tp is None:
                self.counts["goal_unreachable"] += 1
                continue
            yaw, T_goal, transport, q_transport = tp
            chosen = TrialPlan(k, T, path, q_approach, q_close, q_lift, T_goal, transport, q_transport, yaw)
            p = cands.p[k]
            report.metrics["grasp_score"] = float(p) if np.isfinite(p) else None
            report.metrics["grasp_descriptor_loss"] = float(cands.losses[k])
            report.metrics["approach"] = f"{path.kind}/{path.entry}"
            report.metrics["goal_yaw_deg"] = yaw
            if checker is not None:
                report.metrics["grasp_check"] = ("held" if k in held else "dropped" if k in dropped else
                                                  "lifted" if k in checked else "not_checked")
                if k in check_shift:  # how far the reconstruction moved in the hand while closing and lifting
                    (report.metrics["check_closing_shift_m"], report.metrics["check_closing_turn_deg"],
                     report.metrics["check_lift_shift_m"], report.metrics["check_lift_turn_deg"]) = check_shift[k]
            break
        report.metrics["candidates_rejected"] = dict(self.counts)
        report.metrics["grasp_checks"] = len(checked)
        report.metrics["planned_grasps"] = n_planned
        report.metrics["goal_attempts"] = self.goal_attempts
        if self.rec is not None and checked:
            import rerun as rr

            ks = sorted(checked)
            colours = [CHECK_COLOURS["held" if k in held else "lifted" if k in lifted_all else "dropped"] for k in ks]
            self.rec.log("grasping/checked", rr.Points3D(cands.T[ks, :3, 3], colors=colours, radii=0.006))
        return chosen
