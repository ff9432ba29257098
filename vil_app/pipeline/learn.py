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
8. ``robust_trials``: perturbed copies of the most demo-like task-relevant grasps, re-tried;
9. ``instance_trials``: those grasps and the copies that held, tried (with the task's turn) on
   a few training instances of the source category (``pipeline.instance_trials``);
10. ``gmm``: Riemannian GMM on R^3 x S^3 over the task-relevant grasps that held across
   instances (BIC picks k).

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

from vil_app import __version__
from vil_app.config import to_dict
from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T, make_T
from vil_app.grasping.antipodal import GraspCandidates, sample_antipodal_grasps
from vil_app.grasping.collision import HandCollisionChecker
from vil_app.grasping.discriminate import (
    DiscriminateConfig,
    discriminate_and_transfer,
    most_demo_like,
)
from vil_app.grasping.discriminate import hand_query_points as discriminate_query_points
from vil_app.grasping.hand_model import HandGeometry, load_hand
from vil_app.grasping.retarget import retarget_grasp
from vil_app.grasping.rgmm import fit as fit_rgmm
from vil_app.io import atomic_dir, atomic_save_npz, atomic_write_text
from vil_app.mimo.field import (
    MIMO_WEIGHTS_DIR,
    MimoField,
    load_field_file,
    weights_path,
)
from vil_app.motion.vmp import VMP
from vil_app.perception.demonstration import Demonstration
from vil_app.pipeline.instance_trials import InstanceTrials, keep_robust, run_instance_trials
from vil_app.pipeline.learn_config import LearnConfig, PlacementConfig, ReconstructionConfig
from vil_app.pipeline.learn_results import (
    Fusion,
    GmmStage,
    LearnResult,
    Reconstruction,
    References,
    TrialOutcomes,
    _load_candidates,
    _save_candidates,
)
from vil_app.pipeline.skill import SKILL_FORMAT_VERSION, PlacementReference, Skill
from vil_app.pipeline.stages import Stage, StageRecord, fingerprint, run_stage
from vil_app.pipeline.target_completion import complete_target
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
                              lambda x: {"task-relevant": len(rel_idx), "demo-like": len(idx),
                                         "tried": len(x.success), "held": int(x.success.sum())}),
                        stages_dir, k_rob, force, records)
        data = np.concatenate([fus.poses[idx], rob.poses[rob.success]])
        src_idx = np.concatenate([idx, idx[rob.parent[rob.success]]])
        k_pre = k_rob
        if g.instance_trials > 0 and len(data):
            say(f"instance trials ({len(data)} grasps x {g.instance_trials} {src_cat} instances)")
            turn = G[:3, :3]  # the source's turn from upright to the goal (the execution check's too)
            k_pre = fingerprint("instance_trials", k_rob, g.instance_trials, trial_cfg, seed, turn.round(9).tolist())
            inst = run_stage(Stage("instance_trials",
                                   lambda: run_instance_trials(src_cat, data, trial_cfg, g.instance_trials, seed + 2,
                                                               cfg.workers, turn),
                                   lambda x, d: x.save(d), InstanceTrials.load,
                                   lambda x: {"grasps": len(x.rate), "instances": len(x.instances),
                                              "mean rate": round(float(x.rate.mean()), 3),
                                              "kept": int(keep_robust(x.rate, g.instance_min_rate,
                                                                      g.instance_min_kept).sum())}),
                             stages_dir, k_pre, force, records)
            keep = keep_robust(inst.rate, g.instance_min_rate, g.instance_min_kept)
            lv.log_instance_trials(rec, canon_src, data, inst, keep, hand)
            data, src_idx = data[keep], src_idx[keep]
        if len(data) < 2:
            raise VilError(f"only {len(data)} grasp held through the task and its perturbed re-trials; a GMM needs "
                           "at least 2 (raise discriminate.top_k or sim.max_rearrange)", stage="gmm")
        k_gmm = fingerprint("gmm", k_pre, g, seed)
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
    def load(cls, d: Path) -> RobustGrasps:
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
