"""``learn(demo_dirs, cfg, out_dir) -> LearnResult``: task-oriented grasp learning from one or a
few human demonstrations (paper, "MIMO-based Grasp Framework" (a)).

Stages, each cached under ``<out>/stages/<name>/`` (``run_stage``; its fingerprint is the config
section, the inputs, the upstream fingerprints and the MIMO weight files):

1. ``perception_<i>``: ``perceive`` on demo i -> Demonstration;
2. ``reconstruction_<i>``: MIMO reconstruction (MISE) of the source from its cloud at t_g and of
   the target from its cloud at t_T; P_r clouds sampled on them (the source at t_T is the t_g
   reconstruction moved by the registered source motion);
3. ``references_<i>``: the demo grasp retargeted to the robot hand (``retarget_grasp``) and its
   pose descriptor on P_r; the placement relation transferred to the canonical source/target
   objects (``relational_transfer``: keypoint at the closest region at t_T, Gaussian queries);
4. ``candidates``: task-agnostic antipodal candidates on the canonical source object;
5. ``fusion``: ``grasping.discriminate.discriminate_and_transfer`` per demo: (i) MIMO
   discrimination (L1 distance of each candidate's pose descriptor on P^c to the demo grasp's,
   the ``top_k`` most similar kept) and (ii) direct transfer of the demo grasp to P^c with
   perturbations, backed off out of collision; fused over demos;
6. ``grasp_trials``: SAPIEN grasp trials of the fused set (``run_grasp_trials``), a few recorded;
7. ``rearrange_trials``: the task (pour / place) with the successful grasps, canonical source
   into the canonical target at the demonstrated relation;
8. ``gmm``: Riemannian GMM on R^3 x S^3 over the successful, task-relevant grasps (BIC picks k).

The skill directory (``vil_app.pipeline.skill``) is then written atomically with ``learn.rrd``.
Few-shot: every per-demo stage runs per demo; the fused candidates of all demos are simulated
together; placement references are averaged after alignment; the primitive is fitted to all
demos (covariance over demos).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import trimesh
import yaml

from vil_app import __version__
from vil_app.config import to_dict
from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.grasping.antipodal import AntipodalConfig, GraspCandidates, sample_antipodal_grasps
from vil_app.grasping.collision import HandCollisionChecker
from vil_app.grasping.discriminate import DiscriminateConfig, discriminate_and_transfer, most_demo_like
from vil_app.grasping.discriminate import hand_query_points as discriminate_query_points
from vil_app.grasping.hand_model import DEFAULT_HAND, HandGeometry, load_hand
from vil_app.grasping.retarget import RetargetConfig, retarget_grasp
from vil_app.grasping.rgmm import RGMM
from vil_app.grasping.rgmm import fit as fit_rgmm
from vil_app.io import atomic_dir, atomic_save_npz, atomic_write_text
from vil_app.mimo.field import (
    MIMO_WEIGHTS_DIR,
    MimoField,
    MiseConfig,
    load_field_file,
    weights_path,
)
from vil_app.motion.vmp import VMP
from vil_app.perception.config import PerceptionConfig
from vil_app.perception.demonstration import Demonstration
from vil_app.pipeline.skill import SKILL_FORMAT_VERSION, PlacementReference, Skill
from vil_app.pipeline.stages import Stage, StageRecord, fingerprint, run_stage
from vil_app.pipeline.target_completion import TargetCompletionConfig, complete_target
from vil_app.sim.grasp_trial import (
    GraspTrialConfig,
    GraspTrialResult,
    SimTrace,
    run_grasp_trial,
    run_grasp_trials,
    trial_seed,
)
from vil_app.sim.rearrange import RearrangeTrialConfig, run_rearrange_trial
from vil_app.sim.scene import prepare_collision

STAGES_DIR = "stages"
RRD_NAME = "learn.rrd"


# =============================================================================================
# Configuration
# =============================================================================================
@dataclass(frozen=True)
class ReconstructionConfig:
    """MIMO shape completion of the demo clouds."""

    n_points: int = 1500  # points sampled on each reconstruction (P_r) and on the canonical objects
    mise: MiseConfig = field(default_factory=MiseConfig)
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


# =============================================================================================
# Stage results
# =============================================================================================
@dataclass(frozen=True, eq=False)
class Reconstruction:
    """World-frame meshes and P_r clouds of the demo's source (t_g, t_T) and target (t_T)."""

    source_mesh: trimesh.Trimesh
    target_mesh: trimesh.Trimesh
    source_points_tg: np.ndarray
    source_points_tT: np.ndarray
    target_points_tT: np.ndarray
    seconds: float = 0.0
    target_method: str = "mimo"
    """How the target was completed: 'mimo' or 'template' (``pipeline.target_completion``)."""
    T_world_canon_target: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    """The canonical target frame placed by the template fit (NaN: transferred with MIMO)."""

    def save(self, d: Path) -> None:
        self.source_mesh.export(d / "source_mesh.ply")
        self.target_mesh.export(d / "target_mesh.ply")
        atomic_save_npz(d / "points.npz", source_tg=self.source_points_tg, source_tT=self.source_points_tT,
                        target_tT=self.target_points_tT, seconds=np.float64(self.seconds),
                        target_method=np.array(self.target_method), T_world_canon_target=self.T_world_canon_target)

    @classmethod
    def load(cls, d: Path) -> Reconstruction:
        with np.load(d / "points.npz") as z:
            return cls(_load_mesh(d / "source_mesh.ply"), _load_mesh(d / "target_mesh.ply"),
                       np.array(z["source_tg"]), np.array(z["source_tT"]), np.array(z["target_tT"]),
                       float(z["seconds"]), str(z["target_method"]), np.array(z["T_world_canon_target"]))


