"""Configuration of ``vil-app learn`` (``LearnConfig`` and its sections; YAML overrides with
``--set``; the defaults file is ``configs/learn.yaml``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from vil_app.errors import VilError
from vil_app.grasping.antipodal import AntipodalConfig
from vil_app.grasping.discriminate import DiscriminateConfig
from vil_app.grasping.hand_model import DEFAULT_HAND
from vil_app.grasping.retarget import RetargetConfig
from vil_app.mimo.field import MiseConfig
from vil_app.perception.config import PerceptionConfig
from vil_app.pipeline.target_completion import TargetCompletionConfig
from vil_app.sim.grasp_trial import GraspTrialConfig
from vil_app.sim.rearrange import RearrangeTrialConfig


@dataclass(frozen=True)
class ReconstructionConfig:
    """MIMO shape completion of the demo clouds."""

    n_points: int = 1500  # points sampled on each reconstruction (P_r) and on the canonical objects
    mise: MiseConfig = field(default_factory=lambda: MiseConfig(threshold=0.5))
    """The demo's source and target are reconstructed as the robot's view is at execution (see
    ``ExecuteConfig.reconstruction``): at 0.5, not at each model's calibrated IoU-best threshold (``vil_app.mimo.calibrate``; mug
    0.40): measured on pour_mug and place_mug, seed 0, 6 trials each, the calibrated threshold gave
    G / R 0.50 / 0.50 and 0.83 / 0.33 against 0.83 / 0.67 and 0.83 / 0.67, grasp checks on the
    fuller mug holding grasps the true mug then dropped in transport. None: the calibrated one."""
    target: TargetCompletionConfig = field(default_factory=TargetCompletionConfig)
    """The target: MIMO, or its category's canonical shape fitted to the view where MIMO fails
    (``pipeline.target_completion``; the same rule as execute's)."""


@dataclass(frozen=True)
class PlacementConfig:
    """The demonstrated placement carried over to the canonical objects.

    ``frames`` (default): the canonical source and target frames are placed on the demo's
    objects (MIMO object-frame transfer refined by ICP, ``grasping.inference``), the source at
    t_g moved by the perceived source motion to t_T; the relation of the two frames is the goal.
    ``keypoint``: R-NDF relational transfer (a keypoint frame at the closest region at t_T,
    transferred by descriptors alone onto each canonical object; measured to lose the pouring
    tilt on one-view reconstructions, ``docs/method.md``)."""

    method: Literal["frames", "keypoint"] = "frames"

    n_queries: int = 150  # R-NDF uses 500; on 2 CPU cores each query costs (measured: ~0.8 s per
    # iteration for 10 starts x 300 queries on the shared machine)
    sigma: float = 0.025  # m, Gaussian query set around the keypoint
    n_starts: int = 8
    iters: int = 100


@dataclass(frozen=True)
class SimConfig:
    """Grasp trials of the fused set, rearrangement trials of the successful grasps."""

    grasp: GraspTrialConfig = field(default_factory=lambda: GraspTrialConfig(on_table=True))
    """On a table (as the robot meets the object): grasps replayed from 4 place_bottle trials on
    the robot held in the floating trial in 3 cases, on the robot in 1; the on-table trial
    agreed with the robot in all 4."""
    rearrange: RearrangeTrialConfig = field(default_factory=RearrangeTrialConfig)
    max_rearrange: int = 16  # rearrangement trials at most (direct transfers first, then by similarity)
    relevance: Literal["rearrangement", "grasp"] = "rearrangement"
    """Which trial decides task relevance: the task's rearrangement trial (the paper), or only the
    grasp trial (for tasks without a rearrangement check; the GMM then learns every successful
    grasp among the fused, demo-similar candidates)."""
    grasp_batch: int = 32  # fused grasps simulated per round of grasp trials
    min_grasp_successes: int = 12
    """Rounds of grasp trials go on until this many fused grasps held (or all were tried). The
    demonstrated part may not hold in the hand at all (place_bottle's demo holds the cap of a
    0.75 kg bottle): the 32 most demo-like of 800 candidates were all cap grasps, 1 held, and
    learn failed; later rounds reach the neck."""
    record_trials: int = 3  # trials re-run with a trace for the recording (successes first)
    table_clearance: float | None = 0.01
    """Least height (m) of the open hand above the upright canonical object's support plane at
    the grasp and pre-grasp poses; None: no table (grasps under the base are then learned too)."""


@dataclass(frozen=True)
class GmmConfig:
    k_min: int = 1
    k_max: int = 12
    """Most components BIC may choose. With 4, BIC still fell at 4 on pour_mug's 61 grasps, and
    the GMM's draws held 0.33 of the time on 5 test mugs (0.30 on the canonical mug); with 8 it
    chose 8 (0.61 / 0.80), with 12 it chose 9 (0.61 / 0.72)."""
    n_init: int = 3
    max_iter: int = 100
    min_points_per_component: int = 3
    """Fewest grasps per component for a k to be tried. Successful grasps come in a few tight
    clusters (e.g. handle and rim of a mug); requiring 7 per component (a full 6x6 covariance
    from its own data) left only k = 1 for 13 grasps, whose samples fell between the clusters
    and held 0 of 24 times on the canonical mug (the cluster grasps themselves: 10 of 13)."""
    min_std_position: float = 0.002  # m: variance floor of every component (with too few grasps to fill 6x6)
    min_std_rotation_deg: float = 2.0
    covariance: Literal["full", "diag"] = "diag"
    """``diag``: BIC charges 13 parameters per component instead of 28, and with 10-20 grasps it
    then keeps a mug's handle and rim clusters apart (full: 2 components, 21 % of 24 samples
    held on the canonical mug; diag: 3 components, 67 %)."""
    robust_copies: int = 8
    """Perturbed copies of each task-relevant grasp re-tried in the grasp trial; the ones that
    hold join the GMM's data. Simulated grasps are fragile, and a GMM fitted to isolated
    successes samples between them; the copies give it the spread that really holds."""
    robust_trans_std: float = 0.003
    robust_rot_std_deg: float = 3.0
    instance_trials: int = 0
    """Training instances of the source category (not the demo's object) on which every grasp
    bound for the GMM is tried again, turned as the task turns it (0: none). Only those that
    hold on ``instance_min_rate`` of them are fitted (``pipeline.instance_trials``). Off by
    default: with 4 (2026-12-24, seed 0) the GMM's draws held more often on test mugs
    (``bench learn``'s GMM quality, 60 draws: pour_mug 0.70 -> 0.77, place_mug 0.55 -> 0.67),
    but the robot did not do better: 12 trials each, pour_mug G / R 0.58 / 0.42 -> 0.75 / 0.67,
    place_mug (24 trials) 0.88 / 0.58 -> 0.71 / 0.46, pour_bottle 1.00 / 0.83 -> 1.00 / 0.58.
    It costs 0.2-0.5 s per grasp and instance (place_bottle: 130 grasps, 121 s)."""
    instance_min_rate: float = 0.75
    instance_min_kept: int = 6
    """Where fewer grasps reach ``instance_min_rate``, the GMM is fitted to this many best."""

    def __post_init__(self) -> None:
        if self.instance_trials < 0 or self.instance_min_kept < 1 or not 0.0 <= self.instance_min_rate <= 1.0:
            raise VilError("config GmmConfig: instance_trials must be >= 0, instance_min_kept >= 1 and "
                           f"instance_min_rate in [0, 1], got {self.instance_trials!r}, {self.instance_min_kept!r} "
                           f"and {self.instance_min_rate!r}")
    similarity_ratio: float | None = 1.6
    """Only task-relevant grasps whose pose-descriptor distance to the demo grasp is at most this
    many times the most demo-like one's enter the GMM (``discriminate.most_demo_like``; None: all).
    pour_mug, 800 candidates: the 12 grasps that poured were 6 on the handle (distances 4.8-8.5)
    and 6 on rim or body (8.2-8.8); 1.6 keeps the 4 nearest, all on the handle."""
    min_similar: int = 2  # the most demo-like task-relevant grasps kept whatever the ratio


@dataclass(frozen=True)
class LearnConfig:
    """``vil-app learn``: every setting of the pipeline (configs/learn.yaml overrides these)."""

    seed: int = 0
    workers: int = 2  # processes for the simulated trials
    threads: int = 1
    """Torch threads for perception, reconstruction and transfer, pinned so that a seed learns
    the same skill on any core count (see vil_app.threads)."""
    mimo_variant: str = "mimo4"
    mimo_weights_dir: str = ""
    """Folder of ``<category>_<variant>.pt`` MIMO weights; empty = the shipped vil_app/weights/mimo."""
    hand: str = DEFAULT_HAND
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    reconstruction: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    candidates: AntipodalConfig = field(default_factory=lambda: AntipodalConfig(n_candidates=800, max_approach_z=0.25,
                                                                               support_clearance=0.01))
    """The robot meets the object standing on a table: candidates approaching from below
    (``max_approach_z``) or whose open hand reaches under its base (``support_clearance``) are not
    sampled. 800: the demonstrated part needs enough candidates (a mug's handle had 4 of 200, 16 of
    800; the 8 most demo-like of the 800 were all on the handle)."""
    discriminate: DiscriminateConfig = field(default_factory=lambda: DiscriminateConfig(top_k=128))
    """(i) discrimination + (ii) direct transfer (vil_app.grasping.discriminate), per demo; the
    ``top_k`` most demo-like candidates are tried in rounds (``sim.grasp_batch``)."""
    sim: SimConfig = field(default_factory=SimConfig)
    gmm: GmmConfig = field(default_factory=GmmConfig)
    gmm_samples_logged: int = 50
    log_video: bool = True  # the demo video (rgb, depth, masks) in learn.rrd


def default_config_path() -> Path:
    from vil_app.paths import REPO_ROOT

    return REPO_ROOT / "configs" / "learn.yaml"
