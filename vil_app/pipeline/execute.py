"""``vil-app execute``: a learned skill performed by the simulated robot on novel objects.

Per trial (paper, "MIMO-based Grasp Framework" (c)): head camera RGB-D -> table and object
segmentation -> roles by which category's MIMO explains each cloud -> MIMO reconstruction ->
grasps sampled from the skill's GMM (canonical frame) -> transferred to the observed object ->
scored by the grasp evaluator and refined where p < xi -> the best reachable grasp -> placement
target by relational transfer -> hand trajectory from the skill's movement primitive adapted to
the current hand pose, the grasp (via-point) and the goal -> IK -> PD-tracked execution, hand
closing, task motion, release -> grasp and rearrangement checks.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import trimesh

from vil_app.config import save_config
from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T, remove_twist_about_line, rotation_angle_deg
from vil_app.io import atomic_write_text
from vil_app.perception.scene import TablePlane
from vil_app.perception.single_view import locate_held_object
from vil_app.pipeline.execute_config import ExecuteConfig, transfer_config
from vil_app.pipeline.target_completion import complete_target
from vil_app.pipeline.trial_results import (
    Candidates,
    Completed,
    Executed,
    ExecuteReport,
    Seen,
    TrialReport,
)
from vil_app.rendering.noise import DepthNoise, apply_depth_noise
from vil_app.sim.rearrange import retreat_pose

if TYPE_CHECKING:
    from vil_app.pipeline.grasp_planning import GoalOptions, TrialPlan


class _Laps:
    """Wall time of each stage since the previous lap (s), summed over a trial's grasp attempts."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self.t0 = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = round(self.timings.get(name, 0.0) + now - self.t0, 3)
        self.t0 = now


class _EpisodeLogger:
    """Logs the robot's links, the objects and the palm on ``sim_time`` every few physics steps."""

    def __init__(self, rec: Any, sim: Any, every: int, t_offset: float, side: str) -> None:
        self.rec, self.every, self.t_offset, self.side = rec, every, t_offset, side
        self.logged: set[str] = set()
        self(sim, force=True)

    def __call__(self, sim: Any, force: bool = False) -> None:
        if sim.n_steps % self.every and not force:
            return
        from vil_app.sim.viz import log_robot_state

        self.logged = log_robot_state(self.rec, sim, camera_root=None, meshes_logged=self.logged,
                                      time_offset=self.t_offset)
        palm = sim.link_pose(f"{self.side}_palm")
        self.rec.log("execute/world/palm", _rr().Points3D([palm[:3, 3]], radii=0.004, colors=[[250, 200, 0]]))