@dataclass(frozen=True, eq=False)
class References:
    """Reference descriptors of one demo.

    ``T_world_robothand``: the retargeted demo grasp (world frame at t_g); ``grasp_descriptor``
    (Q, D) its pose descriptor on the source P_r; ``T_world_keypoint`` the keypoint frame at t_T;
    ``T_target_keypoint`` / ``T_source_keypoint`` the same frame transferred onto the canonical
    target / source (MIMO); ``T_target_source_goal`` = T_target_keypoint inv(T_source_keypoint);
    ``target_descriptors`` / ``source_descriptors`` (Q, D) of the keypoint queries on the demo;
    ``T_world_canon_source`` the canonical source's frame registered on the demo source at t_g
    (NaN with ``placement.method = keypoint``)."""

    T_world_humanpalm: np.ndarray
    T_world_robothand: np.ndarray
    backoff: float
    collision_free: bool
    grasp_descriptor: np.ndarray
    T_world_keypoint: np.ndarray
    T_target_keypoint: np.ndarray
    T_source_keypoint: np.ndarray
    T_target_source_goal: np.ndarray
    target_descriptors: np.ndarray
    source_descriptors: np.ndarray
    placement_losses: np.ndarray  # (2,) target, source transfer losses
    T_world_canon_source: np.ndarray

    def save(self, d: Path) -> None:
        atomic_save_npz(d / "references.npz", **{f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)})

    @classmethod
    def load(cls, d: Path) -> References:
        with np.load(d / "references.npz") as z:
            kw = {f.name: np.array(z[f.name]) for f in dataclasses.fields(cls)}
        kw["backoff"] = float(kw["backoff"])
        kw["collision_free"] = bool(kw["collision_free"])
        return cls(**kw)


@dataclass(frozen=True, eq=False)
class Fusion:
    """The fused candidate set of all demos on the canonical source: ``poses`` (N, 4, 4)
    ``T_canon_hand``, ``origin`` per pose ('discriminated' / 'transferred' / 'registered' / 'perturbed'),
    ``demo`` index, ``similarity`` (negative mean L1 descriptor distance to that demo's grasp,
    higher = more similar); ``candidate_distance`` (D, M): every candidate's distance to each
    demo grasp; ``query_points`` (Q, 3) the hand-frame queries X_h; ``transfer_losses`` (D,)."""

    poses: np.ndarray
    origin: np.ndarray
    demo: np.ndarray
    similarity: np.ndarray
    candidate_distance: np.ndarray
    query_points: np.ndarray
    transfer_losses: np.ndarray

    def save(self, d: Path) -> None:
        atomic_save_npz(d / "fusion.npz", poses=self.poses, origin=self.origin.astype("U16"), demo=self.demo,
                        similarity=self.similarity, candidate_distance=self.candidate_distance,
                        query_points=self.query_points, transfer_losses=self.transfer_losses)

    @classmethod
    def load(cls, d: Path) -> Fusion:
        with np.load(d / "fusion.npz") as z:
            return cls(np.array(z["poses"]), np.array(z["origin"]).astype(str), np.array(z["demo"]),
                       np.array(z["similarity"]), np.array(z["candidate_distance"]), np.array(z["query_points"]),
                       np.array(z["transfer_losses"]))


@dataclass(frozen=True, eq=False)
class TrialOutcomes:
    """``success`` (N,), ``reason`` (N,) per simulated pose; ``traces`` of the recorded trials
    (index -> SimTrace); ``tested`` (N,) whether the pose was simulated at all."""

    success: np.ndarray
    reason: np.ndarray
    tested: np.ndarray
    seconds: float
    traces: dict[int, SimTrace] = field(default_factory=dict)

    def save(self, d: Path) -> None:
        arrays: dict[str, np.ndarray] = {"success": self.success, "reason": self.reason.astype("U40"),
                                         "tested": self.tested, "seconds": np.float64(self.seconds),
                                         "trace_ids": np.array(sorted(self.traces), dtype=np.int64)}
        for i, tr in self.traces.items():
            arrays[f"t{i}_times"] = tr.times
            arrays[f"t{i}_palm"] = tr.T_world_palm
            arrays[f"t{i}_obj"] = tr.T_world_obj
        atomic_save_npz(d / "trials.npz", **arrays)

    @classmethod
    def load(cls, d: Path) -> TrialOutcomes:
        with np.load(d / "trials.npz") as z:
            traces = {int(i): SimTrace(np.array(z[f"t{i}_times"]), np.array(z[f"t{i}_palm"]), np.array(z[f"t{i}_obj"]),
                                       np.zeros((0, 14)), {}, ()) for i in z["trace_ids"]}
            return cls(np.array(z["success"]), np.array(z["reason"]).astype(str), np.array(z["tested"]),
                       float(z["seconds"]), traces)

    def counts(self) -> dict[str, int]:
        r = self.reason[self.tested]
        names, n = np.unique(r, return_counts=True)
        return {str(a): int(b) for a, b in zip(names, n)}


@dataclass(frozen=True, eq=False)
class GmmStage:
    gmm: RGMM
    poses: np.ndarray  # the fitted grasps
    indices: np.ndarray  # into the fused set

    def save(self, d: Path) -> None:
        self.gmm.save(d / "gmm.npz")
        atomic_save_npz(d / "fitted.npz", poses=self.poses, indices=self.indices)

    @classmethod
    def load(cls, d: Path) -> GmmStage:
        with np.load(d / "fitted.npz") as z:
            return cls(RGMM.load(d / "gmm.npz"), np.array(z["poses"]), np.array(z["indices"]))


@dataclass(frozen=True, eq=False)
class LearnResult:
    """What ``learn`` returns: the skill, where it was written, per-stage records."""

    skill: Skill
    skill_dir: Path
    rrd_path: Path
    records: list[StageRecord]
    seconds: float


def _load_mesh(p: Path) -> trimesh.Trimesh:
    m = trimesh.load(p, force="mesh", process=False)
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.faces), process=False)


