"""Configuration of ``vil-app execute`` (``ExecuteConfig``, YAML overrides with ``--set``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from vil_app.config import require_positive
from vil_app.errors import VilError
from vil_app.grasping.inference import TransferConfig
from vil_app.mimo.field import MiseConfig
from vil_app.mimo.transfer import RegistrationConfig
from vil_app.motion.approach import ApproachConfig
from vil_app.motion.arm_collision import ArmCheckConfig
from vil_app.perception.single_view import HeldObjectConfig, LeftBehindConfig
from vil_app.pipeline.target_completion import TargetCompletionConfig
from vil_app.sim.grasp_trial import GraspCheckConfig


@dataclass(frozen=True)
class PlaceConfig:
    """How a placed source is set down (as in learn's rearrangement trials, sim.rearrange)."""

    max_descent: float = 0.03
    """m the hand may go below the goal looking for contact."""
    descent_step: float = 0.001
    descent_step_seconds: float = 0.02
    """The guarded descent's steps (5 cm/s): fine, so that it stops within 1 mm of the first
    contact (with 3 mm steps it pushed on for up to one more step)."""
    press: float = 0.0
    """m further down after the first contact. A mug held by its handle hangs from it as from a
    hinge: pushed down on its foot (1 cm, the value until 2026-12-25) it turned in the hand and
    toppled when the hand let go. Stopping at the first contact in 1 mm steps, over 50 trials
    each of seeds 0 and 1: place_mug 0.70 -> 0.76 and 0.54 -> 0.66 (set down on its side 8 -> 5
    and 12 -> 5 times; no trial lost), place_bottle 0.86 -> 0.84 and 0.74 -> 0.76 (80 of 100
    placed either way)."""
    support_normal_z: float = 0.7
    """Only a contact whose normal is this near vertical stops the descent: a wall is not what the
    source stands on (in two place trials the source touched something at the goal itself, was
    pressed on, and ended on its side)."""
    settle_before_release: float = 0.3
    release_seconds: float = 0.5
    retreat: float = 0.08
    """m the open hand moves away after opening."""
    retreat_along: Literal["approach", "up"] = "up"
    """Straight up, or back along the hand's approach axis. Backing out along an oblique approach
    dragged the source over with the opening fingers: of 8 place trials (place_mug 1, 3, 4, 6 and
    place_bottle 0, 3, 6, 7 of seed 0) 5 succeeded backing out and 7 going up."""
    retreat_seconds: float = 0.6
    settle_seconds: float = 1.0
    """s after the retreat before the rest check (the retreat can nudge the source and the target)."""
    rest_seconds: float = 1.0
    """The source's motion over this time decides whether it rests."""

    def __post_init__(self) -> None:
        # a zero step would never finish the descent; a negative one would climb
        require_positive(self, "max_descent", "descent_step", "descent_step_seconds")
        if not self.press >= 0:
            raise VilError(f"config PlaceConfig.press must be >= 0, got {self.press!r}")


@dataclass(frozen=True)
class ExecuteConfig:
    """Options of ``vil-app execute`` (defaults are the benchmark protocol's)."""

    robot: str = "armar-de-sim"
    trials: int = 3
    first_trial: int = 0
    """Index of the first trial: trial i of a seed is the same whichever trials run before it, so
    ``first_trial=4, trials=1`` replays trial 4 of a benchmark alone, and ``first_trial=6`` goes
    on where a run of 6 trials stopped."""
    seed: int = 0
    pose: Literal["upright", "arbitrary"] = "upright"
    split: Literal["test", "ood"] = "test"
    scene: Literal["random", "demo"] = "random"
    mimo_variant: str = ""
    """MIMO variant to use ("" = the skill's)."""
    scene_attempts: int = 3
    """Arbitrary poses: drops of the source until it comes to rest on the table."""
    grasp_samples: int = 24
    """Grasps drawn from the skill's GMM per trial (where the source is symmetric, each with its
    ``grasp_yaw_tries`` turns)."""
    skill_grasps: int = 24
    """The skill's own grasps (those the GMM was fitted to, which held in learn's trials) that
    join the GMM draws as candidates, at most this many."""
    use_evaluator: bool = True
    evaluator_min_auc: float = 0.8
    """The evaluator ranks and refines the grasps of a source category only where its held-out
    AUC on that category (its training metrics, ``holdout_auc_<category>``) is at least this;
    elsewhere the grasps keep the skill's order, as without ``use_evaluator`` (0 = everywhere).
    The shipped evaluator ranks mugs poorly (held-out AUC 0.73; bottles 0.85, bowls 0.82,
    containers 0.91): in the 50-trial bench of seed 0 the mug skills did better without it
    (place_mug G / R 0.94 / 0.70 against 0.88 / 0.64, pour_mug 0.86 / 0.60 against 0.84 / 0.58)."""
    xi: float = 0.9
    """Refine a grasp when the evaluator's success probability is below this."""
    refine_lr: float = 1e-3
    refine_steps: int = 30
    refine_top: int = 6
    """Refine at most this many of the best-scored grasps (each until p >= xi or refine_steps)."""
    camera_noise: bool = True
    max_backoff: float = 0.03
    """Grasps are backed off along their approach axis until free of the reconstruction (m, at most)."""
    learned_overlap: bool = True
    """Back off (and judge the approach free) only beyond the overlap the learned grasp's open
    hand had with the canonical object: the grasps that held in learn's trials overlap the
    canonical mug by 3-12 mm (the thumb's boxes), and backing them off until free moved the
    hand 2-3 cm above a mug's rim, where it closed on nothing."""
    min_closing_points: int = 40
    """Reconstruction points (of 4000) between the fingers for a grasp to count as feasible."""
    table_clearance: float = 0.01
    """Least height (m) of the open hand above the table at the grasp and pre-grasp poses."""
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    """The approach path: pre-grasp offset, hover / stand-off entries, clearances (motion.approach)."""
    arm_check: ArmCheckConfig = field(default_factory=ArmCheckConfig)
    """The links behind the hand checked along the planned joint trajectories (motion.arm_collision)."""
    lift_height: float = 0.08
    """After closing, the hand lifts the source straight up this far (m) before the task motion,
    so that the grasp check does not depend on the shape of the demonstrated motion."""
    lift_seconds: float = 0.8
    straight_line_steps: int = 5
    """Cartesian waypoints of the final approach (pre-grasp -> grasp) and of the lift."""
    keyframe: str = "ready"
    """The robot's configuration at the start of a trial (hands raised, clear of the objects)."""
    reach_check_restarts: int = 15
    """IK restarts of the first check of a grasp pose (a full IK gives up after 40: on a trial
    where 16 grasps were out of reach, planning took 81 s)."""
    approach_options: int = 6
    """Free approach paths tried per grasp (in the planner's order) until IK follows one."""
    max_joint_step: float = 1.0
    """A grasp whose approach or transport needs a larger joint step (rad) between two waypoints
    (an arm reconfiguration, swinging it through the scene) is passed over."""
    max_goal_attempts: int = 200
    """Placement goals (turns x raises of the goal, each an IK solve and maybe a whole transport)
    tried per trial at most; then the trial stops planning (``planning_budget_spent``). On a
    trial whose 144 candidates all had goals out of reach or blocked, 696 were tried in 131 s;
    no trial that succeeded needed more than 100."""
    approach_waypoints: int = 12
    """Poses of the movement primitive's approach to the hover pose (when that path is free)."""
    approach_seconds: float = 3.0
    approach_push_tolerance: float = 0.01
    """The source pushed farther than this (m) by the approach: the trial fails as collision_at_approach."""
    lift_check_height: float = 0.05
    """Grasp success: the source rose at least this much above its start and moves with the hand."""
    max_grasp_drift_m: float = 0.10
    """... and it shifted in the hand by less than this (m) during the lift: as far as the look
    above the goal corrects (``max_in_hand_shift``, ``locate_in_hand``). A mug closed on by its
    handle swings 5-9 cm as its weight comes on and then hangs in the hand; with 5 cm (the limit
    until 2026-12-24) 6 of 48 trials of seed 0 stopped there as ``slipped_in_hand``, lifted 8-15
    cm; carried on, 4 of them were corrected above the goal and succeeded, one was dropped on
    the way and one set down on its side. Each trial's shift is ``grasp_drift_m`` in the report,
    so G under the 5 cm rule can be recomputed."""
    grasp_attempts: int = 2
    """Grasps tried per trial at most. After each lift but the last attempt's the robot looks
    where the source stood (``left_behind``); seen still there, it opens the hand, backs off,
    looks at the table again and plans anew, grasps near the missed one last. The report keeps
    the first attempt's verdict (``first_attempt_grasp_success``, the paper's protocol: one
    attempt); 1 = no second attempt."""
    missed_grasp_distance: float = 0.03
    """Candidates within this (m, source frame; approach within 30 deg) of a missed grasp are tried last."""
    back_off_height: float = 0.08
    """After a missed grasp the open hand rises this far (m) before the arm goes back."""
    left_behind: LeftBehindConfig = field(default_factory=LeftBehindConfig)
    vmp_waypoints: int = 14
    check_height: float = 0.06
    """The transport ends at least this far (m) above the goal; from there a straight line to the goal."""
    transport_clearance: float = 0.02
    """Where the carried source is over the target, the transport holds its lowest point this far
    (m) above the target's highest (``motion.transport``), so that it enters only from above."""
    transport_margin: float = 0.04
    """The source is over the target where within this distance (m, plan view) of it."""
    locate_in_hand: bool = True
    """Above the goal, look at the held source and correct the goal for how it sits in the hand."""
    locate_after_lift: bool = True
    """Look at a held round source (a bottle) right after the lift too. The closing moved bottles
    2-8 cm in the hand, and above the goal the arm hid them from the head camera in 2 of 6
    pour_bottle trials. Measured 2026-12-18, 6 trials per task, seed 0: pour_bottle R 1/6 -> 3/6,
    place_bottle unchanged. Mugs are not looked at then: place_mug lost one of 6 (its located
    pose at the lift was off), pour_mug was unchanged."""
    look_seconds: float = 0.4
    drop_in_hand_twist: bool = False
    """Drop the look's turn of the source about its own axis (the canonical frame's z) for every
    source, as for round ones, where it is unobservable. For a mug only the handle shows that
    turn, and neither the opening's place nor uprightness depends on it, but where the handle
    goes does matter for a mug set into a box. Measured on the 50-trial runs of 2026-12-25
    (seed 0, commit bb24bf9 + this option on, against efed6f9): place_mug R 0.64 -> 0.66 (4
    mugs no longer set down on their sides, 3 more were: in trials 34 and 48 the mug had turned
    11-14 deg in the hand and the wide search located 68-72 deg, nearly all about its axis; in
    41 it had turned 17 deg, was located at 52, and set down upright only with that turn),
    pour_mug 0.58 -> 0.60 (one more, one fewer, and trial 36 from the segmentation fix of
    bb24bf9). Within a trial or two either way: off."""
    max_in_hand_shift: float = 0.10
    """A located shift larger than this (m), or a turn beyond ``max_in_hand_turn_deg``, is not
    trusted. (A bottle grasped for pouring moved 2-8 cm in the hand while it closed; with 6 cm, and
    a 5 cm search radius, an 8.1 cm shift the look had found was dropped and the bottle poured
    outside the bowl. With 10 cm and 8 cm: 6 trials each of the four tasks, seed 0, 2026-12-18, the
    same outcomes in pour_mug, place_mug and place_bottle, one more pour_bottle success.)"""
    max_in_hand_turn_deg: float = 75.0
    """A located turn beyond this (deg) is not trusted. A handle-held mug can hang tilted in the
    hand: in place_mug trials 14 and 17 of seed 0 (2026-12-24) it reached the goal tilted 61 and
    47 deg, the look found turns of 61 and 53 deg, the 45 deg limit discarded them, and the mug
    was set down on its side; with 75 both were corrected and placed upright."""
    held: HeldObjectConfig = field(default_factory=lambda: HeldObjectConfig(search_radius_m=0.08))
    """Locating the source in the hand (search radius about the prediction, ICP)."""
    final_seconds: float = 1.0
    goal_yaws_deg: tuple[float, ...] = (30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0)
    """Turns of the placement goal about the target's axis tried, in order, when the goal is
    unreachable (only those under which the target's reconstruction is symmetric)."""
    grasp_yaws_deg: tuple[float, ...] = (30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0)
    """Turns of each grasp about the source's axis added as candidates, where the source's
    reconstruction is symmetric under the turn (a bottle: any yaw; a mug: none). The registered
    frame's yaw of a symmetric source is arbitrary, and so is the side the demonstrated grasp
    lands on: without the turns, all grasps of one trial can sit out of the arm's reach."""
    goal_source_yaws_deg: tuple[float, ...] = (30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0)
    """Turns of a round source about its own axis at the goal tried, in order, after the
    unturned goal, where that axis is within ``goal_source_max_tilt_deg`` of vertical there:
    the source lands the same, and the hand turns about a vertical line, in the same relation
    to gravity. (In one place_bottle trial 125 of 146 candidates had no goal in reach.)"""
    goal_source_max_tilt_deg: float = 30.0
    grasp_yaw_tries: int = 3
    """Per grasp, at most this many of its turns are kept: those whose approach points most
    along the line from the shoulder to the grasp (a reach heuristic; IK decides)."""
    grasp_turn_from_above: float = 1.0
    """Weight of an approach from above (minus the approach axis' z) against the reach heuristic
    when choosing the turns."""
    transport_seconds: float = 4.0
    transport_timing: Literal["uniform", "by_length"] = "by_length"
    """How ``transport_seconds`` is shared out between the transport's waypoints: equally, or in
    proportion to each step's length (palm travel plus ``transport_turn_radius`` times its turn),
    i.e. at a steady speed. The primitive's waypoints are spaced unevenly (3 cm apart as the hand
    rises from the lift, 1-4 mm apart above the goal), so with equal times the hand rose fastest
    just after the grasp and crept over the goal. Over 48 trials (docs/benchmarks.md, session of
    2026-12-24) the outcomes were about the same: rearrangement 32 of 48 against 31."""
    transport_turn_radius: float = 0.1
    """m per rad: how a waypoint's turn counts against its travel in ``transport_timing``."""
    place: PlaceConfig = field(default_factory=PlaceConfig)
    pour_raises_m: tuple[float, ...] = (0.0, 0.04, 0.08)
    """Pouring, a goal blocked by the arm (the wrist in the target's rim) or out of reach is
    tried this much higher (m; the pour check allows the opening up to 20 cm above the rim)."""
    object_transfer_iters: int = 50
    object_transfer_starts: int = 10
    grasp_transfer_iters: int = 0
    """Per-grasp descriptor refinement after the object frame (0: grasps ride on the registered
    frame; the descriptors' azimuth errors of 30-110 deg on one-view reconstructions, measured in
    docs/method.md, make the refinement move good grasps off their part)."""
    placement_transfer_iters: int = 0
    """Descriptor refinement of the placement keypoint frames (0: the demonstrated relation of
    the two registered object frames)."""
    role_size_weight: float = 1.0
    """Weight of the size term when telling the source from the target (see ``_assign_roles``)."""
    grasp_check: GraspCheckConfig = field(default_factory=GraspCheckConfig)
    """Reachable candidates are first tried in simulation on the source's reconstruction (on a
    table); those that drop it are tried last."""
    pour_squeeze: float | None = 1.4
    """Where the skill pours, the hand squeezes to this at the grasp and in its check, instead
    of ``grasp_check.trial.squeeze`` (None: the same). A pour turns the source over and loads
    the grip along its axis, where a bottle slid 8-14 cm in the hand at 1.0. 50 trials of seed
    0 (87c1053, 1.4 for both kinds, against 614a53a at 1.0): pour_bottle R 0.84 -> 0.98,
    pour_mug 0.60 -> 0.64; but place_bottle 0.86 -> 0.76 and place_mug 0.70 -> 0.54 (set down
    on their side 9 and 15 times, were 5 and 8; relaxing to 1.0 before the set-down did not
    help), so places keep ``grasp_check.trial.squeeze``."""
    register_frames: bool = True
    """Refine the object-frame transfers by ICP onto the completed and observed clouds."""
    completion_points: int = 1500
    reconstruction: MiseConfig = field(default_factory=lambda: MiseConfig(threshold=0.5))
    """MISE settings of the source's reconstruction and the target's completion; the surface is
    at 0.5, not at each model's calibrated IoU-best threshold (``vil_app.mimo.calibrate``; mug
    0.40): measured on pour_mug and place_mug, seed 0, 6 trials each, the calibrated threshold gave
    G / R 0.50 / 0.50 and 0.83 / 0.33 against 0.83 / 0.67 and 0.83 / 0.67, grasp checks on the
    fuller mug holding grasps the true mug then dropped in transport. None: the calibrated one."""
    target_completion: TargetCompletionConfig = field(default_factory=TargetCompletionConfig)
    """How the target is completed: MIMO, or the canonical shape fitted where MIMO fails."""
    record_every_steps: int = 20
    """Log the robot and objects to the recording every this many physics steps."""
    threads: int = 1
    """Torch threads for a trial's reconstruction, transfer and scoring, pinned so that a seed
    gives the same trials on any core count (see vil_app.threads)."""

    def __post_init__(self) -> None:
        require_positive(self, "trials")
        require_positive(self, "grasp_attempts", "missed_grasp_distance", "back_off_height")
        if self.first_trial < 0:
            raise VilError(f"config ExecuteConfig.first_trial must be >= 0, got {self.first_trial!r}")
        if self.pour_squeeze is not None and not self.pour_squeeze >= 0:
            raise VilError(f"config ExecuteConfig.pour_squeeze must be >= 0 or null, got {self.pour_squeeze!r}")
        if not 0.0 <= self.evaluator_min_auc <= 1.0:
            raise VilError(f"config ExecuteConfig.evaluator_min_auc is an AUC, in [0, 1]; got {self.evaluator_min_auc!r}")


def transfer_config(cfg: ExecuteConfig, seed: int) -> TransferConfig:
    """How execution transfers the skill's grasps and placement onto observed objects (also
    what ``vil-app bench learn`` transfers its GMM samples with, so that it measures the grasps
    the robot would be given)."""
    return TransferConfig(object_starts=cfg.object_transfer_starts, object_iters=cfg.object_transfer_iters,
                          grasp_iters=cfg.grasp_transfer_iters, placement_iters=cfg.placement_transfer_iters,
                          seed=seed, registration=RegistrationConfig(enabled=cfg.register_frames))