def _extents(points: np.ndarray) -> np.ndarray:
    """Extents of a cloud along its principal axes (2nd to 98th percentile), largest first."""
    c = np.asarray(points, dtype=np.float64)
    c = c - c.mean(axis=0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    p = c @ Vt.T
    e = np.percentile(p, 98, axis=0) - np.percentile(p, 2, axis=0)
    return np.maximum(np.sort(e)[::-1], 1e-3)


def _pour_diagnostics(sim: Any, side: str, src: Any, T_goal_planned: np.ndarray, T_goal: np.ndarray,
                      T_grasp: np.ndarray, T_obj_start: np.ndarray, T_palm_obj_lifted: np.ndarray) -> dict[str, Any]:
    """Evaluation only (the true objects): where the plan would have put the source had it sat in
    the hand as it stood before the grasp, where it is, how its pose in the hand changed since the
    grasp and since the lift, and how far the palm is from its goal. Separates a wrong plan from a
    source that moved in the hand (pour_bottle, 2026-12-18: plans 0.3-0.9 cm from the bowl's axis
    poured 6-9 cm off it)."""
    from vil_app.sim.rearrange import opening_centre

    T_planned = T_goal_planned @ invert_T(T_grasp) @ T_obj_start
    T_src, T_palm = sim.object_pose("source"), sim.link_pose(f"{side}_palm")
    T_tw = invert_T(sim.object_pose("target"))
    out: dict[str, Any] = {}
    for name, T_s in (("planned", T_planned), ("final", T_src)):
        out[f"{name}_opening_in_target"] = [float(x) for x in (T_tw @ T_s @ np.append(opening_centre(src), 1.0))[:3]]
    out["planned_radial"] = float(np.linalg.norm(out["planned_opening_in_target"][:2]))
    out["robot_in_target"] = [float(x) for x in (T_tw @ np.append(sim.link_pose(f"{side}_shoulder_1")[:3, 3], 1.0))[:3]]
    out["goal_tracking_error_m"] = float(np.linalg.norm(T_palm[:3, 3] - T_goal[:3, 3]))
    out["goal_correction_m"] = float(np.linalg.norm(T_goal[:3, 3] - T_goal_planned[:3, 3]))
    for name, T_ref in (("grasp", invert_T(T_grasp) @ T_obj_start), ("lift", T_palm_obj_lifted)):
        d = invert_T(T_ref) @ invert_T(T_palm) @ T_src
        out[f"in_hand_change_since_{name}_m"] = float(np.linalg.norm(d[:3, 3]))
        out[f"in_hand_change_since_{name}_deg"] = float(rotation_angle_deg(np.eye(3), d[:3, :3]))
    return out


def transport_durations(T_from: np.ndarray, poses: list[np.ndarray], cfg: ExecuteConfig) -> list[float]:
    """Per transport waypoint (from the palm pose ``T_from``), its share of
    ``cfg.transport_seconds`` (``cfg.transport_timing``)."""
    from vil_app.motion.approach import durations_by_length

    if cfg.transport_timing == "uniform":
        return [cfg.transport_seconds / len(poses)] * len(poses)
    return durations_by_length(T_from, poses, cfg.transport_seconds, cfg.transport_turn_radius)


def _after_missed(cands: Candidates, missed: list[np.ndarray], distance: float) -> Candidates:
    """``cands`` with the candidates near a grasp that missed (poses in the source's frame;
    position within ``distance`` m, approach within 30 deg) moved to the end of the order."""
    if not missed:
        return cands
    T_canon = invert_T(cands.T_world_canon)[None] @ cands.T
    near = np.zeros(len(cands.T), dtype=bool)
    for M in missed:
        close = np.linalg.norm(T_canon[:, :3, 3] - M[:3, 3], axis=1) < distance
        aligned = T_canon[:, :3, 2] @ M[:3, 2] > np.cos(np.radians(30.0))
        near |= close & aligned
    order = np.asarray(cands.order)
    order = np.concatenate([order[~near[order]], order[near[order]]])
    return dataclasses.replace(cands, order=order)


def _look_at_table(sim: Any) -> None:
    """Turn the head to the table in front of the robot, where the objects are seen."""
    sim.look_at(np.array([0.6, -0.08, sim.table_top]))
    sim.settle(0.5)


def _rr() -> Any:
    import rerun as rr

    return rr


class Executor:
    """Runs trials of one skill. Loads MIMO fields and the evaluator once."""

    def __init__(self, skill: Any, cfg: ExecuteConfig, rec: Any = None, objects: tuple[Path, ...] = (),
                 fields: tuple[Any, Any] | None = None, skill_dir: Path | None = None) -> None:
        """``fields``: (source, target) MIMO fields to use instead of the shipped weights;
        ``skill_dir`` is needed for ``scene="demo"`` (the demo's reconstructed objects)."""
        from vil_app.grasping.hand_model import load_hand
        from vil_app.grasping.retarget import palm_offset
        from vil_app.mimo.field import load_mimo
        from vil_app.robots import get_robot

        get_robot(cfg.robot)  # unknown robot -> VilError listing the known ones
        if skill.kind == "pour" and cfg.pour_squeeze is not None:
            trial = dataclasses.replace(cfg.grasp_check.trial, squeeze=cfg.pour_squeeze)
            cfg = dataclasses.replace(cfg, grasp_check=dataclasses.replace(cfg.grasp_check, trial=trial))
        self.skill, self.cfg, self.rec, self.objects = skill, cfg, rec, objects
        variant = cfg.mimo_variant or skill.mimo_variant
        if fields is None:
            fields = (load_mimo(skill.source_category, variant), load_mimo(skill.target_category, variant))
        self.source_field, self.target_field = fields
        d_skill = int(np.asarray(skill.placement.target_descriptors).shape[-1])
        if d_skill != self.target_field.descriptor_dim:
            raise VilError(
                f"the skill was learned with {d_skill}-d MIMO descriptors but the {variant} weights give "
                f"{self.target_field.descriptor_dim}-d; re-run `vil-app learn` with these weights"
            )
        self.evaluator = None
        self.evaluator_note = "off (use_evaluator false)"
        if cfg.use_evaluator:
            from vil_app.grasping.evaluator import load_evaluator

            self.evaluator = load_evaluator()
            self.evaluator_note = "on"
            auc = self.evaluator.meta.get("metrics", {}).get(f"holdout_auc_{skill.source_category}")
            if cfg.evaluator_min_auc > 0 and (auc is None or auc < cfg.evaluator_min_auc):
                self.evaluator = None
                self.evaluator_note = (f"off: held-out AUC on {skill.source_category} "
                                       + ("unknown" if auc is None else f"{auc:.3f}")
                                       + f" < evaluator_min_auc {cfg.evaluator_min_auc}")
        self.side = skill.hand_side
        self.hand = load_hand(side=self.side)  # type: ignore[arg-type]
        self._arm_spheres: Any = None
        self._canonical_checker: Any = None
        self._canonical_mesh: Any = None
        self.T_palm_hand = palm_offset(self.hand)
        self.t_offset = 0.0
        self.demo_scene = None
        if cfg.scene == "demo":
            from vil_app.pipeline.demo_scene import demo_trial_scene

            if skill_dir is None:
                raise VilError("--scene demo needs the skill directory")
            self.demo_scene = demo_trial_scene(Path(skill_dir))

    # ------------------------------------------------------------------ stages
    def _head_view(self, sim: Any, rng: np.random.Generator) -> tuple[Any, np.ndarray, Any, np.ndarray, list]:
        """The head camera's frame, its depth (noisy if ``camera_noise``), intrinsics, pose and
        the robot's link meshes at the measured joints (for the self-filter)."""
        from vil_app.rendering.raycast import render_rgbd

        K = sim.robot.camera.intrinsics
        T_wc = sim.T_world_camera()
        scene_objects = sim.scene_objects()
        frame = render_rgbd(scene_objects, K, T_wc, renderer=sim.renderer, with_normals=self.cfg.camera_noise)
        depth = frame.depth
        if self.cfg.camera_noise:
            depth = apply_depth_noise(frame.depth, frame.normals, K, DepthNoise(), rng)
        robot_meshes = [o.mesh.copy().apply_transform(o.T_world_obj) for o in scene_objects if o.name.startswith("robot/")]
        return frame, depth, K, T_wc, robot_meshes

    def _correct_goal(self, sim: Any, rng: np.random.Generator, T_goal: np.ndarray, T_grasp: np.ndarray,
                      src_cloud: np.ndarray, tgt_cloud: np.ndarray, table: TablePlane, report: TrialReport,
                      twist_axis: tuple[np.ndarray | None, np.ndarray] | None = None, key: str = "in_hand"
                      ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_located_goal`, and what the look decided as a line of ``execute/held``."""
        out = self._located_goal(sim, rng, T_goal, T_grasp, src_cloud, tgt_cloud, table, report, twist_axis, key)
        if self.rec is not None:
            m = report.metrics
            detail = "" if f"{key}_hypothesis" not in m else (
                f": the {m[f'{key}_hypothesis']} pose, view consistency {m[f'{key}_consistency']:.2f}, "
                f"shift {m[f'{key}_shift_m'] * 100:.1f} cm, turn {m[f'{key}_turn_deg']:.0f} deg")
            self.rec.log("execute/held", _rr().TextLog(f"{key}: {m[key]}{detail}"))
        return out

    def _located_goal(self, sim: Any, rng: np.random.Generator, T_goal: np.ndarray, T_grasp: np.ndarray,
                      src_cloud: np.ndarray, tgt_cloud: np.ndarray, table: TablePlane, report: TrialReport,
                      twist_axis: tuple[np.ndarray | None, np.ndarray] | None, key: str
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Look at the held source, locate it (the grasp may have shifted it in the hand) and
        return the hand goal that brings it, as it is held now, to its planned goal.
        ``twist_axis``: a point on the source's own axis (None: its centroid, as for a round
        source) and the axis direction (world, at the grasp); the located turn about that axis
        is dropped (``ExecuteConfig.drop_in_hand_twist``).
        Returns the goal and the grasp pose that describes how the source is held now (``T_grasp``
        itself where nothing was corrected); ``key`` names the metrics."""

        cfg = self.cfg
        T_hand = sim.link_pose(f"{self.side}_palm")
        D0 = T_hand @ invert_T(T_grasp)  # the source's motion if it sat in the hand as planned
        model = src_cloud @ D0[:3, :3].T + D0[:3, 3]
        sim.look_at(model.mean(axis=0))
        sim.settle(cfg.look_seconds)
        T_hand = sim.link_pose(f"{self.side}_palm")
        D0 = T_hand @ invert_T(T_grasp)
        model = src_cloud @ D0[:3, :3].T + D0[:3, 3]
        _, depth, K, T_wc, robot_meshes = self._head_view(sim, rng)
        est = locate_held_object(depth, K, T_wc, model, robot_meshes, tgt_cloud, cfg.held, table)
        if est is None:
            report.metrics[key] = "not_visible"
            return T_goal, T_grasp
        if self.rec is not None:
            from vil_app.viz.core import log_points

            located = model @ est.T_correction[:3, :3].T + est.T_correction[:3, 3]
            log_points(self.rec, "execute/world/held/predicted", model, (230, 160, 120), static=False)
            log_points(self.rec, "execute/world/held/located", located, (240, 90, 40), static=False)
        centre = model.mean(axis=0)
        C = est.T_correction
        if twist_axis is not None:
            # the turn about the axis line is dropped; where the line passes stays where C moved it
            point, direction = twist_axis
            a = D0[:3, :3] @ direction
            pivot = centre
            if point is not None:  # the axis point nearest the centroid (a mug's handle pulls it off the axis)
                q = D0[:3, :3] @ point + D0[:3, 3]
                pivot = q + np.dot(centre - q, a) * a
            C = remove_twist_about_line(C, pivot, a)
        shift = float(np.linalg.norm(C[:3, :3] @ centre + C[:3, 3] - centre))
        turn = float(rotation_angle_deg(C[:3, :3], np.eye(3)))
        report.metrics.update({f"{key}_shift_m": shift, f"{key}_turn_deg": turn, f"{key}_fitness": est.fitness,
                               f"{key}_consistency": est.consistency, f"{key}_hypothesis": est.hypothesis})
        if shift > cfg.max_in_hand_shift or turn > cfg.max_in_hand_turn_deg or est.fitness < 0.5:
            report.metrics[key] = "implausible"
            return T_goal, T_grasp
        D = C @ D0
        T_new = T_goal @ invert_T(T_grasp) @ invert_T(D) @ T_hand
        try:
            sim.plan_hand_poses(self.side, [T_new])
        except VilError:
            report.metrics[key] = "corrected_goal_unreachable"
            return T_goal, T_grasp
        report.metrics[key] = "corrected"
        return T_new, invert_T(D) @ T_hand

    def _observe(self, sim: Any, rng: np.random.Generator) -> tuple[Any, Any, np.ndarray]:
        """Head camera RGB-D (with the depth noise model) -> table + two object clouds."""
        from vil_app.perception.single_view import segment_tabletop
        from vil_app.rendering.raycast import RGBDFrame

        frame, depth, K, T_wc, robot_meshes = self._head_view(sim, rng)
        obs = segment_tabletop(depth, K, T_wc, robot_meshes=robot_meshes, n_objects=2)
        if self.rec is not None:
            from vil_app.viz.rgbd import log_rgbd

            # what the robot saw: rgb and noisy depth (the renderer's instance ids are not shown)
            seen = RGBDFrame(frame.rgb, depth, np.zeros_like(frame.seg))
            log_rgbd(self.rec, "execute/head_camera", seen, K, T_wc)
        return obs, K, T_wc

    def _assign_roles(self, clouds: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Which cloud is the source: the assignment whose two categories' MIMO fields explain
        the clouds best (mean |occupancy logit| at the observed surface points, which a field
        of the right category keeps near the 0.5 level set), plus ``role_size_weight`` times how
        far each cloud's two largest extents are from its role's canonical object's (|log
        ratio|). The fields alone swapped the demo's mug and bowl (misfits 3.29 vs 3.38); the
        sizes told them apart (1.22 vs 0.39)."""
        def misfit(field: Any, cloud: np.ndarray) -> float:
            lat = field.encode(cloud)
            p = np.clip(field.occupancy(lat, cloud), 1e-4, 1 - 1e-4)
            return float(np.mean(np.abs(np.log(p / (1 - p)))))

        sizes = (_extents(self.skill.canonical_cloud)[:2], _extents(self.skill.placement.target_cloud)[:2])

        def cost(cloud: np.ndarray, role: int) -> float:
            field = self.source_field if role == 0 else self.target_field
            size = float(np.abs(np.log(_extents(cloud)[:2] / sizes[role])).sum())
            return misfit(field, cloud) + self.cfg.role_size_weight * size

        a, b = clouds[0], clouds[1]
        keep = cost(a, 0) + cost(b, 1)
        swap = cost(b, 0) + cost(a, 1)
        return (a, b) if keep <= swap else (b, a)

    def _canonical_source(self) -> Any:
        """The source category's canonical mesh (built once per executor)."""
        from vil_app.objects import get_category

        if self._canonical_mesh is None:
            self._canonical_mesh = get_category(self.skill.source_category).canonical().mesh
        return self._canonical_mesh

    def _learned_overlap(self, T_canon_hand: np.ndarray) -> np.ndarray:
        """(N,) how deep the open hand of each learned grasp overlaps the canonical object (m)."""
        from vil_app.grasping.collision import HandCollisionChecker

        if self._canonical_checker is None:
            self._canonical_checker = HandCollisionChecker(self._canonical_source(), self.hand)
        return self._canonical_checker.penetration(T_canon_hand)

    def _feasible(self, mesh: Any, T_world_hand: np.ndarray, table: Any, allowance: np.ndarray | float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Grasps checked against the reconstructed source and the table: each is backed off
        along its approach axis until the open hand is free of the reconstruction (but for
        ``allowance``, m, per grasp; at most ``max_backoff``); feasible = free (the same way) on
        the straight approach from the pre-grasp pose, at least ``min_closing_points``
        reconstruction points between the fingers, and every hand sphere ``table_clearance``
        above the table at the grasp and the pre-grasp pose (the skill's grasps were tried on a
        floating object, and one under the object's base drives the fingers into the table).
        Infeasible grasps are tried last."""
        from vil_app.grasping.collision import HandCollisionChecker, plane_clearance
        from vil_app.grasping.discriminate import back_off

        cfg = self.cfg
        checker = HandCollisionChecker(mesh, self.hand)
        T = back_off(T_world_hand, checker, 0.001, cfg.max_backoff, allowance)
        ok = ~checker.approach_collides(T, cfg.approach.pregrasp_offset, allowance=allowance)
        ok &= checker.closing_counts(T) >= cfg.min_closing_points
        h = plane_clearance(T, checker.centres, checker.radii, table.normal, table.offset, cfg.approach.pregrasp_offset)
        return T, ok & (h > cfg.table_clearance)

    def _turned_grasps(self, sim: Any, tg: Any, src_cloud: np.ndarray, index: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """The transferred grasps, and their turns about the source's axis where the source is
        symmetric (``grasp_yaws_deg``), at most ``grasp_yaw_tries`` per grasp, best reach first;
        the index of the transferred grasp each comes from and the world turn applied to it;
        whether the source is symmetric under every turn (a body of revolution).

        A turned grasp is the demonstrated grasp on the source's frame turned about its axis (as
        valid a frame for a symmetric source); under that frame the demonstrated relation to the
        target gives the same hand goal as the unturned grasp: the hand ends where the
        demonstrator's did, relative to the target and to gravity (and a bottle does not pour
        hanging from a palm turned upside down)."""
        from vil_app.grasping.inference import symmetric_yaws, turn_about_axis

        cfg = self.cfg
        T0 = tg.T_world_hand
        yaws = symmetric_yaws(src_cloud, tg.T_world_canon, cfg.grasp_yaws_deg, seed=index)
        round_source = len(yaws) == len(cfg.grasp_yaws_deg) > 0
        if not yaws or cfg.grasp_yaw_tries <= 1:
            return T0, np.arange(len(T0)), np.broadcast_to(np.eye(4), T0.shape).copy(), round_source
        U = np.stack([turn_about_axis(tg.T_world_canon, y) for y in [0.0] + yaws])  # (Y, 4, 4)
        turned = np.einsum("yij,njk->nyik", U, T0)  # (N, Y, 4, 4)
        shoulder = sim.link_pose(f"{self.side}_shoulder_1")[:3, 3]
        d = turned[..., :3, 3] - shoulder
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        # a turn whose approach comes from above also keeps the hand off the table (for a source
        # lying on its side the turns sweep the approach through the table)
        reach = np.einsum("nyi,nyi->ny", turned[..., :3, 2], d) - cfg.grasp_turn_from_above * turned[..., 2, 2]
        keep = np.argsort(-reach, axis=1, kind="stable")[:, : cfg.grasp_yaw_tries]
        T = np.take_along_axis(turned, keep[..., None, None], axis=1).reshape(-1, 4, 4)
        return T, np.repeat(np.arange(len(T0)), keep.shape[1]), U[keep.reshape(-1)], round_source

    def _arm_checker(self, sim: Any, obstacles: np.ndarray, table: Any) -> Any:
        """The arm's links behind the hand against ``obstacles`` (world points) and the table."""
        from vil_app.motion.arm_collision import ArmPathChecker, ArmSpheres

        if self._arm_spheres is None:
            self._arm_spheres = ArmSpheres(sim.arm(self.side), str(sim.robot.urdf_path), self.cfg.arm_check)
        return ArmPathChecker(self._arm_spheres, sim.link_pose("platform"), obstacles,
                              lambda pts: table.height_over_table(pts, 0.0))

    def _score(self, latent: Any, cloud: np.ndarray, T_world_hand: np.ndarray) -> np.ndarray:
        """Evaluator success probabilities on the source's ``cloud`` (encoded as ``latent``;
        NaN without an evaluator)."""
        if self.evaluator is None:
            return np.full(len(T_world_hand), np.nan)
        return np.asarray(self.evaluator.predict(self.source_field, latent, T_world_hand, cloud), dtype=np.float64)

    def _refine(self, latent: Any, cloud: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, float]:
        """Gradient ascent on the evaluator from ``T`` (paper: when p < xi, lr 1e-3)."""
        assert self.evaluator is not None
        r = self.evaluator.refine(T, self.source_field, latent, cloud, lr=self.cfg.refine_lr, xi=self.cfg.xi,
                                  max_iters=self.cfg.refine_steps)
        return r.T, r.p_final

    # ------------------------------------------------------------------ one trial
    def run_trial(self, index: int) -> TrialReport:
        """Trial ``index`` of the seed: a scene, the robot's view of it, grasp, transport, release."""
        from vil_app.threads import torch_threads

        with torch_threads(self.cfg.threads):
            return self._run_trial(index)

    def _run_trial(self, index: int) -> TrialReport:
        """The stages in order; each returns what the next needs, a failed one ends the trial
        with its reason. The random stream is drawn in a fixed order (same seed, same trial)."""
        from vil_app.pipeline.grasp_planning import GraspPlanner
        from vil_app.pipeline.trial_scene import trial_instances

        cfg, skill = self.cfg, self.skill
        rng = np.random.default_rng([cfg.seed, index])
        lap = _Laps()
        if self.demo_scene is not None:
            src, tgt = self.demo_scene.source, self.demo_scene.target
        else:
            src, tgt = trial_instances(skill.source_category, skill.target_category, cfg.split,
                                       1000 * cfg.seed + index, self.objects)
        report = TrialReport(index, src.name, tgt.name, timings=lap.timings)
        report.metrics["evaluator"] = self.evaluator_note
        sim = self._load_scene(src, tgt, rng, report)
        if report.reason:
            return self._finish(report, sim)
        lap("scene")
        missed: list[np.ndarray] = []  # grasps (source frame) the robot saw miss, for the next attempt
        for attempt in range(1, cfg.grasp_attempts + 1):
            report.metrics["grasp_attempts"] = attempt
            try:
                seen = self._perceive(sim, rng)
            except VilError as e:
                return self._fail(report, sim, "segmentation_failed", e)
            lap("perception")
            try:
                done = self._complete(seen, index, report)
            except VilError as e:  # a field that finds nothing in the view: this trial fails, the run goes on
                return self._fail(report, sim, "reconstruction_failed", e)
            lap("reconstruction")
            tcfg = self._transfer_config(rng)
            cands = self._grasp_candidates(sim, seen, done, tcfg, rng, index, report, lap)
            cands = _after_missed(cands, missed, cfg.missed_grasp_distance)
            goals = self._goal_options(seen, done, cands, tcfg, index)
            lap("placement")
            canon = self._canonical_source() if cfg.grasp_check.mass == "category_fill" else None
            planner = GraspPlanner(cfg, skill, sim, self.hand, self.T_palm_hand,
                                   lambda points, table=seen.table: self._arm_checker(sim, points, table), self.rec,
                                   index, report,
                                   canonical_source=canon)
            plan = planner.plan(seen, done, cands, goals)
            lap("motion_planning")
            if plan is None:
                report.reason = "unreachable"
                return self._finish(report, sim)
            try:
                q_start = sim.chain_q(self.side)
                done_motion = self._execute_plan(sim, rng, plan, done, cands, seen, report,
                                                 last_attempt=attempt == cfg.grasp_attempts)
            except VilError as e:
                return self._fail(report, sim, "unreachable", e)
            lap("execution")
            if done_motion == "missed":
                missed.append(invert_T(cands.T_world_canon) @ plan.T_grasp)
                self._back_off(sim, plan, q_start, report)
                lap("back_off")
                continue
            if done_motion is None:
                return self._finish(report, sim)
            self._evaluate(sim, src, tgt, plan, done_motion, report)
            lap("checks")
            return self._finish(report, sim)
        raise AssertionError("the last attempt returns")  # pragma: no cover

    def _fail(self, report: TrialReport, sim: Any, reason: str, error: Exception) -> TrialReport:
        report.reason = reason
        report.metrics["error"] = str(error)
        return self._finish(report, sim)

    def _load_scene(self, src: Any, tgt: Any, rng: np.random.Generator, report: TrialReport) -> Any:
        """The robot at the table with the two objects placed, settled, the head turned to the
        table. A source dropped in a random orientation must come to rest on the table (at most
        ``scene_attempts`` drops); otherwise ``report.reason`` is set."""
        from vil_app.pipeline.trial_scene import make_trial_scene
        from vil_app.sim.robot_sim import RobotSceneConfig, RobotSim

        cfg = self.cfg
        for attempt in range(1, cfg.scene_attempts + 1):
            scene = self.demo_scene if self.demo_scene is not None else make_trial_scene(src, tgt, cfg.pose, rng)
            sim = RobotSim(RobotSceneConfig(seed=int(rng.integers(1 << 31)), keyframe=cfg.keyframe))
            sim.add_object(src, scene.T_world_source, "source")
            sim.add_object(tgt, scene.T_world_target, "target")
            if not scene.settle_with_physics:
                sim.settle(0.3)
                break
            # dropped in a random orientation: wait until it lies still; one that rolls on for
            # 5 s or off the table makes no scene for the robot, and it is dropped again
            settled = sim.settle_until_rest(1.0, 5.0)
            on_table = sim.object_pose("source")[2, 3] > sim.table_top - 0.02
            report.metrics["settled"] = bool(settled and on_table)
            if report.metrics["settled"]:
                break
        report.metrics["scene_attempts"] = attempt
        if not report.metrics.get("settled", True):  # no drop came to rest on the table: no scene to act in
            report.reason = "source_not_at_rest"
            return sim
        if self.rec is not None:
            sim.step_callbacks.append(_EpisodeLogger(self.rec, sim, cfg.record_every_steps, self.t_offset, self.side))
        _look_at_table(sim)
        return sim

    def _perceive(self, sim: Any, rng: np.random.Generator) -> Seen:
        """The head camera's view segmented, the clouds given their roles."""
        obs, _, T_wc = self._observe(sim, rng)
        source, target = self._assign_roles(obs.clouds)
        return Seen(obs.table, T_wc, source, target)

    def _complete(self, seen: Seen, index: int, report: TrialReport) -> Completed:
        """The source reconstructed by MIMO, the target completed (MIMO or the fitted canonical
        shape, ``target_completion``), each sampled to ``completion_points``."""
        cfg = self.cfg
        mesh = self.source_field.reconstruct(seen.source, cfg.reconstruction)
        cloud = np.asarray(trimesh.sample.sample_surface(mesh, cfg.completion_points, seed=index)[0])
        target = complete_target(self.target_field, self.skill.placement.target_cloud, seen.target,
                                 seen.table.normal, seen.table.offset, cfg.completion_points, index + 1,
                                 cfg.target_completion, cfg.reconstruction)
        report.metrics["target_completion"] = target.method
        if self.rec is not None:
            from vil_app.viz.core import log_points

            log_points(self.rec, "execute/world/observed/source", seen.source, (230, 120, 60), static=False)
            log_points(self.rec, "execute/world/observed/target", seen.target, (60, 140, 230), static=False)
            log_points(self.rec, "mimo/reconstruction/source", cloud, (230, 160, 120))
            log_points(self.rec, "mimo/reconstruction/target", target.points, (120, 170, 230))
        return Completed(mesh, cloud, target)

    def _transfer_config(self, rng: np.random.Generator) -> Any:
        return transfer_config(self.cfg, int(rng.integers(1 << 31)))

    def _grasp_candidates(self, sim: Any, seen: Seen, done: Completed, tcfg: Any, rng: np.random.Generator,
                          index: int, report: TrialReport, lap: _Laps) -> Candidates:
        """Grasps sampled from the skill, transferred to the source (and turned about a round
        source's axis), checked for feasibility against the reconstruction and the table,
        scored by the evaluator and refined where p < xi, and ordered: feasible first, then by
        the evaluator's p (without an evaluator: by descriptor loss)."""
        from vil_app.grasping.inference import transfer_grasps
        from vil_app.mimo.transfer import ViewEvidence

        cfg, skill = self.cfg, self.skill
        G = skill.candidate_grasps(cfg.grasp_samples, cfg.skill_grasps, rng)
        view = ViewEvidence(seen.source, seen.T_wc[:3, 3], seen.table_plane)
        tg = transfer_grasps(self.source_field, skill.canonical_cloud, G, skill.hand_query_points, done.source, tcfg,
                             view)
        lap("grasp_transfer")
        T_cands, base, turned_by, round_source = self._turned_grasps(sim, tg, done.source, index)
        losses = tg.losses[base]
        report.metrics["grasp_candidates"] = len(T_cands)
        allowance = self._learned_overlap(G)[base] if cfg.learned_overlap else 0.0
        T_cands, feasible = self._feasible(done.source_mesh, T_cands, seen.table, allowance)
        report.metrics["feasible_grasps"] = int(feasible.sum())
        if self.rec is not None:
            from vil_app.viz.rgbd import log_axes

            log_axes(self.rec, "grasping/source_frame", tg.T_world_canon, 0.1)
            self.rec.log("grasping/feasible", _rr().Points3D(T_cands[feasible, :3, 3], colors=[[60, 200, 90]], radii=0.004))
            self.rec.log("grasping/infeasible", _rr().Points3D(T_cands[~feasible, :3, 3], colors=[[220, 60, 60]],
                                                               radii=0.004))
        lap("feasibility")
        lat_src = self.source_field.encode(done.source)
        p = self._score(lat_src, done.source, T_cands)
        if self.evaluator is not None:
            report.metrics["p_before_refine"] = float(np.max(p))
            T_cands = T_cands.copy()
            for k in np.argsort(-p)[: cfg.refine_top]:
                if p[k] < cfg.xi:
                    T_cands[k], p[k] = self._refine(lat_src, done.source, T_cands[k])
            order = np.lexsort((-p, ~feasible))
        else:
            order = np.lexsort((losses, ~feasible))
        lap("evaluation")
        if self.rec is not None:
            from vil_app.viz.rgbd import log_frames

            log_frames(self.rec, "grasping/candidates", T_cands)
        return Candidates(tg.T_world_canon, T_cands, turned_by, round_source, losses, feasible, p, order)

    def _goal_options(self, seen: Seen, done: Completed, cands: Candidates, tcfg: Any, index: int) -> GoalOptions:
        """The source's goal by relational transfer to the target, and its variants: turns about
        the target's axis where the target is symmetric under them (a bowl: any yaw; a box:
        180 deg), about a round source's axis where it stands near upright at the goal, and
        (pouring) raised."""
        from vil_app.grasping.inference import (
            plan_placement,
            symmetric_yaws,
            transfer_object_frame,
            turn_about_axis,
        )
        from vil_app.mimo.transfer import ViewEvidence
        from vil_app.pipeline.grasp_planning import GoalOptions

        cfg, skill, tgt = self.cfg, self.skill, done.target
        if tgt.T_world_canon is None:
            T_world_tgt = transfer_object_frame(self.target_field, skill.placement.target_cloud, tgt.points, tcfg,
                                                ViewEvidence(seen.target, seen.T_wc[:3, 3], seen.table_plane,
                                                             upright=True)).T
        else:
            T_world_tgt = tgt.T_world_canon
        if self.rec is not None:
            from vil_app.viz.rgbd import log_axes

            # the target's frame, and whether MIMO or the fitted canonical shape completed it
            log_axes(self.rec, "grasping/target_frame", T_world_tgt, 0.1)
            self.rec.log("grasping/target_completion", _rr().TextLog(
                f"target completed by {tgt.method} (seen points {tgt.unexplained_m * 100:.1f} cm "
                "from the MIMO surface on average)" if np.isfinite(tgt.unexplained_m)
                else f"target completed by {tgt.method} (MIMO found no surface)"))
        plan = plan_placement(self.source_field, self.target_field, skill.placement, done.source, tgt.points,
                              cands.T_world_canon, T_world_tgt, tcfg)
        yaws = [0.0] + symmetric_yaws(tgt.points, T_world_tgt, cfg.goal_yaws_deg, seed=index)
        turns = [(yaw, turn_about_axis(T_world_tgt, yaw) @ plan.T_move) for yaw in yaws]
        src_yaws = [0.0]
        if cands.round_source:
            axis_at_goal = plan.T_move[:3, :3] @ cands.T_world_canon[:3, 2]
            if abs(axis_at_goal[2]) >= np.cos(np.radians(cfg.goal_source_max_tilt_deg)):
                src_yaws += list(cfg.goal_source_yaws_deg)
        raises = cfg.pour_raises_m if skill.kind == "pour" else (0.0,)
        options = [(yaw, a, turn_about_axis(M @ cands.T_world_canon, a) @ M, dz)
                   for yaw, M in turns for a in src_yaws for dz in raises]
        return GoalOptions(T_world_tgt, options, [raises.index(o[3]) for o in options])

    def _execute_plan(self, sim: Any, rng: np.random.Generator, plan: TrialPlan, done: Completed,
                      cands: Candidates, seen: Seen, report: TrialReport,
                      last_attempt: bool = True) -> Executed | Literal["missed"] | None:
        """Approach, close, lift (the grasp check: lifted and not slipping), transport with the
        held source located in the hand and the goal corrected, down to the goal. None (with
        ``report.reason``) where the grasp failed; ``"missed"`` where, before its last attempt,
        the robot saw the source still standing where it was after the lift
        (:meth:`_left_behind`); a VilError where the arm could not follow."""
        from vil_app.pipeline.grasp_planning import line_poses

        cfg, side = self.cfg, self.side
        T_grasp = plan.T_grasp
        approach = plan.path.transit + line_poses(plan.path.T_entry, plan.path.T_pre, cfg.straight_line_steps)
        if self.rec is not None:
            from vil_app.viz.rgbd import log_axes

            log_axes(self.rec, "grasping/chosen", T_grasp, 0.08)
            self.rec.log("execute/world/planned", _rr().LineStrips3D(
                [np.array([T[:3, 3] for T in approach + [T_grasp] + plan.transport])], colors=[[255, 220, 0]],
                radii=0.003))
        T_obj_start = sim.object_pose("source")
        sim.set_hand(side, 0.0, 0.35, 0.3)
        sim.track_arm(side, plan.q_approach, [cfg.approach_seconds / len(approach)] * len(approach))
        report.metrics["pushed_before_pregrasp_m"] = float(np.linalg.norm(sim.object_pose("source")[:3, 3] - T_obj_start[:3, 3]))
        # pre-grasp -> grasp and the lift as straight lines: joint-space interpolation between
        # two IK solutions 10 cm apart swings the open hand sideways into the object
        n = cfg.straight_line_steps
        sim.track_arm(side, plan.q_close, [1.0 / n] * n)
        pushed = float(np.linalg.norm(sim.object_pose("source")[:3, 3] - T_obj_start[:3, 3]))
        report.metrics["pushed_at_approach_m"] = pushed
        T_hand_err = invert_T(sim.link_pose(f"{side}_palm")) @ T_grasp
        report.metrics["hand_tracking_error_m"] = float(np.linalg.norm(T_hand_err[:3, 3]))
        if pushed > cfg.approach_push_tolerance:
            report.reason = "collision_at_approach"
            return None
        squeeze = cfg.grasp_check.trial.squeeze  # as the grasp check closed on the reconstruction
        report.metrics["squeeze"] = squeeze
        if self.rec is not None:
            self.rec.log("execute/close", _rr().TextLog(
                f"closing to squeeze {squeeze:.2f} ({self.skill.kind} skill); evaluator {self.evaluator_note}"))
        sim.set_hand(side, squeeze, squeeze, 0.6)
        z0 = sim.object_pose("source")[2, 3]
        T_palm0 = sim.link_pose(f"{side}_palm")
        T_rel0 = invert_T(T_palm0) @ sim.object_pose("source")
        sim.track_arm(side, plan.q_lift, [cfg.lift_seconds / n] * n)
        lifted = sim.object_pose("source")[2, 3] - z0
        T_palm1 = sim.link_pose(f"{side}_palm")
        drift = invert_T(T_rel0) @ invert_T(T_palm1) @ sim.object_pose("source")
        report.metrics["lift_m"] = float(lifted)
        report.metrics["grasp_drift_m"] = float(np.linalg.norm(drift[:3, 3]))
        held = bool(lifted > cfg.lift_check_height and np.linalg.norm(drift[:3, 3]) < cfg.max_grasp_drift_m)
        failure = "grasp_failed" if lifted <= cfg.lift_check_height else "slipped_in_hand"
        if report.metrics["grasp_attempts"] == 1:
            report.metrics["first_attempt_grasp_success"] = held
        # the robot's own check (its camera), blind to the evaluation's verdict above
        if not last_attempt and self._left_behind(sim, seen, done, report):
            report.metrics[f"attempt_{report.metrics['grasp_attempts']}"] = "missed" + ("" if held else f" ({failure})")
            if not held:
                report.metrics.setdefault("first_failure", failure)
            return "missed"
        report.grasp_success = held
        if not report.grasp_success:
            report.reason = failure
            return None
        T_goal = plan.T_goal
        # the source's own axis, about which the located turn is dropped (point None: through its centroid)
        canon = cands.T_world_canon
        axis = None
        if cands.round_source:
            axis = (None, canon[:3, 2])
        elif cfg.drop_in_hand_twist:
            axis = (canon[:3, 3], canon[:3, 2])
        T_held = T_grasp  # the grasp pose that says how the source sits in the hand
        if cfg.locate_in_hand and cfg.locate_after_lift and cands.round_source:
            T_goal, T_held = self._correct_goal(sim, rng, T_goal, T_held, done.source, done.target.points,
                                                seen.table, report, axis, key="in_hand_lifted")
        T_from = sim.link_pose(f"{side}_palm")
        sim.track_arm(side, plan.q_transport, transport_durations(T_from, plan.transport, cfg))
        if cfg.locate_in_hand:
            T_goal, _ = self._correct_goal(sim, rng, T_goal, T_held, done.source, done.target.points, seen.table,
                                           report, axis)
        # down from above the goal: a straight line, a waypoint every 2 cm at least
        T_palm = sim.link_pose(f"{side}_palm")
        n_down = max(n, int(np.ceil(np.linalg.norm(T_goal[:3, 3] - T_palm[:3, 3]) / 0.02)))
        sim.execute_hand_poses(side, line_poses(T_palm, T_goal, n_down), [cfg.final_seconds / n_down] * n_down)
        return Executed(T_goal, T_obj_start, T_rel0 @ drift)

    def _left_behind(self, sim: Any, seen: Seen, done: Completed, report: TrialReport) -> bool:
        """After the lift, one head-camera view as the head still looks (at the table, where it
        saw the source): the source's foot still seen on the table (:func:`source_left_behind`)
        means the grasp missed. The head is not turned and the simulation not stepped, and the
        view has its own noise stream, so that a trial where nothing was missed runs on as it
        would without the check. (Turning the head to the source's foot and waiting 0.4 s
        changed two of 24 such trials' outcomes, both to failures.) Where the hand hides the
        foot the check is blind: ``left_behind_in_view`` says how much of it was in view.
        (Rising 12 cm to look again there shook two handle-held mugs loose of 24 trials.)"""
        from vil_app.perception.single_view import foot_in_view, in_height_band, source_left_behind

        lb, k = self.cfg.left_behind, report.metrics["grasp_attempts"]
        foot = seen.source[in_height_band(seen.source, seen.table, lb.band_m)]
        noise = np.random.default_rng([self.cfg.seed, report.index, k, 17])
        exclude = np.vstack([seen.target, done.target.points])

        _, depth, K, T_wc, robot_meshes = self._head_view(sim, noise)
        stayed, share = source_left_behind(depth, K, T_wc, seen.source, seen.table, robot_meshes, exclude, lb)
        in_view = foot_in_view(depth, K, T_wc, foot) if len(foot) else 0.0
        report.metrics[f"left_behind_share_{k}"] = share
        report.metrics[f"left_behind_in_view_{k}"] = in_view
        if self.rec is not None:
            verdict = "still on the table: missed" if stayed else "not seen on the table"
            self.rec.log("execute/left_behind", _rr().TextLog(
                f"attempt {k}, after the lift: {share:.2f} of the source's foot seen on the table "
                f"({in_view:.2f} of it in view): {verdict}"))
        return stayed

    def _back_off(self, sim: Any, plan: TrialPlan, q_start: np.ndarray, report: TrialReport) -> None:
        """After a missed grasp: open the hand, rise, go back along the approach's transit to
        where the arm started, and look at the table again (as at the trial's start)."""
        from vil_app.pipeline.grasp_planning import line_poses

        cfg, side = self.cfg, self.side
        sim.set_hand(side, 0.0, 0.35, cfg.place.release_seconds)
        T_now = sim.link_pose(f"{side}_palm")
        n = cfg.straight_line_steps
        try:
            sim.execute_hand_poses(side, line_poses(T_now, make_T(t=[0.0, 0.0, cfg.back_off_height]) @ T_now, n),
                                   [cfg.lift_seconds / n] * n)
        except VilError:
            report.metrics["back_off"] = "rise_unreachable"
        back = np.vstack([plan.q_approach[: len(plan.path.transit)][::-1], q_start[None]])
        sim.track_arm(side, back, [cfg.approach_seconds / len(back)] * len(back))
        _look_at_table(sim)
        if self.rec is not None:
            self.rec.log("execute/left_behind", _rr().TextLog(
                f"attempt {report.metrics['grasp_attempts']} missed: backed off, looking and planning again"))

    def _evaluate(self, sim: Any, src: Any, tgt: Any, plan: TrialPlan, moved: Executed, report: TrialReport) -> None:
        """Evaluation (the true objects): the source still held, then poured into or placed in
        the target (a place sets the source down and lets go first)."""
        from vil_app.sim.rearrange import check_place, check_pour

        # (the centroid of a tall bottle held near its top is farther than holds()'s 12 cm from the palm)
        reach = 0.12 + float(np.max(src.mesh.extents))
        if not sim.holds(self.side, "source", max_distance=reach):  # lost on the way: the task checks would say why not
            report.reason = "dropped_in_transport"
            return
        if self.skill.kind == "pour":
            sim.settle(0.5)
            report.metrics.update(_pour_diagnostics(sim, self.side, src, plan.T_goal, moved.T_goal, plan.T_grasp,
                                                    moved.T_obj_start, moved.T_palm_obj_lifted))
            res = check_pour(src, tgt, sim.object_pose("source"), sim.object_pose("target"))
        else:
            traj = self._set_down(sim, moved.T_goal, report)
            res = check_place(src, tgt, sim.object_pose("source"), sim.object_pose("target"), np.array(traj))
        report.rearrange_success = bool(res.success)
        report.reason = "success" if res.success else res.reason
        report.metrics.update({k: float(v) for k, v in res.metrics.items()})

    def _set_down(self, sim: Any, T_goal: np.ndarray, report: TrialReport) -> list[np.ndarray]:
        """Place: lower the hand until the source touches something (a guarded move, as with a
        wrist force sensor; here the simulator's contacts; ``place.press`` further), open the hand,
        move it away (``place.retreat_along``) and let the source come to rest. Returns the source's
        poses over ``place.rest_seconds`` after ``place.settle_seconds``, as learn's
        rearrangement trials do. (Opened where the transport ended, a mug fell the last 3 cm into
        the container and was still moving when checked.)"""
        from vil_app.pipeline.grasp_planning import line_poses

        pc = self.cfg.place
        palm = f"{self.side}_palm"
        p_target = sim.object_pose("target")[:3, 3]
        d = sim.lower_until_support(self.side, "source", pc.max_descent, pc.press, pc.descent_step,
                                    pc.descent_step_seconds, pc.support_normal_z)
        if d.error is not None:
            report.metrics["descent"] = "unreachable"
        report.metrics["lowered_m"] = float(d.lowered)
        report.metrics["touched_at_m"] = None if d.touched_at is None else float(d.touched_at)
        if self.rec is not None:
            self.rec.log("execute/place", _rr().TextLog(
                f"set down: lowered {d.lowered * 100:.1f} cm, "
                + ("no support touched" if d.touched_at is None else f"touched at {d.touched_at * 100:.1f} cm")
                + ("" if d.error is None else f" (stopped: {d.error})")))
        sim.settle(pc.settle_before_release)
        sim.set_hand(self.side, 0.0, 0.0, pc.release_seconds)
        T_now = sim.link_pose(palm)
        try:
            n = self.cfg.straight_line_steps
            sim.execute_hand_poses(self.side, line_poses(T_now, retreat_pose(T_now, pc.retreat, pc.retreat_along), n),
                                   [pc.retreat_seconds / n] * n)
        except VilError:
            report.metrics["retreat"] = "unreachable"
        sim.settle(pc.settle_seconds)
        report.metrics["target_moved_m"] = float(np.linalg.norm(sim.object_pose("target")[:3, 3] - p_target))
        traj = []
        for _ in range(10):
            sim.settle(pc.rest_seconds / 10)
            traj.append(sim.object_pose("source"))
        return traj

    def _finish(self, report: TrialReport, sim: Any) -> TrialReport:
        if not report.grasp_success and "first_failure" in report.metrics:
            # a second attempt that got no grasp either (no plan, a push): the trial failed as its
            # first grasp did; what stopped the second is kept beside
            report.metrics["retry_reason"] = report.reason
            report.reason = report.metrics["first_failure"]
        self.t_offset += sim.time + 1.0
        if self.rec is not None:
            from vil_app.viz.core import log_scalar

            self.rec.log("execute/outcome", _rr().TextLog(
                f"trial {report.index}: grasp={'ok' if report.grasp_success else 'fail'} "
                f"task={'ok' if report.rearrange_success else 'fail'} ({report.reason})"))
            log_scalar(self.rec, "metrics/grasp_success", float(report.grasp_success))
            log_scalar(self.rec, "metrics/rearrange_success", float(report.rearrange_success))
        return report


def run_execute(skill_dir: Path, cfg: ExecuteConfig, out_dir: Path, objects: tuple[Path, ...] = (),
                progress: bool = True) -> ExecuteReport:
    """Run ``cfg.trials`` trials (from index ``cfg.first_trial``) of the skill in ``skill_dir``; writes ``report.json``,
    ``config.yaml`` and ``execute.rrd`` into ``out_dir``."""
    from vil_app.pipeline.skill import Skill, check_candidate_counts
    from vil_app.robots import get_robot
    from vil_app.threads import check_threads
    from vil_app.viz.blueprint import send_blueprint
    from vil_app.viz.core import close_recording, open_recording

    robot = get_robot(cfg.robot)  # an unknown robot is refused first, listing the known ones
    robot.keyframe(cfg.keyframe)  # so is an unknown start pose (VilError listing the known ones)
    check_threads(cfg.threads)
    check_candidate_counts(cfg.grasp_samples, cfg.skill_grasps)
    skill = Skill.load(skill_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out_dir / "config.yaml")
    rec = open_recording("vil-app execute", out_dir / "execute.rrd")
    send_blueprint(rec, "execute")
    trials: list[TrialReport] = []
    try:
        ex = Executor(skill, cfg, rec, objects, skill_dir=Path(skill_dir))
        from rich.progress import Progress

        with Progress(disable=not progress) as bar:
            task = bar.add_task(f"executing {skill.task}", total=cfg.trials)
            for i in range(cfg.first_trial, cfg.first_trial + cfg.trials):
                trials.append(ex.run_trial(i))
                bar.advance(task)
    finally:
        close_recording(rec)
    from vil_app.config import to_dict

    report = ExecuteReport(str(skill_dir), skill.task, to_dict(cfg), trials)
    atomic_write_text(out_dir / "report.json", json.dumps(report.to_json(), indent=2, default=float))
    return report