def _save_candidates(c: GraspCandidates, d: Path) -> None:
    atomic_save_npz(d / "candidates.npz", poses=c.poses, scores=c.scores, contacts=c.contacts, widths=c.widths,
                    n_valid=np.int64(c.n_valid), n_tried=np.int64(c.n_tried), thumb_preshape=np.float64(c.thumb_preshape))


def _load_candidates(d: Path) -> GraspCandidates:
    with np.load(d / "candidates.npz") as z:
        return GraspCandidates(np.array(z["poses"]), np.array(z["scores"]), np.array(z["contacts"]),
                               np.array(z["widths"]), int(z["n_valid"]), int(z["n_tried"]), float(z["thumb_preshape"]))


# =============================================================================================
# Building blocks (pure functions of their inputs)
# =============================================================================================
def mimo_weight_file(cfg: LearnConfig, category: str) -> Path:
    base = Path(cfg.mimo_weights_dir) if cfg.mimo_weights_dir else MIMO_WEIGHTS_DIR
    return base / weights_path(category, cfg.mimo_variant).name


def check_mimo_weights(cfg: LearnConfig, categories: Sequence[str]) -> dict[str, Path]:
    """The weight file of each category, or a VilError naming the categories without one."""
    files = {c: mimo_weight_file(cfg, c) for c in dict.fromkeys(categories)}
    missing = [c for c, p in files.items() if not p.is_file()]
    if missing:
        have = sorted(p.stem for p in files[missing[0]].parent.glob("*.pt")) if files[missing[0]].parent.is_dir() else []
        raise VilError(
            f"no MIMO weights ({cfg.mimo_variant}) for categor{'y' if len(missing) == 1 else 'ies'} {', '.join(missing)} "
            f"in {files[missing[0]].parent} (found: {', '.join(have) or 'none'}); train them with "
            f"`vil-app train-mimo --category {missing[0]} --variant {cfg.mimo_variant} --ship`",
            stage="reconstruction",
        )
    return files


def grasp_query_points(hand: HandGeometry, cfg: DiscriminateConfig, seed: int) -> np.ndarray:
    """X_h (Q, 3): the hand-frame query points that ``discriminate_and_transfer(..., seed)`` uses
    (the same seeded draw), so the reference grasp descriptor and the fused set agree."""
    rng = np.random.default_rng(seed)
    return discriminate_query_points(hand, cfg.query, cfg.n_closing_queries, seed=int(rng.integers(2**31)))


def placement_query_points(cfg: PlacementConfig, seed: int) -> np.ndarray:
    from vil_app.mimo.transfer import gaussian_queries

    return gaussian_queries(cfg.sigma, cfg.n_queries, seed)


def reconstruct_demo(dem: Demonstration, source_field: MimoField, target_field: MimoField,
                     cfg: ReconstructionConfig, seed: int,
                     canon_target: tuple[np.ndarray, trimesh.Trimesh] | None = None) -> Reconstruction:
    """MISE reconstructions of the demo source (t_g) and target (t_T) with their P_r clouds (the
    target by ``complete_target``: MIMO, or the canonical target's shape, ``canon_target`` =
    (its points, its mesh), fitted where MIMO fails)."""
    t0 = time.perf_counter()
    src_mesh = source_field.reconstruct(dem.source_cloud_tg, cfg.mise)
    n = dem.T_world_table[:3, 2]
    canon_pts, canon_mesh = canon_target if canon_target is not None else (None, None)
    tgt_cfg = cfg.target if canon_target is not None else dataclasses.replace(cfg.target, mode="mimo")
    tgt = complete_target(target_field, canon_pts, dem.target_cloud_tT, n, float(-n @ dem.T_world_table[:3, 3]),
                          cfg.n_points, seed + 1, tgt_cfg, cfg.mise, canon_mesh)
    tgt_mesh = tgt.mesh
    for name, m in (("source", src_mesh), ("target", tgt_mesh)):
        if len(m.faces) == 0:
            raise VilError(f"MIMO reconstructed an empty {name} surface from {len(getattr(dem, name + '_cloud_tg'))} "
                           "points; is the object segmented? (check demo/objects in the recording)", stage="reconstruction")
    ps, _ = trimesh.sample.sample_surface(src_mesh, cfg.n_points, seed=seed)
    ps = np.asarray(ps, dtype=np.float64)
    src_tT = (dem.source_motion[:3, :3] @ ps.T).T + dem.source_motion[:3, 3]
    T_ct = tgt.T_world_canon if tgt.T_world_canon is not None else np.full((4, 4), np.nan)
    return Reconstruction(src_mesh, tgt_mesh, ps, src_tT, tgt.points, time.perf_counter() - t0, tgt.method, T_ct)


def canonical_cloud(mesh: trimesh.Trimesh, n: int, seed: int) -> np.ndarray:
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def compute_references(dem: Demonstration, rec: Reconstruction, source_field: MimoField, target_field: MimoField,
                       hand: HandGeometry, X_h: np.ndarray, X_p: np.ndarray, canon_source_points: np.ndarray,
                       canon_target_points: np.ndarray, cfg: LearnConfig, seed: int) -> References:
    """The demo grasp (retargeted) and its pose descriptor; the placement relation on the
    canonical objects (R-NDF relational transfer)."""
    from vil_app.grasping.inference import TransferConfig, transfer_object_frame
    from vil_app.mimo.transfer import ViewEvidence, closest_region_keypoint, transfer_pose

    T_world_palm = dem.T_world_palm[dem.t_g]
    ret = retarget_grasp(T_world_palm, rec.source_mesh, hand, cfg.retarget)
    lat_s = source_field.encode(rec.source_points_tg)
    z_g = source_field.pose_descriptor(lat_s, ret.T_obj_robothand[None], X_h)[0]
    kp = closest_region_keypoint(rec.source_points_tT, rec.target_points_tT)
    T_kp = make_T(np.eye(3), kp)
    pc = cfg.placement
    T_wcs = np.full((4, 4), np.nan)
    if pc.method == "frames":
        tcfg = TransferConfig(object_starts=pc.n_starts, object_iters=pc.iters, seed=seed)
        # both rest on the table then: the source before the grasp, the target throughout
        cam, n = dem.T_world_cam[:3, 3], dem.T_world_table[:3, 2]
        table = np.append(n, -n @ dem.T_world_table[:3, 3])
        fr_s = transfer_object_frame(source_field, canon_source_points, rec.source_points_tg, tcfg,
                                     ViewEvidence(dem.source_cloud_tg, cam, table))
        if np.isfinite(rec.T_world_canon_target).all():  # the template fit placed the target's frame
            T_wct, loss_t = rec.T_world_canon_target, float("nan")
        else:
            fr_t = transfer_object_frame(target_field, canon_target_points, rec.target_points_tT,
                                         dataclasses.replace(tcfg, seed=seed + 1),
                                         ViewEvidence(dem.target_cloud_tT, cam, table, upright=True))
            T_wct, loss_t = fr_t.T, fr_t.loss
        T_wcs = fr_s.T
        T_tk = invert_T(T_wct) @ T_kp
        T_sk = invert_T(dem.source_motion @ T_wcs) @ T_kp
        losses = np.array([loss_t, fr_s.loss])
    elif pc.method == "keypoint":
        on_t = transfer_pose(target_field, rec.target_points_tT, T_kp, X_p, canon_target_points,
                             n_starts=pc.n_starts, iters=pc.iters, seed=seed)
        on_s = transfer_pose(source_field, rec.source_points_tT, T_kp, X_p, canon_source_points,
                             n_starts=pc.n_starts, iters=pc.iters, seed=seed + 1)
        T_tk, T_sk, losses = on_t.T, on_s.T, np.array([on_t.loss, on_s.loss])
    else:
        raise VilError(f"unknown placement.method {pc.method!r}; use frames or keypoint", stage="references")
    z_t = target_field.pose_descriptor(target_field.encode(rec.target_points_tT), T_kp[None], X_p)[0]
    z_s = source_field.pose_descriptor(source_field.encode(rec.source_points_tT), T_kp[None], X_p)[0]
    return References(
        T_world_humanpalm=T_world_palm, T_world_robothand=ret.T_obj_robothand, backoff=ret.backoff,
        collision_free=ret.collision_free, grasp_descriptor=z_g, T_world_keypoint=T_kp,
        T_target_keypoint=T_tk, T_source_keypoint=T_sk, T_target_source_goal=T_tk @ invert_T(T_sk),
        target_descriptors=z_t, source_descriptors=z_s, placement_losses=losses, T_world_canon_source=T_wcs,
    )


def fuse_candidates(field: MimoField, canon_points: np.ndarray, canon_mesh: trimesh.Trimesh,
                    candidates: GraspCandidates, demo_points: Sequence[np.ndarray], refs: Sequence[References],
                    hand: HandGeometry, cfg: LearnConfig, seed: int) -> Fusion:
    """``discriminate_and_transfer`` for every demo (seed ``seed + i``), fused: a candidate kept
    by several demos appears once (with the demo it is most similar to)."""
    checker = HandCollisionChecker(canon_mesh, hand, cfg.retarget.collision)
    poses, origin, demo_idx, sim, dists, losses = [], [], [], [], [], []
    X = None
    best: dict[int, int] = {}  # candidate index -> position in the fused lists
    for i, (pts, ref) in enumerate(zip(demo_points, refs)):
        T_reg = (invert_T(ref.T_world_canon_source) @ ref.T_world_robothand
                 if np.isfinite(ref.T_world_canon_source).all() else None)
        f = discriminate_and_transfer(field, pts, ref.T_world_robothand, canon_points, candidates.poses, hand, checker,
                                      cfg.discriminate, seed=seed + i, T_registered=T_reg)
        X = f.query_points if X is None else X
        dists.append(f.candidate_distance)
        losses.append(f.transfer_loss)
        for T, dist, prov, ci in zip(f.poses, f.distance, f.provenance, f.candidate_index):
            if ci >= 0 and int(ci) in best:
                j = best[int(ci)]
                if -dist > sim[j]:
                    sim[j], demo_idx[j] = -float(dist), i
                continue
            if ci >= 0:
                best[int(ci)] = len(poses)
            poses.append(T)
            origin.append(str(prov))
            demo_idx.append(i)
            sim.append(-float(dist))
    assert X is not None
    return Fusion(np.stack(poses), np.array(origin), np.array(demo_idx, dtype=np.int64), np.array(sim),
                  np.stack(dists), X, np.array(losses))


def record_traces(obj: Any, poses: np.ndarray, success: np.ndarray, cfg: GraspTrialConfig, seed: int,
                  n: int) -> dict[int, SimTrace]:
    """Re-run up to ``n`` trials (successes first, then a failure) with a trace (same seed: the
    same trial)."""
    ids = list(np.nonzero(success)[0][: max(0, n - 1)]) + list(np.nonzero(~success)[0][:1])
    ids = ids[:n] if len(ids) > n else ids
    out: dict[int, SimTrace] = {}
    for i in ids:
        r = run_grasp_trial(obj, poses[i], cfg, seed=trial_seed(seed, int(i)), record=True)
        if r.trace is not None:
            out[int(i)] = r.trace
    return out


def _rearrange_job(args: tuple) -> tuple[int, bool, str]:
    i, kind, source, target, T_src_hand, T_wt, T_ts, cfg, seed = args
    r = run_rearrange_trial(kind, source, target, T_src_hand, T_wt, T_ts, cfg, seed)
    return i, bool(r.success), str(r.reason)


def run_rearrange_trials(kind: str, source: Any, target: Any, grasps: np.ndarray, T_target_source_goal: np.ndarray,
                         cfg: RearrangeTrialConfig, seed: int, workers: int) -> list[tuple[bool, str]]:
    """Rearrangement trials of many grasps (spawned workers; results in input order)."""
    T_wt = make_T(t=[0.0, 0.0, cfg.table_height])
    jobs = [(i, kind, source, target, grasps[i], T_wt, T_target_source_goal, cfg, trial_seed(seed, i))
            for i in range(len(grasps))]
    if workers <= 1 or len(jobs) <= 1:
        res = [_rearrange_job(j) for j in jobs]
    else:
        for obj in (source, target):
            prepare_collision(obj.mesh, cfg.physics)  # pool workers cannot start CoACD's process
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            res = list(pool.imap_unordered(_rearrange_job, jobs))
    res.sort(key=lambda r: r[0])
    return [(s, reason) for _, s, reason in res]


def average_placement(refs: Sequence[References], X_p: np.ndarray, canon_target_points: np.ndarray,
                      canon_source_points: np.ndarray) -> PlacementReference:
    """Placement reference over demos: the canonical keypoint frame and goal relation averaged
    (chordal mean of rotations, mean translation); the descriptors of each demo's keypoint frame
    averaged (each is the keypoint frame of its own demo, aligned by the transfer)."""
    K = _mean_pose(np.stack([r.T_target_keypoint for r in refs]))
    G = _mean_pose(np.stack([r.T_target_source_goal for r in refs]))
    return PlacementReference(
        T_target_keypoint=K, T_target_source_goal=G, query_points=X_p,
        target_descriptors=np.mean([r.target_descriptors for r in refs], axis=0),
        source_descriptors=np.mean([r.source_descriptors for r in refs], axis=0),
        target_cloud=canon_target_points, source_cloud=canon_source_points, n_demos=len(refs),
    )


def _mean_pose(Ts: np.ndarray) -> np.ndarray:
    M = Ts[:, :3, :3].sum(0)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return make_T(R, Ts[:, :3, 3].mean(0))


# =============================================================================================
# The pipeline
# =============================================================================================
def _fields(cfg: LearnConfig, files: dict[str, Path]) -> Callable[[str], MimoField]:
    cache: dict[str, MimoField] = {}

    def get(cat: str) -> MimoField:
        if cat not in cache:
            try:
                cache[cat] = load_field_file(files[cat])
            except (RuntimeError, KeyError, ValueError) as e:
                raise VilError(f"MIMO weights {files[cat]} do not fit this vil-app's MIMO network ({str(e)[:200]}); "
                               f"retrain them with `vil-app train-mimo --category {cat} --variant {cfg.mimo_variant} "
                               "--ship`", stage="reconstruction") from None
        return cache[cat]

    return get


def _versions() -> dict[str, Any]:
    import sapien
    import torch

    return {"vil_app": __version__, "skill_format": SKILL_FORMAT_VERSION, "numpy": np.__version__,
            "torch": str(torch.__version__), "sapien": str(getattr(sapien, "__version__", "?"))}


def _check_same_task(demos: Sequence[Any]) -> None:
    """Few-shot demos must show one task (task.yaml: task, kind, source and target category)."""
    first = demos[0].task
    for d in demos[1:]:
        t = d.task
        if (t.task, t.kind, t.source_category, t.target_category) != (first.task, first.kind, first.source_category,
                                                                     first.target_category):
            raise VilError(f"few-shot demos must show the same task: {demos[0].path} is {first.task} "
                           f"({first.kind}: {first.source_category} -> {first.target_category}) but {d.path} is "
                           f"{t.task} ({t.kind}: {t.source_category} -> {t.target_category})", stage="demo")


def learn(demo_dirs: Sequence[str | Path], cfg: LearnConfig = LearnConfig(), out_dir: str | Path | None = None,
          force: bool = False, progress: Callable[[str], None] | None = None) -> LearnResult:
    """Learn a skill from one or several demo directories of the same task; write it to
    ``out_dir`` (default ``skills/<task>``) with its stage caches and ``learn.rrd``."""
    from vil_app.threads import torch_threads

    with torch_threads(cfg.threads):
        return _learn(demo_dirs, cfg, out_dir, force, progress)


def _learn(demo_dirs: Sequence[str | Path], cfg: LearnConfig, out_dir: str | Path | None,
           force: bool, progress: Callable[[str], None] | None) -> LearnResult:
    from vil_app.demo.format import load_demo
    from vil_app.objects import get_category
    from vil_app.pipeline import learn_viz as lv
    from vil_app.viz.core import close_recording, open_recording

    t_start = time.perf_counter()
    say = progress or (lambda s: None)
    if not demo_dirs:
        raise VilError("give at least one demo directory")
    try:
        demos = [load_demo(p) for p in demo_dirs]  # validates: VilError listing the problems
    except VilError as e:
        e.stage = e.stage or "perception"
        raise
    _check_same_task(demos)
    task = demos[0].task
    out = Path(out_dir) if out_dir is not None else Path("skills") / task.task
    stages_dir = out / STAGES_DIR
    stages_dir.mkdir(parents=True, exist_ok=True)
    records: list[StageRecord] = []
    files = check_mimo_weights(cfg, [task.source_category, task.target_category])
    wfp = {c: fingerprint(p) for c, p in files.items()}
    field_of = _fields(cfg, files)
    seed = cfg.seed
    rrd_tmp = out / f".{RRD_NAME}.partial"
    rec = open_recording("vil-app learn", rrd_tmp)
    closed = False
    try:
        from vil_app.viz.blueprint import send_blueprint

        send_blueprint(rec, "learn")
        # ---- 1-3 per demo
        dems: list[Demonstration] = []
        recons: list[Reconstruction] = []
        refs: list[References] = []
        src_cat, tgt_cat = task.source_category, task.target_category
        canon_src, canon_tgt = get_category(src_cat).canonical(), get_category(tgt_cat).canonical()
        n_pts = cfg.reconstruction.n_points
        P_c = canonical_cloud(canon_src.mesh, n_pts, seed)
        P_ct = canonical_cloud(canon_tgt.mesh, n_pts, seed + 1)
        side = task.hand or "right"
        trial_cfg = dataclasses.replace(cfg.sim.grasp, side=side)
        hand = load_hand(cfg.hand, side, thumb_preshape=trial_cfg.preshape_thumb)  # type: ignore[arg-type]
        hand_file = Path(__file__).resolve().parents[2] / "robots" / cfg.hand / "hand.yaml"
        X_h = grasp_query_points(hand, cfg.discriminate, seed)
        X_p = placement_query_points(cfg.placement, seed)
        ref_keys = []
        for i, demo in enumerate(demos):
            say(f"perception {i + 1}/{len(demos)}: {demo.path}")
            k_perc = fingerprint("perception", cfg.perception, demo.path)
            dem = run_stage(Stage(f"perception_{i}", lambda demo=demo: _perceive(demo, cfg),
                                  lambda r, d: r.save(d / "demonstration"), lambda d: Demonstration.load(d / "demonstration"),
                                  _perception_summary), stages_dir, k_perc, force, records)
            dems.append(dem)
            lv.log_demo(rec, demo, dem, i, video=cfg.log_video)
            say(f"reconstruction {i + 1}/{len(demos)}")
            k_rec = fingerprint("reconstruction", k_perc, cfg.reconstruction, wfp[src_cat], wfp[tgt_cat], seed)
            r = run_stage(Stage(f"reconstruction_{i}",
                                lambda dem=dem: reconstruct_demo(dem, field_of(src_cat), field_of(tgt_cat),
                                                                 cfg.reconstruction, seed, (P_ct, canon_tgt.mesh)),
                                lambda r, d: r.save(d), Reconstruction.load,
                                lambda r: {"source faces": len(r.source_mesh.faces), "target faces": len(r.target_mesh.faces)}),
                          stages_dir, k_rec, force, records)
            recons.append(r)
            lv.log_reconstruction(rec, r, i)
            say(f"reference descriptors {i + 1}/{len(demos)}")
            k_ref = fingerprint("references", k_rec, cfg.retarget, cfg.discriminate, cfg.placement, hand_file, side,
                                seed, cfg.hand)
            ref = run_stage(Stage(f"references_{i}",
                                  lambda dem=dem, r=r, i=i: compute_references(dem, r, field_of(src_cat), field_of(tgt_cat),
                                                                                hand, X_h, X_p, P_c, P_ct, cfg, seed + 10 * i),
                                  lambda x, d: x.save(d), References.load, _references_summary),
                            stages_dir, k_ref, force, records)
            refs.append(ref)
            ref_keys.append(k_ref)
            lv.log_references(rec, ref, r, i, canon_src, canon_tgt)
        # ---- 4 candidates
        say("task-agnostic grasp candidates")
        k_cand = fingerprint("candidates", cfg.candidates, src_cat, hand_file, side, trial_cfg.preshape_thumb, seed)
        cands = run_stage(Stage("candidates", lambda: sample_antipodal_grasps(canon_src.mesh, hand, cfg.candidates, seed),
                                _save_candidates, _load_candidates,
                                lambda c: {"candidates": len(c), "valid": c.n_valid, "tried": c.n_tried}),
                          stages_dir, k_cand, force, records)
        lv.log_candidates(rec, canon_src, cands, hand)
        # ---- 5 fusion
        say("MIMO discrimination + direct transfer")
        k_fus = fingerprint("fusion", k_cand, *ref_keys, cfg.discriminate, cfg.retarget.collision, wfp[src_cat], seed)
        fus = run_stage(Stage("fusion", lambda: fuse_candidates(field_of(src_cat), P_c, canon_src.mesh, cands,
                                                                [r.source_points_tg for r in recons], refs, hand, cfg,
                                                                seed),
                              lambda x, d: x.save(d), Fusion.load, _fusion_summary),
                        stages_dir, k_fus, force, records)
        lv.log_fusion(rec, cands, fus, hand)
        # ---- 6 grasp trials
        say(f"grasp trials ({len(fus.poses)} grasps, {cfg.workers} workers)")
        k_gt = fingerprint("grasp_trials", k_fus, trial_cfg, cfg.sim.table_clearance, cfg.sim.grasp_batch,
                           cfg.sim.min_grasp_successes, seed)
        gt = run_stage(Stage("grasp_trials", lambda: _grasp_trials(canon_src, fus, trial_cfg, cfg, seed, hand),
                             lambda x, d: x.save(d), TrialOutcomes.load,
                             lambda x: {"simulated": int(x.tested.sum()), "succeeded": int(x.success.sum()),
                                        **{f"  {k}": v for k, v in x.counts().items() if k != "success"}}),
                       stages_dir, k_gt, force, records)
        lv.log_grasp_trials(rec, canon_src, fus, gt, hand)
        if not gt.success.any():
            raise VilError(f"no grasp survived the grasp trials: 0 of {len(fus.poses)} fused candidates held the "
                           f"canonical {src_cat} ({', '.join(f'{k}: {v}' for k, v in gt.counts().items())}); "
                           "try more candidates (--set candidates.n_candidates=...) or check the demo grasp "
                           "in learn.rrd", stage="grasp_trials")
        # ---- 7 rearrangement trials
        placement = average_placement(refs, X_p, P_ct, P_c)
        G = placement.T_target_source_goal
        if cfg.sim.relevance == "rearrangement":
            say("rearrangement trials")
            k_rt = fingerprint("rearrange_trials", k_gt, cfg.sim.rearrange, cfg.sim.max_rearrange, task.kind, tgt_cat,
                               G.round(9).tolist(), seed)
            rt = run_stage(Stage("rearrange_trials",
                                 lambda: _rearrange_trials(task.kind, canon_src, canon_tgt, fus, gt, G, cfg, seed),
                                 lambda x, d: x.save(d), TrialOutcomes.load,
                                 lambda x: {"simulated": int(x.tested.sum()), "succeeded": int(x.success.sum()),
                                            **{f"  {k}": v for k, v in x.counts().items() if k != "success"}}),
                           stages_dir, k_rt, force, records)
            lv.log_rearrange(rec, canon_src, canon_tgt, fus, rt, G, cfg.sim.rearrange)
            relevant = gt.success & rt.success
            if not relevant.any():
                raise VilError(f"no grasp survived the {task.kind} trials: {int(rt.tested.sum())} successful grasps tried "
                               f"({', '.join(f'{k}: {v}' for k, v in rt.counts().items())}); the demonstrated relation "
                               "may be wrong (see sim/rearrange in learn.rrd)", stage="rearrange_trials")
            k_rel = k_rt
        else:
            relevant = gt.success.copy()
            k_rel = k_gt
        # ---- 8 GMM
        say("Riemannian GMM")
        g = cfg.gmm
        rel_idx = np.nonzero(relevant)[0]
        idx = np.sort(rel_idx[most_demo_like(-fus.similarity[rel_idx], g.similarity_ratio, g.min_similar)])
        say(f"robustness trials ({len(idx)} x {g.robust_copies} perturbed copies)")
        k_rob = fingerprint("robust_trials", k_rel, g.robust_copies, g.robust_trans_std, g.robust_rot_std_deg,
                            trial_cfg, seed, idx.tolist())
        rob = run_stage(Stage("robust_trials", lambda: _robust_trials(canon_src, fus.poses[idx], trial_cfg, cfg, seed),
                              lambda x, d: x.save(d), RobustGrasps.load,
                              lambda x: {"task-relevant": int(len(rel_idx)), "demo-like": int(len(idx)),
                                         "tried": int(len(x.success)), "held": int(x.success.sum())}),
                        stages_dir, k_rob, force, records)
        data = np.concatenate([fus.poses[idx], rob.poses[rob.success]])
        src_idx = np.concatenate([idx, idx[rob.parent[rob.success]]])
        if len(data) < 2:
            raise VilError(f"only {len(data)} grasp held through the task and its perturbed re-trials; a GMM needs "
                           "at least 2 (raise discriminate.top_k or sim.max_rearrange)", stage="gmm")
        k_gmm = fingerprint("gmm", k_rob, g, seed)
        gmm_floor = (g.min_std_position ** 2, np.radians(g.min_std_rotation_deg / 2.0) ** 2)  # quaternion log: half angle
        gm = run_stage(Stage("gmm", lambda: GmmStage(fit_rgmm(data, (g.k_min, min(g.k_max, len(data))), seed,
                                                              g.n_init, g.max_iter, min_variance=gmm_floor,
                                                              min_points_per_component=g.min_points_per_component,
                                                              covariance=g.covariance),
                                                     data, src_idx),
                             lambda x, d: x.save(d), GmmStage.load,
                             lambda x: {"grasps": len(x.poses), "components": x.gmm.n_components}),
                       stages_dir, k_gmm, force, records)
        lv.log_gmm(rec, canon_src, gm.gmm, cfg.gmm_samples_logged, seed, hand)
        # ---- the skill
        vmp = VMP.fit([d.T_world_palm for d in dems], durations=[(d.n_frames - 1) / d.fps for d in dems],
                      valid=[d.hand_observed for d in dems], cfg=cfg.perception.vmp) if len(dems) > 1 else dems[0].vmp
        stats = {r.name: {"cached": r.cached, "seconds": round(r.seconds, 3), **r.summary} for r in records}
        skill = Skill(
            task=task.task, kind=task.kind, source_category=src_cat, target_category=tgt_cat, hand_side=side,
            mimo_variant=cfg.mimo_variant, demos=tuple(str(Path(p)) for p in demo_dirs), gmm=gm.gmm, grasps=gm.poses,
            hand_query_points=fus.query_points, canonical_cloud=P_c, placement=placement, primitive=vmp,
            grasp_phase=float(np.mean([d.grasp_phase for d in dems])), config=to_dict(cfg), versions=_versions(),
            statistics=stats,
        )
        lv.log_summary(rec, records)
        close_recording(rec)
        closed = True
        _write_skill(skill, out, rrd_tmp)
    except VilError as e:
        if not closed:
            failed = _keep_failed_recording(rec, rrd_tmp, out)
            closed = True
            e.args = (f"{e.args[0]} (recording of the failed run: {failed})",)
        raise
    finally:
        if not closed:
            close_recording(rec)
        if rrd_tmp.exists():
            rrd_tmp.unlink()
    return LearnResult(skill, out, out / RRD_NAME, records, time.perf_counter() - t_start)


def _keep_failed_recording(rec: Any, rrd_tmp: Path, out: Path) -> Path:
    """Finish the recording of a failed run as ``<out>/learn_failed.rrd`` (it is not a skill)."""
    from vil_app.viz.core import close_recording

    close_recording(rec)
    dest = out / "learn_failed.rrd"
    os.replace(rrd_tmp, dest)
    return dest


def _write_skill(skill: Skill, out: Path, rrd_tmp: Path) -> None:
    """Replace ``out``'s skill files atomically, keeping the stage caches (moved in last)."""
    with atomic_dir(out) as tmp:
        skill.save(tmp)
        save_resolved = tmp / "learn_config.yaml"
        atomic_write_text(save_resolved, yaml.safe_dump(skill.config, sort_keys=False))
        os.replace(rrd_tmp, tmp / RRD_NAME)
        if (out / STAGES_DIR).exists():
            os.replace(out / STAGES_DIR, tmp / STAGES_DIR)


def _perceive(demo: Any, cfg: LearnConfig) -> Demonstration:
    from vil_app.perception.stage import perceive

    return perceive(demo, cfg.perception)


def _perception_summary(d: Demonstration) -> dict[str, Any]:
    return {"frames": d.n_frames, "t_g": d.t_g, "t_T": d.t_T,
            "source / target points": f"{len(d.source_cloud_tg)} / {len(d.target_cloud_tT)}"}


def _references_summary(r: References) -> dict[str, Any]:
    return {"retarget back-off (mm)": round(r.backoff * 1000, 1), "collision-free": r.collision_free,
            "placement loss (target, source)": [round(float(x), 4) for x in r.placement_losses]}


def _fusion_summary(f: Fusion) -> dict[str, Any]:
    names, n = np.unique(f.origin, return_counts=True)
    return {"fused": len(f.poses), **{str(a): int(b) for a, b in zip(names, n)}}


def _grasp_trials(obj: Any, fus: Fusion, trial_cfg: GraspTrialConfig, cfg: LearnConfig, seed: int,
                  hand: HandGeometry) -> TrialOutcomes:
    """Grasp trials of the fused set in rounds of ``sim.grasp_batch``, the demo's own transfers
    first, then the discriminated candidates most similar to the demo grasp first, until
    ``sim.min_grasp_successes`` held (the rest stay untested). Grasps that would drive the hand
    into the table under the upright canonical object (``sim.table_clearance``) fail as
    ``table_collision`` unsimulated: the trials float the object, the robot meets it on a table."""
    t0 = time.perf_counter()
    poses = fus.poses
    n = len(poses)
    from vil_app.grasping.collision import hand_spheres, plane_clearance

    clear = np.ones(n, bool)
    if cfg.sim.table_clearance is not None:
        c, r, _ = hand_spheres(hand)
        clear = plane_clearance(poses, c, r, np.array([0.0, 0.0, 1.0]), 0.0,
                                trial_cfg.pregrasp_offset) > cfg.sim.table_clearance
    success = np.zeros(n, bool)
    reason = np.where(clear, "not_tested", "table_collision").astype("U40")
    tested = ~clear
    queue = [int(i) for i in trial_order(fus) if clear[i]]
    batch = max(1, cfg.sim.grasp_batch)
    while queue and int(success.sum()) < cfg.sim.min_grasp_successes:
        idx = np.array(queue[:batch])
        queue = queue[batch:]
        res: list[GraspTrialResult] = run_grasp_trials(obj, poses[idx], trial_cfg, seed=seed, workers=cfg.workers,
                                                       indices=idx)
        for i, r in zip(idx, res):
            success[i], reason[i], tested[i] = r.success, r.reason, True
    traces = record_traces(obj, poses, success, trial_cfg, seed, cfg.sim.record_trials)
    return TrialOutcomes(success, reason, tested, time.perf_counter() - t0, traces)


def trial_order(fus: Fusion) -> np.ndarray:
    """Fused grasps in the order they are tried: the demo grasp's transfers (direct and
    registered), then their perturbations, then the discriminated candidates; each group most
    demo-similar first."""
    prio = np.array([0 if o in ("registered", "transferred") else 1 if o == "perturbed" else 2 for o in fus.origin])
    return np.lexsort((-fus.similarity, prio))


def _rearrange_trials(kind: str, source: Any, target: Any, fus: Fusion, gt: TrialOutcomes, G: np.ndarray,
                      cfg: LearnConfig, seed: int) -> TrialOutcomes:
    """Rearrangement trials of the successful grasps: direct transfers first (then their
    perturbations), then the most
    demo-similar, at most ``sim.max_rearrange``."""
    t0 = time.perf_counter()
    order = np.array([i for i in trial_order(fus) if gt.success[i]], dtype=np.int64)[: cfg.sim.max_rearrange]
    out = run_rearrange_trials(kind, source, target, fus.poses[order], G, cfg.sim.rearrange, seed, cfg.workers)
    n = len(fus.poses)
    success = np.zeros(n, bool)
    reason = np.full(n, "not_tested", dtype="U40")
    tested = np.zeros(n, bool)
    for i, (s, r) in zip(order, out):
        success[i], reason[i], tested[i] = s, r, True
    return TrialOutcomes(success, reason, tested, time.perf_counter() - t0)


@dataclass(frozen=True, eq=False)
class RobustGrasps:
    """Perturbed copies of the task-relevant grasps (``parent``: index into them) and whether
    each held in the grasp trial."""

    poses: np.ndarray
    parent: np.ndarray
    success: np.ndarray

    def save(self, d: Path) -> None:
        atomic_save_npz(d / "robust.npz", poses=self.poses, parent=self.parent, success=self.success)

    @classmethod
    def load(cls, d: Path) -> "RobustGrasps":
        with np.load(d / "robust.npz") as z:
            return cls(np.array(z["poses"]), np.array(z["parent"]), np.array(z["success"]))


def _robust_trials(obj: Any, poses: np.ndarray, trial_cfg: GraspTrialConfig, cfg: LearnConfig, seed: int) -> RobustGrasps:
    from vil_app.grasping.discriminate import perturb

    g = cfg.gmm
    rng = np.random.default_rng([seed, 7])
    if len(poses) == 0 or g.robust_copies == 0:
        return RobustGrasps(np.zeros((0, 4, 4)), np.zeros(0, np.int64), np.zeros(0, bool))
    copies = np.concatenate([perturb(T, g.robust_copies, rng, g.robust_trans_std, g.robust_rot_std_deg) for T in poses])
    parent = np.repeat(np.arange(len(poses)), g.robust_copies)
    res = run_grasp_trials(obj, copies, trial_cfg, seed=seed + 1, workers=cfg.workers)
    return RobustGrasps(copies, parent, np.array([r.success for r in res], dtype=bool))


def clear_cache(out_dir: str | Path) -> None:
    d = Path(out_dir) / STAGES_DIR
    if d.exists():
        shutil.rmtree(d)


__all__ = [
    "LearnConfig",
    "LearnResult",
    "average_placement",
    "check_mimo_weights",
    "clear_cache",
    "compute_references",
    "fuse_candidates",
    "grasp_query_points",
    "learn",
    "reconstruct_demo",
    "run_rearrange_trials",
]
